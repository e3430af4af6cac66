"""MikkTSpace tangents of triangle meshes in numpy, for meshes read from USD stages
(Blender's exported meshes carry theirs from ``Mesh.calc_tangents``).

Blender (``Mesh.calc_tangents``) and Cycles (normal maps, UV tangents) compute tangents
with MikkTSpace (Morten S. Mikkelsen; the algorithm as published at
github.com/mmikk/MikkTSpace, and Blender's C++ port ``intern/mikktspace``, which Blender
5.0 runs).  This module is an independent numpy implementation of the same rules for
a triangulated mesh, so that a stage's normal maps are lit as Cycles lights Blender's
import of it.  Per triangle corner:

1. **Welding.** Corners with bit-identical position, normal and UV are one vertex
   (a UV seam or a split normal makes two).
2. **Degenerate triangles** (two corners at the same position) take no part; each of
   their corners copies the result of the first good corner of its welded vertex.
3. **Triangle frames.** From the positions and UVs (eq. 18 and 19 of the thesis):
   ``s = t31.y d1 - t21.y d2``, normalised and flipped where the UV triangle is
   mirrored; the UV triangle's signed area gives the triangle's orientation (does it
   preserve handedness).  A triangle with zero UV area or a zero frame is a
   "group with any" triangle: it contributes nothing and joins its neighbours' group.
4. **Groups.** At each welded vertex, the triangles reachable from one another across
   edges through that vertex (both triangles wound the same way) with the same
   orientation form a group: a UV seam, a normal split or a mirrored island ends it.
5. **Accumulation.** A group's tangent is the sum over its triangles of the triangle's
   tangent projected on the vertex normal's plane and normalised, weighted by the
   corner's angle (between the projected edges; Blender's ``fast_acosf``), then
   normalised; its sign is +1 for orientation-preserving groups and -1 otherwise.
   A corner in no group keeps MikkTSpace's default, ``(1, 0, 0)`` and -1.

Not reproduced exactly: MikkTSpace's one order dependency.  A "group with any"
triangle takes the orientation of the first group whose depth-first walk reaches it;
here it takes the orientation of the earliest-started group among its edge neighbours'
(iterated through chains of such triangles), which is the same on meshes whose
zero-area triangles border groups of one orientation.  Non-manifold edges (three or more
triangles) are paired as MikkTSpace pairs them (in triangle order, the first unpaired
reversed edge).  Quads are not handled (the input is triangles, as Cycles hands
MikkTSpace a triangulated mesh).  Measured against ``Mesh.calc_tangents`` of bpy 5.0.1
on the same triangles, normals and UVs: ``tests/compiler/test_usd_foreign_tangents.py``.
"""

from __future__ import annotations

import numpy as np

from ..scene import Mesh, NodeTree, SceneSnapshot

__all__ = ["mikktspace", "mesh_tangents", "tangent_uv_maps", "add_needed_tangents"]

_FLT_MIN = np.float32(np.finfo(np.float32).tiny)


def _not_zero(x: np.ndarray) -> np.ndarray:
    return np.abs(x) > _FLT_MIN


def _fast_acos(x: np.ndarray) -> np.ndarray:
    """Cycles' ``fast_acosf`` (max error 4.5e-5), which Blender's MikkTSpace weights with."""
    x = x.astype(np.float32)
    f = np.abs(x)
    m = np.where(f < 1.0, np.float32(1.0) - (np.float32(1.0) - f), np.float32(1.0))
    a = np.sqrt(np.float32(1.0) - m) * (np.float32(1.5707963267) + m * (
        np.float32(-0.213300989) + m * (np.float32(0.077980478) + m * np.float32(-0.02164095))))
    return np.where(x < 0, np.float32(np.pi) - a, a).astype(np.float32)


def _project(n: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``v`` projected on the plane of unit normals ``n``, normalised (zero stays zero)."""
    p = v - n * np.sum(n * v, axis=-1, keepdims=True)
    length = np.sqrt(np.sum(p * p, axis=-1, keepdims=True))
    return np.where(length != 0, p / np.where(length != 0, length, 1), p)


def _components(n: int, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Connected components of ``n`` nodes under undirected links ``u``-``v``: each
    node's label is the smallest node index of its component."""
    lab = np.arange(n, dtype=np.int64)
    if not len(u):
        return lab
    while True:
        m = np.minimum(lab[u], lab[v])
        new = lab.copy()
        np.minimum.at(new, u, m)
        np.minimum.at(new, v, m)
        new = new[new]  # pointer jumping: labels only ever point to smaller nodes
        while True:
            nxt = new[new]
            if np.array_equal(nxt, new):
                break
            new = nxt
        if np.array_equal(new, lab):
            return lab
        lab = new


def _neighbours(w: np.ndarray) -> np.ndarray:
    """Per triangle edge (corner i to i+1) of welded corners ``w`` (G, 3): the triangle
    across it (wound the other way), or -1; MikkTSpace's pairing."""
    g = len(w)
    a = w.ravel()
    b = w[:, [1, 2, 0]].ravel()
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    order = np.lexsort((np.arange(3 * g), hi, lo))  # by edge, then (triangle, corner)
    lo_s, hi_s = lo[order], hi[order]
    start = np.r_[True, (lo_s[1:] != lo_s[:-1]) | (hi_s[1:] != hi_s[:-1])]
    first = np.flatnonzero(start)
    size = np.diff(np.r_[first, len(order)])
    nb = np.full(3 * g, -1, np.int64)
    two = first[size == 2]
    e0, e1 = order[two], order[two + 1]
    rev = (a[e0] == b[e1]) & (b[e0] == a[e1])
    e0, e1 = e0[rev], e1[rev]
    nb[e0], nb[e1] = e1 // 3, e0 // 3
    for s, k in zip(first[size > 2], size[size > 2]):  # non-manifold edges: rare
        es = [int(x) for x in order[s:s + k]]
        for i, ea in enumerate(es):
            if nb[ea] >= 0:
                continue
            for eb in es[i + 1:]:
                if nb[eb] < 0 and a[ea] == b[eb] and b[ea] == a[eb]:
                    nb[ea], nb[eb] = eb // 3, ea // 3
                    break
    return nb.reshape(g, 3)


def mikktspace(positions: np.ndarray, triangles: np.ndarray, normals: np.ndarray,
               uvs: np.ndarray) -> np.ndarray:
    """MikkTSpace tangents of a triangle mesh, per corner: (T, 3, 4), xyz and the
    bitangent sign (the layout of :attr:`Mesh.tangents`).

    ``positions`` (V, 3), ``triangles`` (T, 3) vertex indices, ``normals`` (T, 3, 3) the
    corner normals shading uses (unit), ``uvs`` (T, 3, 2) the UV map.  The bitangent is
    ``sign * cross(normal, tangent)``.  See the module docstring for the rules and what
    is approximated."""
    tris = np.asarray(triangles, dtype=np.int64)
    nt = len(tris)
    out = np.zeros((nt, 3, 4), np.float32)
    out[..., 0], out[..., 3] = 1.0, -1.0  # MikkTSpace's default tangent space
    if nt == 0:
        return out
    p = np.asarray(positions, dtype=np.float32)[tris]
    n = np.asarray(normals, dtype=np.float32).reshape(nt, 3, 3)
    uv = np.asarray(uvs, dtype=np.float32).reshape(nt, 3, 2)
    # 1. weld corners equal in position, normal and UV (+ 0.0 makes -0.0 equal to 0.0)
    key = np.ascontiguousarray(np.concatenate([p, n, uv], axis=2).reshape(-1, 8)
                               + np.float32(0.0))
    _, weld = np.unique(key.view(np.dtype((np.void, 32))).ravel(), return_inverse=True)
    weld = weld.reshape(nt, 3)
    # 2. degenerate triangles (coincident positions) step aside
    deg = (np.all(p[:, 0] == p[:, 1], axis=1) | np.all(p[:, 0] == p[:, 2], axis=1)
           | np.all(p[:, 1] == p[:, 2], axis=1))
    good = np.flatnonzero(~deg)
    if len(good):
        out[good] = _good_triangles(p[good], n[good], uv[good], weld[good])
    if deg.any() and len(good):
        # each corner copies the first good corner (in order) of its welded vertex
        wg = weld[good].ravel()
        ids, first = np.unique(wg, return_index=True)
        src = out[good].reshape(-1, 4)
        dt = np.flatnonzero(deg)
        wd = weld[dt].ravel()
        pos = np.clip(np.searchsorted(ids, wd), 0, len(ids) - 1)
        hit = ids[pos] == wd
        block = out[dt].reshape(-1, 4)
        block[hit] = src[first[pos[hit]]]
        out[dt] = block.reshape(-1, 3, 4)
    return out


def _good_triangles(p: np.ndarray, n: np.ndarray, uv: np.ndarray,
                    w: np.ndarray) -> np.ndarray:
    """Steps 3 to 5 on the non-degenerate triangles (their positions, normals, UVs and
    welded corners); returns their (G, 3, 4) tangent spaces."""
    g = len(p)
    f32 = np.float32
    t21, t31 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    d1, d2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    area = t21[:, 0] * t31[:, 1] - t21[:, 1] * t31[:, 0]
    v_os = t31[:, 1:2] * d1 - t21[:, 1:2] * d2
    v_ot = -t31[:, 0:1] * d1 + t21[:, 0:1] * d2
    orient = area > 0
    len_os2 = np.sum(v_os * v_os, axis=1)
    len_ot2 = np.sum(v_ot * v_ot, axis=1)
    ok_s = _not_zero(area) & _not_zero(len_os2)
    sign = np.where(orient, f32(1.0), f32(-1.0))
    tangent = np.zeros_like(v_os)
    tangent[ok_s] = v_os[ok_s] * (sign[ok_s] / np.sqrt(len_os2[ok_s]))[:, None]
    fixed = ok_s & _not_zero(len_ot2)  # the others group with any neighbour
    # 4. groups: corners linked across shared edges through their vertex
    nb = _neighbours(w)
    ta, ia = np.nonzero(nb >= 0)
    tb = nb[ta, ia]
    keep = ta < tb  # each pair once
    ta, ia, tb = ta[keep], ia[keep], tb[keep]
    # B's matching edge goes b -> a: find its index
    a_v, b_v = w[ta, ia], w[ta, (ia + 1) % 3]
    ib = np.argmax((w[tb] == b_v[:, None]) & (w[tb][:, [1, 2, 0]] == a_v[:, None]), axis=1)
    # corner links: vertex a is (A, ia) and (B, ib + 1), vertex b is (A, ia + 1), (B, ib)
    cu = np.r_[ta * 3 + ia, ta * 3 + (ia + 1) % 3]
    cv = np.r_[tb * 3 + (ib + 1) % 3, tb * 3 + ib]
    tu, tv = cu // 3, cv // 3
    orient = orient.copy()
    both = fixed[tu] & fixed[tv] & (orient[tu] == orient[tv])
    lab = _components(3 * g, cu[both], cv[both])
    # "group with any" triangles take the orientation of the earliest group beside them
    loose = ~fixed
    for _ in range(g):
        if not loose.any():
            break
        took = np.full(g, np.iinfo(np.int64).max)
        for x, y in ((cu, cv), (cv, cu)):
            sel = loose[x // 3] & ~loose[y // 3]
            np.minimum.at(took, x[sel] // 3, lab[y[sel]])
        new = loose & (took < np.iinfo(np.int64).max)
        if not new.any():
            break
        orient[new] = orient[took[new] // 3]
        loose &= ~new
        both = ~loose[tu] & ~loose[tv] & (orient[tu] == orient[tv])
        lab = _components(3 * g, cu[both], cv[both])
    both = ~loose[tu] & ~loose[tv] & (orient[tu] == orient[tv])
    lab = _components(3 * g, cu[both], cv[both])
    # a group exists where one of its corners is on a fixed triangle
    corner_fixed = np.repeat(fixed, 3)
    has_group = np.zeros(3 * g, bool)
    has_group[lab[corner_fixed]] = True
    has_group = has_group[lab]
    # 5. angle-weighted sum of the projected triangle tangents per group
    nxt, prv = p[:, [1, 2, 0]], p[:, [2, 0, 1]]
    cos = np.sum(_project(n, nxt - p) * _project(n, prv - p), axis=2)
    weight = _fast_acos(np.clip(cos, -1.0, 1.0))
    contrib = (_project(n, np.broadcast_to(tangent[:, None], (g, 3, 3)))
               * weight[..., None]).reshape(-1, 3).astype(np.float64)
    contrib[~corner_fixed] = 0.0
    acc = np.zeros((3 * g, 3))
    np.add.at(acc, lab, contrib)
    t = acc[lab]
    length = np.linalg.norm(t, axis=1, keepdims=True)
    t = np.where(length != 0, t / np.where(length != 0, length, 1.0), t)
    res = np.zeros((3 * g, 4), np.float32)
    res[:, 0], res[:, 3] = 1.0, -1.0
    res[has_group, :3] = t[has_group]
    res[has_group, 3] = np.where(np.repeat(orient, 3), 1.0, -1.0)[has_group]
    return res.reshape(g, 3, 4)


def mesh_tangents(mesh: Mesh, uv: str) -> np.ndarray:
    """MikkTSpace tangents of a snapshot mesh for its UV map ``uv`` (its corner normals,
    as Cycles hands a smooth mesh to MikkTSpace), in :attr:`Mesh.tangents` layout."""
    return mikktspace(mesh.positions, mesh.triangles, mesh.corner_normals, mesh.uv_maps[uv])


def tangent_uv_maps(tree: NodeTree | None) -> set[str]:
    """UV maps ("" = the mesh's render UV map) whose tangents a node tree reads: a
    tangent-space Normal Map node, a Tangent node in UV-map mode."""
    out: set[str] = set()
    for node in (tree.nodes if tree is not None else ()):
        if node.mute:
            continue
        if node.type == "ShaderNodeNormalMap" and \
                node.settings.get("space", "TANGENT") == "TANGENT":
            out.add(str(node.settings.get("uv_map", "") or ""))
        elif node.type == "ShaderNodeTangent" and \
                node.settings.get("direction_type") == "UV_MAP":
            out.add(str(node.settings.get("uv_map", "") or ""))
    return out


def add_needed_tangents(snap: SceneSnapshot, diagnostics: list[str]) -> None:
    """Compute the tangents of every mesh for the UV maps its instances' materials read
    (only those: MikkTSpace costs about as much as reading the mesh).  A UV map the
    mesh lacks gets zero tangents and a diagnostic: Cycles then finds no tangent and
    its normal map keeps the surface normal, which zero tangents reproduce."""
    needs: dict[str, set[str]] = {}
    tree_needs = {name: tangent_uv_maps(m.node_tree) for name, m in snap.materials.items()}
    for inst in snap.instances:
        for m in inst.materials:
            if m and tree_needs.get(m):
                needs.setdefault(inst.mesh, set()).update(tree_needs[m])
    for key in sorted(needs):
        mesh = snap.meshes[key]
        for uv in sorted(needs[key]):
            name = uv or mesh.render_uv or mesh.active_uv
            if name in mesh.tangents:
                continue
            if name in mesh.uv_maps:
                mesh.tangents[name] = mesh_tangents(mesh, name)
            else:
                diagnostics.append(f"mesh '{key}': no UV map '{name}' for the tangents of a "
                                   f"normal map; it keeps the surface normal (as in Cycles)")
                mesh.tangents[name] = np.zeros((mesh.triangle_count, 3, 4), np.float32)
