"""Shadow geometry and its BVH, with a vectorised numpy occlusion tracer (the definition).

The shadow geometry is every shadow-casting triangle after modifiers, in world space at
the frame, with the object id of its instance (per-object cast flags and Blender's
shadow linking filter on it).  The BVH is built at bake time by binned median splits
on triangle centroids and stored as flat arrays (the GLSL twin in the runtime walks the
same arrays).  Traversal runs all rays at once: each ray keeps a small stack, and every
iteration pops one node per active ray, so the Python loop runs once per BVH level
visited rather than once per ray.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..scene import SceneSnapshot

LEAF_SIZE = 4
STACK_DEPTH = 64


@dataclass
class ShadowGeometry:
    """World-space triangles that cast shadows, with their object ids."""

    v0: np.ndarray  # (T, 3) float32
    e1: np.ndarray  # (T, 3) float32: v1 - v0
    e2: np.ndarray  # (T, 3) float32: v2 - v0
    object_id: np.ndarray  # (T,) int32
    object_names: dict[int, str]  # object id -> Blender object name
    # Where each triangle comes from (for transparent shadows): scene.instances index and
    # the triangle's index in its mesh.
    instance: np.ndarray | None = None  # (T,) int32
    triangle: np.ndarray | None = None  # (T,) int32

    @property
    def triangle_count(self) -> int:
        """Number of triangles."""
        return int(len(self.object_id))


@dataclass
class BVH:
    """A flat BVH: nodes with bounds; inner nodes name children, leaves a triangle range."""

    bmin: np.ndarray  # (N, 3) float32
    bmax: np.ndarray  # (N, 3) float32
    left: np.ndarray  # (N,) int32: left child, or -1 for a leaf
    right: np.ndarray  # (N,) int32: right child, or first triangle for a leaf
    count: np.ndarray  # (N,) int32: triangles in a leaf (0 for inner nodes)
    geometry: ShadowGeometry  # triangles in BVH order
    order: np.ndarray | None = None  # (T,) int64: geometry[k] is the input's order[k]

    @property
    def node_count(self) -> int:
        """Number of nodes."""
        return int(len(self.left))


def shadow_geometry(scene: SceneSnapshot, origin: np.ndarray | None = None
                    ) -> ShadowGeometry:
    """Collect the triangles of every shadow-casting instance, in world space (relative
    to ``origin`` when given: float32 then keeps its precision near that point)."""
    v0s, e1s, e2s, ids, insts, tris = [], [], [], [], [], []
    names: dict[int, str] = {}
    for k, inst in enumerate(scene.instances):
        names[inst.object_id] = inst.object_name
        if not inst.cast_shadow:
            continue
        mesh = scene.meshes[inst.mesh]
        if mesh.triangle_count == 0:
            continue
        m = np.asarray(inst.matrix_world, dtype=np.float64)
        p = mesh.positions.astype(np.float64) @ m[:3, :3].T + m[:3, 3]
        if origin is not None:
            p = p - np.asarray(origin, np.float64)
        t = p[mesh.triangles]
        v0s.append(t[:, 0])
        e1s.append(t[:, 1] - t[:, 0])
        e2s.append(t[:, 2] - t[:, 0])
        ids.append(np.full(mesh.triangle_count, inst.object_id, dtype=np.int32))
        insts.append(np.full(mesh.triangle_count, k, dtype=np.int32))
        tris.append(np.arange(mesh.triangle_count, dtype=np.int32))
    if not ids:
        z = np.zeros((0, 3), np.float32)
        e = np.zeros(0, np.int32)
        return ShadowGeometry(z, z, z, e, names, e, e)
    return ShadowGeometry(np.concatenate(v0s).astype(np.float32),
                          np.concatenate(e1s).astype(np.float32),
                          np.concatenate(e2s).astype(np.float32),
                          np.concatenate(ids), names, np.concatenate(insts),
                          np.concatenate(tris))


def build_bvh(geom: ShadowGeometry) -> BVH:
    """Build a BVH over the shadow geometry (median split on the widest centroid axis)."""
    t = geom.triangle_count
    v0 = geom.v0.astype(np.float64)
    v1 = v0 + geom.e1
    v2 = v0 + geom.e2
    tmin = np.minimum(np.minimum(v0, v1), v2)
    tmax = np.maximum(np.maximum(v0, v1), v2)
    cent = 0.5 * (tmin + tmax)
    order = np.arange(t)
    bmin, bmax, left, right, count = [], [], [], [], []
    if t == 0:
        geo = geom
        return BVH(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32),
                   np.zeros(0, np.int32), np.zeros(0, np.int32), np.zeros(0, np.int32), geo,
                   np.zeros(0, np.int64))
    # Iterative build: (node index, start, end) over ``order``.
    stack = [(0, 0, t)]
    bmin.append(None), bmax.append(None), left.append(-1), right.append(0), count.append(0)
    while stack:
        node, s, e = stack.pop()
        idx = order[s:e]
        bmin[node] = tmin[idx].min(axis=0)
        bmax[node] = tmax[idx].max(axis=0)
        if e - s <= LEAF_SIZE:
            left[node], right[node], count[node] = -1, s, e - s
            continue
        c = cent[idx]
        axis = int(np.argmax(c.max(axis=0) - c.min(axis=0)))
        mid = (e - s) // 2
        part = np.argpartition(c[:, axis], mid)
        order[s:e] = idx[part]
        li = len(left)
        for _ in range(2):
            bmin.append(None), bmax.append(None), left.append(-1), right.append(0)
            count.append(0)
        left[node], right[node], count[node] = li, li + 1, 0
        stack.append((li + 1, s + mid, e))
        stack.append((li, s, s + mid))
    geo = ShadowGeometry(geom.v0[order], geom.e1[order], geom.e2[order],
                         geom.object_id[order], geom.object_names,
                         None if geom.instance is None else geom.instance[order],
                         None if geom.triangle is None else geom.triangle[order])
    return BVH(np.asarray(bmin, np.float32), np.asarray(bmax, np.float32),
               np.asarray(left, np.int32), np.asarray(right, np.int32),
               np.asarray(count, np.int32), geo, order.astype(np.int64))


TransparencyFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


def transmittance(bvh: BVH, origin: np.ndarray, direction: np.ndarray, tmax: np.ndarray,
                  blocker_mask: np.ndarray | None = None,
                  transparent: np.ndarray | None = None,
                  transparency: TransparencyFn | None = None,
                  tmin: float = 0.0) -> np.ndarray:
    """Fraction of light passing along each ray (0: blocked, 1: clear).

    ``transparent`` marks BVH-order triangles whose material lets light through;
    ``transparency(triangles, bary)`` gives their transparency at the hits, and the
    ray's transmittance is the product over every transparent hit (Cycles' transparent
    shadows); any other hit blocks.  Without them this is ``1 - occluded``.
    """
    hits: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    blocked = occluded(bvh, origin, direction, tmax, blocker_mask, tmin,
                       passthrough=transparent, record=hits)
    out = (~blocked).astype(np.float64)
    if hits and transparency is not None:
        rays = np.concatenate([h[0] for h in hits])
        tri = np.concatenate([h[1] for h in hits])
        uv = np.concatenate([h[2] for h in hits])
        keep = ~blocked[rays]
        rays, tri, uv = rays[keep], tri[keep], uv[keep]
        if len(rays):
            t = np.clip(np.asarray(transparency(tri, uv), dtype=np.float64), 0.0, 1.0)
            logt = np.log(np.maximum(t, 1e-30))
            acc = np.bincount(rays, weights=logt, minlength=len(out))
            out *= np.exp(acc)
            out[np.isin(np.arange(len(out)), rays[t <= 0.0])] = 0.0
    return out


def occluded(bvh: BVH, origin: np.ndarray, direction: np.ndarray, tmax: np.ndarray,
             blocker_mask: np.ndarray | None = None, tmin: float = 0.0,
             passthrough: np.ndarray | None = None,
             record: list | None = None) -> np.ndarray:
    """Whether each ray hits a triangle with ``tmin < t < tmax`` (any hit).

    ``blocker_mask`` is a bool array indexed by object id: only objects marked True may
    block (one light's shadow linking); ``None`` lets every shadow caster block.
    ``passthrough`` (per BVH-order triangle) marks triangles that do not stop a ray;
    their hits are appended to ``record`` as ``(rays, triangles, (u, v))``.
    """
    r = len(origin)
    hit = np.zeros(r, dtype=bool)
    if bvh.node_count == 0 or r == 0:
        return hit
    o = np.asarray(origin, dtype=np.float32)
    d = np.asarray(direction, dtype=np.float32)
    tmax = np.broadcast_to(np.asarray(tmax, dtype=np.float32), (r,))
    # A component below ~3e-39 overflows 1/d to +-Inf (float32): intended, the ray is
    # parallel to that slab to float32 precision and the slab test below handles Inf.
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv = np.where(d != 0, 1.0 / d, np.float32(np.inf)).astype(np.float32)
    stack = np.zeros((r, STACK_DEPTH), dtype=np.int32)
    sp = np.ones(r, dtype=np.int32)  # stack[:, 0] = root
    geo = bvh.geometry
    while True:
        active = np.nonzero((sp > 0) & ~hit)[0]
        if len(active) == 0:
            break
        sp[active] -= 1
        node = stack[active, sp[active]]
        # Slab test (0 * inf is NaN for rays parallel to a slab: treated as inside).
        with np.errstate(invalid="ignore"):
            lo = (bvh.bmin[node] - o[active]) * inv[active]
            hi = (bvh.bmax[node] - o[active]) * inv[active]
        lo = np.where(np.isnan(lo), -np.inf, lo)
        hi = np.where(np.isnan(hi), np.inf, hi)
        tn = np.max(np.minimum(lo, hi), axis=1)
        tf = np.min(np.maximum(lo, hi), axis=1)
        ok = (tf >= np.maximum(tn, tmin)) & (tn <= tmax[active])
        a, node = active[ok], node[ok]
        leaf = bvh.left[node] < 0
        # Inner nodes: push both children.
        ia, inode = a[~leaf], node[~leaf]
        if len(ia):
            if np.any(sp[ia] + 2 > STACK_DEPTH):
                raise RuntimeError("BVH deeper than the traversal stack")
            stack[ia, sp[ia]] = bvh.left[inode]
            stack[ia, sp[ia] + 1] = bvh.right[inode]
            sp[ia] += 2
        # Leaves: test their triangles.
        la, lnode = a[leaf], node[leaf]
        for k in range(LEAF_SIZE):
            sel = bvh.count[lnode] > k
            if not sel.any():
                break
            rr = la[sel]
            tri = bvh.right[lnode[sel]] + k
            h, u, v = _intersect(o[rr], d[rr], geo.v0[tri], geo.e1[tri], geo.e2[tri], tmin,
                                 tmax[rr], with_uv=True)
            if blocker_mask is not None:
                h &= blocker_mask[geo.object_id[tri]]
            if passthrough is not None:
                through = h & passthrough[tri]
                if record is not None and through.any():
                    record.append((rr[through], tri[through],
                                   np.stack([u[through], v[through]], axis=1)))
                h &= ~passthrough[tri]
            hit[rr[h]] = True
    return hit


def _intersect(o, d, v0, e1, e2, tmin, tmax, with_uv: bool = False):
    """Möller–Trumbore, double-sided, vectorised (optionally with the hit's u, v)."""
    p = np.cross(d, e2)
    det = np.sum(e1 * p, axis=1)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = o - v0
    u = np.sum(s * p, axis=1) * inv
    q = np.cross(s, e1)
    v = np.sum(d * q, axis=1) * inv
    t = np.sum(e2 * q, axis=1) * inv
    h = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > tmin) & (t < tmax)
    return (h, u, v) if with_uv else h
