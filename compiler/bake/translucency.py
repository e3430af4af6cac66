"""The translucency pass at bake time (paper section 6.2, issue #16).

For a bake with subsurface materials (a ``bssrdf_burley`` lobe of non-zero weight,
``closures.subsurface_terms``), :func:`build_translucency` makes

* **irradiance points** over every instance that a visible subsurface sample belongs to
  (Cycles finds exit points on the same object): each triangle is cut into ``k * k``
  equal sub-triangles, one point at each centroid with its area, so the spacing is at
  most :data:`SPACING` of the smallest profile width ``d`` seen at the bake (bounded by
  ``max_points``, with a diagnostic when the bound wins);
* a **hierarchy** over them per instance (a binary BVH by median splits, Jensen and
  Buhler 2002): the points are stored in tree order so every node is a contiguous range,
  with its area, area-weighted centre and bounding radius;
* per visible subsurface shading sample, the static **lookup list**: the nodes that
  stand for the surface around it, chosen by the solid-angle criterion ``radius <
  theta * distance`` (single points otherwise), with their distances and Cycles'
  disk-sampling factor (:func:`disk_mis_factor`, its sign: facing the entry or not), as
  CSR arrays like the IFB.  ``theta = 0`` gives every point within reach: the
  brute-force reference of the same integral (:func:`lookups`).

At run time (:func:`gather_samples`, the numpy definition; ``runtime/translucency.py``
its GL twin) the irradiance at the points (:func:`point_irradiance`, per light with its
shadows) is averaged up the hierarchy (:func:`node_values`) and summed over each
sample's lookups with the profile evaluated from the current Subsurface Radius, Scale
and Weight (editable).  The lookups reach ``REACH_MARGIN`` times the bake's largest
truncation radius (``16 d``).

Progressive levels: a coarse level shades one point in :func:`coarse_point_stride`
(as sparse as its shading samples) and each value stands for its patch of the tree
order (:func:`point_subset`); the full level shades every point, as the reference.

The points' irradiance is shaded by the numpy backend here (the definition) and by the
GLSL kernel in a GL session (``runtime/translucency.GLIrradiance``, the same white
Lambert compiled like a material); shadows come from the CPU tracer in both.

Limits (issue #16, left): the lists are not tiled nor compressed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from .. import ir
from ..backends import numpy_backend as nb
from ..closures import subsurface_terms
from ..scene import SceneSnapshot
from ..subsurface import BURLEY_TRUNCATE, D_DIFFUSE, burley_d, channel_reach
from .geometry import geometry_inputs

#: Point spacing as a share of the smallest profile width ``d`` (at the bake's values).
SPACING = 0.5
#: Most irradiance points a bake makes (memory and bake time); coarser spacing beyond.
MAX_POINTS = 200_000
#: The solid-angle criterion: a node stands for its points when its bounding radius is
#: below ``THETA`` times its distance.
THETA = 0.3
#: Lookups reach this many times the bake's largest truncation radius, so Radius and
#: Scale can grow by as much after the bake.
REACH_MARGIN = 2.0
#: A sample whose lookups weigh less than this in total gets no translucency.
WSUM_MIN = 1e-12


@dataclass
class Translucency:
    """The static part of the translucency pass (points in tree order, nodes, lookups)."""

    programs: dict[str, ir.Program]  # material -> its subsurface terms (sss_* outputs)
    point_instance: np.ndarray  # (m,) index into BakeResult.instances
    point_triangle: np.ndarray  # (m,)
    point_bary: np.ndarray  # (m, 2) float32, as the shading samples'
    point_area: np.ndarray  # (m,) float32, world-space
    node_lo: np.ndarray  # (k,) int32: the node's points are lo:hi
    node_hi: np.ndarray
    node_area: np.ndarray  # (k,) float32
    node_center: np.ndarray  # (k, 3) float32, area-weighted
    node_radius: np.ndarray  # (k,) float32, about the centre
    node_normal: np.ndarray  # (k, 3) float32, area-weighted mean outward normal
    node_left: np.ndarray  # (k,) int32 children (-1: a single point)
    node_right: np.ndarray
    sample_root: np.ndarray  # (s,) the root node of each sample's instance
    samples: np.ndarray  # (s,) int64: the visible subsurface shading samples
    offsets: np.ndarray  # (s + 1,) int64: CSR into lookup_*
    lookup_node: np.ndarray  # (L,) int32
    lookup_dist: np.ndarray  # (L,) float32
    lookup_g: np.ndarray  # (L,) float32: Cycles' disk-MIS factor, negative: back-facing
    stats: dict[str, Any] = field(default_factory=dict)
    diagnostics: list[str] = field(default_factory=list)

    @property
    def points(self) -> int:
        """Irradiance points."""
        return len(self.point_area)


# --------------------------------------------------------------------------- geometry


def _tri_world(scene: SceneSnapshot, inst_name: str) -> tuple[np.ndarray, np.ndarray]:
    """World-space corners ``(t, 3, 3)`` and corner normals ``(t, 3, 3)`` of an instance."""
    inst = scene.instance(inst_name)
    mesh = scene.meshes[inst.mesh]
    m = np.asarray(inst.matrix_world, dtype=np.float64)
    corners = mesh.positions[mesh.triangles].astype(np.float64) @ m[:3, :3].T + m[:3, 3]
    nm = np.linalg.inv(m[:3, :3]).T
    normals = mesh.corner_normals.astype(np.float64) @ nm.T
    return corners, normals


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.divide(v, n, out=np.zeros_like(v), where=n > 0)


def point_geometry(scene: SceneSnapshot, instances: Sequence[str], inst: np.ndarray,
                   tri: np.ndarray, bary: np.ndarray) -> dict[str, np.ndarray]:
    """World ``P``, outward smooth ``N`` and outward ``Ng`` at surface points.

    Unlike the shading samples' geometry inputs nothing is flipped toward the camera:
    the points light the inside of the object from whichever side the light comes."""
    n = len(tri)
    out = {k: np.zeros((n, 3)) for k in ("P", "N", "Ng")}
    b = np.asarray(bary, dtype=np.float64)
    w = np.stack([1.0 - b[:, 0] - b[:, 1], b[:, 0], b[:, 1]], axis=1)
    for k in np.unique(inst):
        sel = np.nonzero(inst == k)[0]
        corners, normals = _tri_world(scene, instances[k])
        c, nn = corners[tri[sel]], normals[tri[sel]]
        out["P"][sel] = np.einsum("kc,kcd->kd", w[sel], c)
        ng = _unit(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]))
        m = np.asarray(scene.instance(instances[k]).matrix_world, dtype=np.float64)
        if np.linalg.det(m[:3, :3]) < 0:
            ng = -ng
        out["Ng"][sel] = ng
        out["N"][sel] = _unit(np.einsum("kc,kcd->kd", w[sel], nn))
    return out


def _subdivide(k: int) -> tuple[np.ndarray, float]:
    """Barycentric centroids (b1, b2) of the ``k * k`` equal sub-triangles, and 1 / k^2."""
    pts = []
    for i in range(k):
        for j in range(k - i):
            pts.append(((i + 1.0 / 3.0) / k, (j + 1.0 / 3.0) / k))
            if i + j < k - 1:
                pts.append(((i + 2.0 / 3.0) / k, (j + 2.0 / 3.0) / k))
    return np.asarray(pts, dtype=np.float64), 1.0 / (k * k)


def sample_points(scene: SceneSnapshot, instances: Sequence[str], which: Sequence[int],
                  spacing: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Points of spacing ``spacing`` over the instances ``which``: (instance, triangle,
    barycentrics, area)."""
    parts: list[tuple[np.ndarray, ...]] = []
    for k in which:
        corners, _ = _tri_world(scene, instances[k])
        area = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0],
                                             corners[:, 2] - corners[:, 0]), axis=1)
        subdiv = np.maximum(np.ceil(np.sqrt(area / (spacing * spacing))), 1).astype(int)
        for s in np.unique(subdiv):
            tris = np.nonzero((subdiv == s) & (area > 0))[0]
            if not len(tris):
                continue
            bc, share = _subdivide(int(s))
            t = np.repeat(tris, len(bc))
            parts.append((np.full(len(t), k, np.int32), t.astype(np.int64),
                          np.tile(bc, (len(tris), 1)).astype(np.float32),
                          (area[t] * share).astype(np.float32)))
    if not parts:
        return (np.zeros(0, np.int32), np.zeros(0, np.int64), np.zeros((0, 2), np.float32),
                np.zeros(0, np.float32))
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(4))  # type: ignore


def instance_area(scene: SceneSnapshot, instances: Sequence[str], which: Sequence[int]
                  ) -> float:
    """Total world-space surface area of the instances ``which``."""
    total = 0.0
    for k in which:
        c, _ = _tri_world(scene, instances[k])
        total += float(0.5 * np.linalg.norm(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]),
                                            axis=1).sum())
    return total


# --------------------------------------------------------------------------- hierarchy


def build_hierarchy(P: np.ndarray, area: np.ndarray, group: np.ndarray,
                    normals: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray],
                                                  np.ndarray]:
    """A BVH over the points of each group (instance): median splits on the longest
    axis down to single points.

    Returns the point order (tree order), the node arrays (``lo``, ``hi``, ``area``,
    ``center``, ``radius``, ``normal``, ``left``, ``right``; ``left = -1`` for a leaf)
    and each
    group's root node (-1 for a group with no point).
    """
    order = np.argsort(group, kind="stable")
    lo_l, hi_l, left, right = [], [], [], []
    roots = np.full(int(group.max()) + 1 if len(group) else 0, -1, np.int64)
    bounds = np.searchsorted(group[order], np.arange(len(roots) + 1))
    stack: list[tuple[int, int, int, bool]] = []  # (lo, hi, parent, is_left)
    for g in range(len(roots)):
        if bounds[g + 1] > bounds[g]:
            stack.append((int(bounds[g]), int(bounds[g + 1]), -1 - g, True))
    while stack:
        lo, hi, parent, is_left = stack.pop()
        k = len(lo_l)
        lo_l.append(lo)
        hi_l.append(hi)
        left.append(-1)
        right.append(-1)
        if parent < 0:
            roots[-1 - parent] = k
        elif is_left:
            left[parent] = k
        else:
            right[parent] = k
        if hi - lo > 1:
            idx = order[lo:hi]
            pts = P[idx]
            axis = int(np.argmax(pts.max(axis=0) - pts.min(axis=0)))
            mid = (hi - lo) // 2
            part = np.argpartition(pts[:, axis], mid)
            order[lo:hi] = idx[part]
            stack.append((lo + mid, hi, k, False))
            stack.append((lo, lo + mid, k, True))
    lo_a, hi_a = np.asarray(lo_l, np.int64), np.asarray(hi_l, np.int64)
    a = area[order].astype(np.float64)
    cum_a = np.concatenate([[0.0], np.cumsum(a)])
    cum_p = np.concatenate([np.zeros((1, 3)), np.cumsum(P[order] * a[:, None], axis=0)])
    node_area = cum_a[hi_a] - cum_a[lo_a]
    cum_n = np.concatenate([np.zeros((1, 3)), np.cumsum(normals[order] * a[:, None], axis=0)])
    normal = _unit(cum_n[hi_a] - cum_n[lo_a])
    center = (cum_p[hi_a] - cum_p[lo_a]) / np.maximum(node_area, 1e-300)[:, None]
    # Bounding radius about the centre (each point a disk of its own radius too).
    rho = np.sqrt(a / math.pi)
    radius = np.zeros(len(lo_a))
    Po = P[order]
    for k in np.nonzero(hi_a - lo_a > 1)[0]:
        d = np.linalg.norm(Po[lo_a[k]:hi_a[k]] - center[k], axis=1) + rho[lo_a[k]:hi_a[k]]
        radius[k] = d.max()
    leaf = hi_a - lo_a == 1
    radius[leaf] = rho[lo_a[leaf]]
    nodes = {"lo": lo_a.astype(np.int32), "hi": hi_a.astype(np.int32),
             "area": node_area.astype(np.float32), "center": center.astype(np.float32),
             "radius": radius.astype(np.float32), "normal": normal.astype(np.float32),
             "left": np.asarray(left, np.int64),
             "right": np.asarray(right, np.int64)}
    return order, nodes, roots


def make_orthonormals(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cycles' ``make_orthonormals``: the tangent frame (T, B) of unit normals ``n``."""
    x, y, z = n[:, 0], n[:, 1], n[:, 2]
    same = (x == y) & (x == z)
    a = np.where(same[:, None], np.stack([z - y, x + z, -y - x], 1),
                 np.stack([z - y, x - z, y - x], 1))
    a = _unit(a)
    return a, np.cross(n, a)


#: Cycles' probability of probing along the entry normal and each tangent.
AXIS_PICK = (0.5, 0.25, 0.25)


def disk_mis_factor(offset: np.ndarray, frame_n: np.ndarray, hit_n: np.ndarray,
                    area: np.ndarray) -> np.ndarray:
    """Cycles' disk sampling in one factor, ``G = sum_a alpha_a r / r_a`` (signed).

    Cycles probes along the entry's geometric normal (probability 1/2) or one of its
    tangents (1/4 each), evaluates the profile at the real distance ``r`` but divides
    by the pdf of the *disk* radius ``r_a`` (the distance perpendicular to the axis),
    and weights the axes by the power heuristic over ``pick_a |cos(axis, hit Ng)|``:
    so the surface kernel is the area profile at ``r`` times ``G``.  ``G = 1`` on the
    entry's own tangent plane; behind a thin slab ``r_a`` is much smaller than ``r``
    and ``G`` large (Cycles lets a back-lit thin part shine through with the singular
    weight of a point right below the entry).  ``r`` and ``r_a`` are regularised by the
    node's own disk (``area / 4 pi``, its mean square radius) so a point right behind
    gets its disk's average.  Negative: the node faces away from the entry.
    """
    t, b = make_orthonormals(frame_n)
    reg = np.asarray(area, np.float64) / (4.0 * math.pi)
    r2 = np.sum(offset * offset, axis=1)
    num = np.zeros(len(offset))
    den = np.zeros(len(offset))
    g = np.zeros(len(offset))
    axes = (frame_n, t, b)
    for axis, pick in zip(axes, AXIS_PICK):
        p = pick * np.abs(np.sum(axis * hit_n, axis=1))
        h = np.sum(offset * axis, axis=1)
        ra = np.sqrt(np.maximum(r2 - h * h, 0.0) + reg)
        num_a = p * p
        g += num_a * np.sqrt(r2 + reg) / ra
        den += num_a
        num += num_a
    g = np.where(den > 0, g / np.maximum(den, 1e-300), 1.0)
    facing = np.sum(frame_n * hit_n, axis=1) >= 0.0
    return np.where(facing, g, -g)


def build_lookups(X: np.ndarray, roots: np.ndarray, nodes: Mapping[str, np.ndarray],
                  theta: float, reach: float, Ng: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per query point ``X[i]`` (starting at node ``roots[i]``), the nodes that stand for
    the surface within ``reach``: a node is taken whole when its radius is below
    ``theta`` times its centre's distance (or it is one point), opened otherwise, and
    dropped when all of it is farther than ``reach``.  CSR (offsets, node, distance,
    :func:`disk_mis_factor` with the query's geometric normal ``Ng``; 1 without)."""
    center = nodes["center"].astype(np.float64)
    radius = nodes["radius"].astype(np.float64)
    left, right = nodes["left"], nodes["right"]
    q = np.nonzero(roots >= 0)[0]
    fq, fn = q, roots[q]
    got_q, got_n, got_d = [], [], []
    while len(fq):
        dist = np.linalg.norm(X[fq] - center[fn], axis=1)
        keep = dist - radius[fn] <= reach
        fq, fn, dist = fq[keep], fn[keep], dist[keep]
        leaf = left[fn] < 0
        take = leaf | (radius[fn] < theta * dist)
        got_q.append(fq[take])
        got_n.append(fn[take])
        got_d.append(dist[take])
        oq, on = fq[~take], fn[~take]
        fq = np.concatenate([oq, oq])
        fn = np.concatenate([left[on], right[on]])
    qq = np.concatenate(got_q) if got_q else np.zeros(0, np.int64)
    nn = np.concatenate(got_n) if got_n else np.zeros(0, np.int64)
    dd = np.concatenate(got_d) if got_d else np.zeros(0)
    srt = np.lexsort((nn, qq))
    qq, nn, dd = qq[srt], nn[srt], dd[srt]
    if Ng is None:
        g = np.ones(len(nn))
    else:
        g = disk_mis_factor(center[nn] - X[qq], Ng[qq].astype(np.float64),
                            nodes["normal"][nn].astype(np.float64),
                            nodes["area"][nn].astype(np.float64))
    counts = np.bincount(qq, minlength=len(X))
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    return offsets, nn.astype(np.int32), dd.astype(np.float32), g.astype(np.float32)


# --------------------------------------------------------------------------- bake stage


def subsurface_programs(programs: Mapping[str, ir.Program]) -> dict[str, ir.Program]:
    """Per material (its surface program), the subsurface terms of those that have any."""
    out = {}
    for name, prog in programs.items():
        terms = subsurface_terms(prog)
        if terms is not None:
            out[name] = terms
    return out


def sample_parameters(result: Any, programs: Mapping[str, ir.Program],
                      params: Mapping[str, Any] | None = None,
                      images: dict[str, np.ndarray] | None = None,
                      rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per visible subsurface shading sample (material order), the weight and radius
    (RGB each) of its material's subsurface terms, with ``params`` for the
    editable inputs: the numpy definition of the dynamic part of the pass.  ``rows``:
    only these samples (indices into that order), in their order."""
    from .baker import _geom_names, _images, load_images

    order = subsurface_samples(result, programs)
    pick = np.arange(len(order)) if rows is None else np.asarray(rows, np.int64)
    want = order[pick]
    w_out, r_out = np.zeros((len(pick), 3)), np.zeros((len(pick), 3))
    images = {} if images is None else images
    for mb in result.materials:
        prog = programs.get(mb.name)
        if prog is None or mb.count == 0:
            continue
        at = np.flatnonzero((want >= mb.start) & (want < mb.start + mb.count))
        if not len(at):
            continue
        idx = want[at]
        geom = geometry_inputs(result.scene, result.instances, result.sample_instance[idx],
                               result.sample_triangle[idx], result.sample_bary[idx],
                               _geom_names(prog))
        env = nb.Env(n=len(idx), geom=geom, params=dict(params or {}),
                     images=load_images(result.scene, _images(prog), images),
                     sample_index=idx)
        got = nb.evaluate(prog, env)
        w_out[at] = np.broadcast_to(np.asarray(got["sss_weight"], np.float64).reshape(-1, 3),
                                    (len(idx), 3))
        r_out[at] = np.broadcast_to(np.asarray(got["sss_radius"], np.float64).reshape(-1, 3),
                                    (len(idx), 3))
    return w_out, r_out


def split_scattering_inputs(program: ir.Program, dynamic: frozenset[str]) -> Any:
    """A material's subsurface terms (:func:`subsurface_terms`) specialized as a
    material is (paper 3.2; ``program.specialize_passes`` then ``passes.split``): a
    static program of the channels and a dynamic one that reads them and the
    editable inputs ``dynamic``, with outputs ``sss_weight`` and ``sss_radius``.  A
    session evaluates the static part once per sample and only the dynamic part after
    an edit (a Subsurface Scale edit: one multiply per sample).  Raises
    ``passes.manager.CompileError`` where the terms cannot be split."""
    from ..closures import SUBSURFACE_OUTPUTS
    from ..passes.manager import PassContext, PassManager
    from ..passes.split import split
    from ..program import specialize_passes

    ctx = PassContext(dynamic=set(dynamic))
    optimized = PassManager(specialize_passes()).run(program, ctx)
    return split(optimized, ctx.analysis["dependence"], ctx, SUBSURFACE_OUTPUTS)


def subsurface_samples(result: Any, programs: Mapping[str, ir.Program]) -> np.ndarray:
    """The ordered shading samples of the materials with subsurface terms."""
    parts = [np.arange(mb.start, mb.start + mb.count) for mb in result.materials
             if mb.name in programs and mb.count]
    return np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, np.int64)


def build_translucency(result: Any, surface_programs: Mapping[str, ir.Program],
                       theta: float = THETA, max_points: int | None = None,
                       spacing: float | None = None) -> Translucency | None:
    """The translucency pass's static data for a bake (None: no subsurface material has
    a visible sample, and nothing is made).  ``surface_programs``: each material's
    surface program (``CompiledMaterial.source``); ``spacing`` overrides the point
    spacing (world units); ``max_points``: the points' budget (None: :data:`MAX_POINTS`)."""
    max_points = MAX_POINTS if max_points is None else int(max_points)
    programs = subsurface_programs(surface_programs)
    samples = subsurface_samples(result, programs)
    if not len(samples):
        return None
    scene = result.scene
    diags: list[str] = []
    weight, radius = sample_parameters(result, programs)
    d = burley_d(radius)
    live = (d > D_DIFFUSE) & (weight > 0)
    d_min = float(d[live].min()) if live.any() else 0.0
    d_max = float(d[live].max()) if live.any() else 0.0
    inst_of = result.sample_instance[samples]
    which = sorted(int(k) for k in np.unique(inst_of))
    total_area = instance_area(scene, result.instances, which)
    if spacing is None:
        spacing = SPACING * d_min if d_min > 0 else math.sqrt(total_area / 1000.0)
        floor = math.sqrt(total_area / max_points)
        if spacing < floor:
            diags.append(f"info: translucency: {max_points} irradiance points space "
                         f"{floor:.3g} apart, coarser than {SPACING} x the smallest "
                         f"scattering width d = {d_min:.3g} (the disk weights keep the "
                         f"total right; the finest detail is blurred)")
            spacing = floor
    inst, tri, bary, area = sample_points(scene, result.instances, which, spacing)
    geo = point_geometry(scene, result.instances, inst, tri, bary)
    order, nodes, roots = build_hierarchy(geo["P"], area.astype(np.float64), inst,
                                          geo["Ng"])
    reach = REACH_MARGIN * BURLEY_TRUNCATE * max(d_max, spacing)
    # The entry frame is the sample's geometric normal as Cycles' disk sees it (sd->Ng,
    # toward the viewer).
    g_in = geometry_inputs(scene, result.instances, result.sample_instance[samples],
                           result.sample_triangle[samples], result.sample_bary[samples],
                           {"P", "Ng"})
    Xs = g_in["P"].astype(np.float64)
    sample_root = roots[inst_of]
    offsets, lnode, ldist, lg = build_lookups(Xs, sample_root, nodes, theta, reach,
                                              g_in["Ng"].astype(np.float64))
    mixed = [n for n, p in programs.items() if _lobes(surface_programs[n]) > 1]
    if mixed:
        diags.append(f"info: translucency: materials {', '.join(repr(m) for m in mixed)} "
                     f"mix several subsurface lobes: their weights add, the first lobe's "
                     f"radius is used")
    tr = Translucency(
        programs=programs, point_instance=inst[order], point_triangle=tri[order],
        point_bary=bary[order], point_area=area[order],
        node_lo=nodes["lo"], node_hi=nodes["hi"], node_area=nodes["area"],
        node_center=nodes["center"], node_radius=nodes["radius"],
        node_normal=nodes["normal"], node_left=nodes["left"].astype(np.int32),
        node_right=nodes["right"].astype(np.int32),
        sample_root=sample_root.astype(np.int32), samples=samples,
        offsets=offsets, lookup_node=lnode, lookup_dist=ldist, lookup_g=lg,
        diagnostics=diags)
    tr.stats = {"points": int(len(area)), "nodes": int(len(nodes["lo"])),
                "samples": int(len(samples)), "lookups": int(len(lnode)),
                "lookups_per_sample": float(len(lnode) / max(len(samples), 1)),
                "spacing": float(spacing), "d_min": d_min, "d_max": d_max,
                "reach": float(reach), "theta": float(theta),
                "materials": sorted(programs)}
    return tr


def _lobes(program: ir.Program) -> int:
    from ..closures import LOBES, SUBSURFACE, flatten

    return sum(1 for _, lb in flatten(program.output("surface"))
               if LOBES[lb.op][0] == SUBSURFACE)


def lookups(tr: Translucency, result: Any, theta: float,
            subset: np.ndarray | None = None) -> Translucency:
    """The same pass with the lookup lists made with another ``theta`` over the same
    hierarchy; ``theta = 0``: every point within reach one by one, the brute-force
    reference the hierarchy's error is measured against.  ``subset``: only these of
    the subsurface samples (indices into ``tr.samples``; the brute force of a full
    frame is too long beyond test resolutions)."""
    if subset is not None:
        tr = Translucency(**{**tr.__dict__})
        tr.samples, tr.sample_root = tr.samples[subset], tr.sample_root[subset]
    g_in = geometry_inputs(result.scene, result.instances,
                           result.sample_instance[tr.samples],
                           result.sample_triangle[tr.samples], result.sample_bary[tr.samples],
                           {"P", "Ng"})
    nodes = {"center": tr.node_center, "radius": tr.node_radius, "left": tr.node_left,
             "right": tr.node_right, "normal": tr.node_normal, "area": tr.node_area}
    offsets, lnode, ldist, lg = build_lookups(g_in["P"].astype(np.float64), tr.sample_root,
                                              nodes, theta, tr.stats["reach"],
                                              g_in["Ng"].astype(np.float64))
    out = Translucency(**{**tr.__dict__})
    out.offsets, out.lookup_node, out.lookup_dist, out.lookup_g = offsets, lnode, ldist, lg
    out.stats = {**tr.stats, "theta": float(theta), "lookups": int(len(lnode)),
                 "lookups_per_sample": float(len(lnode) / max(len(tr.samples), 1))}
    return out


# --------------------------------------------------------------------------- numpy definition


@lru_cache(maxsize=None)
def irradiance_surface() -> ir.Program:
    """A white Lambert surface: its radiance is the irradiance over pi (Cycles' exit
    BSDF, weight 1, at the exit point's normal).  The material program; the GL twin
    compiles it like any material."""
    white = ir.bsdf_diffuse(color=ir.const((1.0, 1.0, 1.0), ir.COLOR), N=ir.geom("N"))
    return ir.surface_program("(translucency irradiance)", white)


@lru_cache(maxsize=None)
def _irradiance_program() -> ir.Program:
    from ..closures import lower_surface

    return lower_surface(irradiance_surface())


PointShader = Callable[[nb.LightInstance, "np.ndarray | None", np.ndarray], np.ndarray]
#: (light, instance, P, Ng, receive, index) -> visibility (n, samples) or None.
PointVisibility = Callable[[Any, nb.LightInstance, np.ndarray, np.ndarray,
                            "np.ndarray | None", np.ndarray], "np.ndarray | None"]


def irradiance_geometry(result: Any, tr: Translucency) -> dict[str, np.ndarray]:
    """What :func:`point_irradiance` shades at every point (float32 ``P``, ``N``,
    ``Ng``): a session computes it once and hands it back on every call."""
    geo = point_geometry(result.scene, result.instances, tr.point_instance,
                         tr.point_triangle, tr.point_bary)
    return {k: geo[k].astype(np.float32) for k in ("P", "N", "Ng")}


def coarse_point_stride(level: int) -> int:
    """Points one irradiance value stands for at ``level``: a coarse level shades a
    subset as sparse as its shading samples (block ``b``: one point in ``b * b``), the
    full level every point (issue #16: the paper reshaded the whole buffer first)."""
    from .ifb import LEVEL_BLOCKS, LEVELS

    return 1 if level >= LEVELS - 1 else LEVEL_BLOCKS[level] ** 2


#: Rings of each lookup's disk weight at the coarse levels (levels 0 and 1), instead of
#: :data:`subsurface.DISK_RINGS`: after a scattering edit the profile is most of a coarse
#: level's cost (measured at 480x270, the bundled scene: 912 rows x 416 lookups at
#: level 0, 30 ms with 8 rings); the full levels keep every ring.
COARSE_DISK_RINGS = 2


def disk_rings(level: int) -> int:
    """Rings of the disk weights ``level`` evaluates (fewer at the coarse levels, as
    its irradiance is at fewer points: :func:`coarse_point_stride`)."""
    from ..subsurface import DISK_RINGS

    return COARSE_DISK_RINGS if level < 2 else DISK_RINGS


def point_subset(tr: Translucency, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """``(subset, owner)``: the points a coarse level shades and, per point, the index
    into ``subset`` of the one that stands for it.

    Points are in tree order, so ``stride`` consecutive points of one instance are a
    compact patch of its surface (a subtree, or two); the middle one stands for the
    patch, and a patch never crosses into another instance.  ``stride`` 1: every point
    for itself."""
    m = tr.points
    j = np.arange(m)
    if stride <= 1 or m == 0:
        return j, j
    inst = np.asarray(tr.point_instance)
    cut = np.flatnonzero(inst[1:] != inst[:-1]) + 1
    starts = np.concatenate([[0], cut])
    ends = np.concatenate([cut, [m]])
    run = np.repeat(np.arange(len(starts)), ends - starts)
    lo, hi = starts[run], ends[run]
    middle = np.minimum(lo + ((j - lo) // stride) * stride + stride // 2, hi - 1)
    subset, owner = np.unique(middle, return_inverse=True)
    return subset, owner.reshape(-1)


def point_irradiance(result: Any, tr: Translucency, lights: Sequence[nb.LightInstance],
                     shadows: Any = None, subset: np.ndarray | None = None,
                     geometry: Mapping[str, np.ndarray] | None = None,
                     light_objects: Mapping[str, Any] | None = None,
                     shader: PointShader | None = None,
                     visibility: PointVisibility | None = None) -> list[np.ndarray]:
    """Per light instance, ``E / pi`` (RGB) at every irradiance point (or at the points
    ``subset``, in its order), with the light's shadows through the CPU tracer
    ``shadows`` (a ``shade.ShadowContext``; None: none) and its light linking.  Linear
    in the light, so the light cache applies.  ``geometry``: :func:`irradiance_geometry`
    when the caller keeps it (None: computed here).  ``light_objects``: the scene
    lights by name whose cast flag and linking apply (a session's edited ones; None:
    the bake's).  ``shader(light, visibility, index)``: shades the points ``index``
    (None: the numpy backend, the definition; ``runtime/translucency.GLIrradiance`` is
    its GL twin).  ``visibility(light, instance, P, Ng, receive, index)``: the shadows
    at the points (None: ``shade.light_visibility`` through ``shadows``, rays made in
    numpy; a session passes its own tracer's, rays made by the GLSL light function)."""
    from . import shade
    from ..scene import Light

    scene = result.scene
    geo = irradiance_geometry(result, tr) if geometry is None else geometry
    index = np.arange(tr.points) if subset is None else np.asarray(subset, np.int64)
    P, Ng, N = geo["P"][index], geo["Ng"][index], geo["N"][index]
    env_geom = {"P": P, "N": N, "I": N}
    prog = _irradiance_program()
    by_name = {lt.name: lt for lt in scene.lights}
    by_name.update(light_objects or {})
    inst = tr.point_instance[index]
    out = []
    for li in lights:
        lt = by_name.get(li.name, Light(li.name, type="SUN"))
        recv = shade.receiver_mask(scene, lt, result.instances, inst)
        if visibility is None:
            vis = shade.light_visibility(shadows, scene, lt, li, P, Ng, recv, index)
        else:
            vis = visibility(lt, li, P, Ng, recv, index)
        if shader is not None:
            out.append(np.asarray(shader(li, vis, index), np.float64))
            continue
        env = nb.Env(n=len(index), geom=env_geom, sample_index=index)
        out.append(nb.shade(prog, env, [li], [vis], include_emission=False, normals=Ng))
    return out


def node_values(tr: Translucency, point_values: np.ndarray) -> np.ndarray:
    """Area-weighted mean of ``point_values`` (m, 3) over every node's points: the
    accumulation up the hierarchy (points are in tree order, so prefix sums)."""
    a = tr.point_area.astype(np.float64)[:, None]
    cum = np.concatenate([np.zeros((1, 3)), np.cumsum(point_values * a, axis=0)])
    lo, hi = tr.node_lo.astype(np.int64), tr.node_hi.astype(np.int64)
    return (cum[hi] - cum[lo]) / np.maximum(tr.node_area.astype(np.float64), 1e-300)[:, None]


def lookup_rows(tr: Translucency, rows: np.ndarray) -> np.ndarray:
    """Indices into the lookup arrays of the samples ``rows`` (indices into
    ``tr.samples``), row after row."""
    rows = np.asarray(rows, np.int64)
    lo = tr.offsets[rows].astype(np.int64)
    counts = tr.offsets[rows + 1].astype(np.int64) - lo
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    return np.repeat(lo - starts, counts) + np.arange(int(counts.sum()))


def gather_samples(tr: Translucency, node_vals: np.ndarray, weight: np.ndarray,
                   radius: np.ndarray, rows: np.ndarray | None = None,
                   rings: int | None = None) -> np.ndarray:
    """Per subsurface shading sample, ``weight * sum over its lookups of the profile
    integrated over the node's disk times the node's E / pi`` (RGB): the numpy
    definition of the run-time gather, the profile evaluated from the current inputs.
    ``rows``: only these samples (indices into ``tr.samples``; their rows, in order);
    ``rings``: of each disk weight (:func:`disk_rings`; None: all of them)."""
    if rows is None:
        rows = np.arange(len(tr.samples))
        which = slice(None)
    else:
        rows = np.asarray(rows, np.int64)
        which = lookup_rows(tr, rows)
    weight, radius = weight[rows], radius[rows]
    d = burley_d(radius)
    counts = tr.offsets[rows + 1] - tr.offsets[rows]
    owner = np.repeat(np.arange(len(rows)), counts)
    lnode = tr.lookup_node[which]
    g = tr.lookup_g[which].astype(np.float64)
    area = tr.node_area[lnode].astype(np.float64)
    dist = tr.lookup_dist[which].astype(np.float64)
    # The disk radius Cycles divides by (regularised as disk_mis_factor's): r / G.
    s_eff = np.sqrt(dist * dist + area / (4.0 * math.pi)) / np.maximum(np.abs(g), 1e-30)
    phi = channel_reach(s_eff, dist, d[owner])
    w = disk_weight_rows(dist, area, d[owner], rings) * (np.abs(g) * phi)[:, None]
    g = g[:, None]
    contrib = w * node_vals[lnode]
    facing = g > 0
    n = len(rows)
    front, back, wsum = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    for c in range(3):
        front[:, c] = np.bincount(owner, weights=np.where(facing[:, 0], contrib[:, c], 0.0),
                                  minlength=n)
        back[:, c] = np.bincount(owner, weights=np.where(facing[:, 0], 0.0, contrib[:, c]),
                                 minlength=n)
        wsum[:, c] = np.bincount(owner, weights=np.where(facing[:, 0], w[:, c], 0.0),
                                 minlength=n)
    # Points coarser than d leave gaps and overlaps between their disks: there the
    # surface facing the entry is normalised by its weight (a flat lit surface returns
    # weight x E/pi exactly, as Cycles).  Points finer than d integrate the kernel
    # itself (a curved surface's own total, as Cycles' probes see it); in between, a
    # blend.  What faces away (the far side of a thin part) always adds on top.
    t = coarse_share(tr.stats["spacing"], d)
    norm = (1.0 - t) + t / np.maximum(wsum, WSUM_MIN)
    return weight * (front * norm + back)


def coarse_share(spacing: float, d: np.ndarray) -> np.ndarray:
    """How far the points are coarser than the profile: 0 for ``d >= 2 spacing``, 1 for
    ``d <= spacing`` (the share of the gather normalised by its own weight)."""
    return np.clip(2.0 * spacing / np.maximum(d, 1e-300) - 1.0, 0.0, 1.0)


def disk_weight_rows(dist: np.ndarray, area: np.ndarray, d: np.ndarray,
                     rings: int | None = None) -> np.ndarray:
    """:func:`subsurface.disk_weight` per lookup row, per channel (``d``: (L, 3));
    ``rings`` as there (None: :data:`subsurface.DISK_RINGS`)."""
    from ..subsurface import DISK_RINGS, disk_weight

    return disk_weight(dist.astype(np.float64)[:, None], area.astype(np.float64)[:, None], d,
                       DISK_RINGS if rings is None else int(rings))


def translucency_colors(result: Any, tr: Translucency, lights: Sequence[nb.LightInstance],
                        shadows: Any = None, params: Mapping[str, Any] | None = None
                        ) -> np.ndarray:
    """The pass's colours ``(n, 3)`` for every ordered shading sample (zero off the
    subsurface materials): what the reference adds to its shading before the gather."""
    out = np.zeros((len(result.sample_triangle), 3))
    if not lights:
        return out
    e = sum(point_irradiance(result, tr, lights, shadows))
    weight, radius = sample_parameters(result, tr.programs, params)
    out[tr.samples] = gather_samples(tr, node_values(tr, e), weight, radius)
    return out


# --------------------------------------------------------------------------- cache

#: The arrays of a :class:`Translucency` in the cache, stored as ``translucency_<name>``.
ARRAYS = ("point_instance", "point_triangle", "point_bary", "point_area", "node_lo",
          "node_hi", "node_area", "node_center", "node_radius", "node_normal", "node_left",
          "node_right", "sample_root", "samples", "offsets", "lookup_node", "lookup_dist",
          "lookup_g")


def to_cache(tr: Translucency) -> tuple[dict[str, np.ndarray], dict[str, Any], dict[str, Any]]:
    """The cache's share of the pass: arrays, documents (the subsurface programs) and
    the manifest entry (statistics, material names)."""
    from .. import ir_json

    arrays = {f"translucency_{k}": getattr(tr, k) for k in ARRAYS}
    docs = {f"translucency_{k}": ir_json.program_to_json(p)
            for k, p in enumerate(tr.programs.values())}
    entry = {"materials": list(tr.programs), "stats": tr.stats,
             "diagnostics": tr.diagnostics}
    return arrays, docs, entry


def from_cache(arrays: Mapping[str, np.ndarray], docs: Mapping[str, Any],
               entry: Mapping[str, Any] | None) -> Translucency | None:
    """The pass loaded back (None when the cache has none)."""
    from .. import ir_json

    if not entry:
        return None
    programs = {name: ir_json.program_from_json(docs[f"translucency_{k}"])
                for k, name in enumerate(entry["materials"])}
    return Translucency(programs=programs, stats=dict(entry["stats"]),
                        diagnostics=list(entry.get("diagnostics", [])),
                        **{k: np.asarray(arrays[f"translucency_{k}"]) for k in ARRAYS})
