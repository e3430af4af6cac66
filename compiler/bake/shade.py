"""Shading a bake: ray-traced shadows, light instances, the numpy preview, the gather.

What the baker, the runtime and the in-house reference share: the shadow geometry
(:func:`shadow_context`, transparent shadows included), the shadow rays of one light
(:func:`light_visibility`, :func:`trace_light`), the scene's light instances with their
sample counts (:func:`scene_lights`), the shading points and the gather through the
indirect framebuffer.  The *preview* (:func:`preview_colors`, the numpy twin of the
runtime) evaluates the dynamic programs from the cached channels only; the reference
itself (full, unspecialized shading) is :mod:`lightspeed.compiler.reference`.  Both
gather through the same indirect framebuffer, so their difference measures exactly what
specialization, caching and compression lose.

Light linking: a light reaches only the objects its receiver set contains; shadow
linking: only objects in its blocker set cast its shadows (``scene.LinkSet``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from ..backends import numpy_backend as nb
from ..lights import light_instance, light_program_for
from ..scene import Light, SceneSnapshot
from .baker import BakeResult, _geom_names, _images, load_images
from .bvh import BVH, ShadowGeometry, build_bvh, shadow_geometry, transmittance
from .geometry import geometry_inputs
from .ifb import LEVELS, resolve
from .needs import SESSION_WORLD_SAMPLES


#: The CPU ray tracers :func:`trace_light` can use: Embree when ``embreex`` imports,
#: else the numpy BVH (the definition the GLSL tracer is bit-equal to).
CPU_TRACERS = ("auto", "embree", "numpy")
#: Environment variable that forces the CPU tracer (``embree`` or ``numpy``).
CPU_TRACER_ENV = "LIGHTSPEED_CPU_TRACER"


class _NumpyRays:
    """The numpy BVH behind the interface of :class:`embree_rays.EmbreeRays`.

    Triangle indices in and out (``transparent``, ``transparency``) are the shadow
    context's geometry order; ``order`` maps BVH order to it (None: the same).
    """

    name = "numpy BVH"

    def __init__(self, bvh: BVH, order: np.ndarray | None = None) -> None:
        self.bvh = bvh
        self.order = order

    def transmittance(self, origin, direction, tmax, blocker_mask=None, transparent=None,
                      transparency=None) -> np.ndarray:
        """:func:`bvh.transmittance` over this BVH."""
        if self.order is not None and transparent is not None:
            order, fn = self.order, transparency
            transparent = np.asarray(transparent)[order]
            transparency = None if fn is None else (lambda t, uv: fn(order[t], uv))
        return transmittance(self.bvh, origin, direction, tmax, blocker_mask=blocker_mask,
                             transparent=transparent, transparency=transparency)

    def release(self) -> None:
        """Nothing to release."""


def resolve_cpu_tracer(choice: str | None = None) -> str:
    """``embree`` or ``numpy`` for a choice of :data:`CPU_TRACERS` (None: the
    environment's :data:`CPU_TRACER_ENV`, else ``auto``); ValueError for another name."""
    import os

    from .embree_rays import embree_available

    choice = (choice or os.environ.get(CPU_TRACER_ENV, "") or "auto").strip().lower()
    if choice not in CPU_TRACERS:
        raise ValueError(f"CPU tracer {choice!r}: expected one of {', '.join(CPU_TRACERS)}")
    if choice == "auto":
        return "embree" if embree_available() else "numpy"
    if choice == "embree" and not embree_available():
        from .embree_rays import EMBREE_MISSING_NOTE

        raise ValueError(f"CPU tracer 'embree' was asked for, but {EMBREE_MISSING_NOTE}")
    return choice


def cpu_tracer_name(choice: str | None = None) -> str:
    """What traces shadow rays on the CPU, for notes and reports (e.g. ``Embree 4
    (2 threads)`` or ``numpy BVH``)."""
    if resolve_cpu_tracer(choice) == "embree":
        from .embree_rays import default_threads

        n = default_threads()
        return f"Embree 4 ({n} thread{'s' if n != 1 else ''})"
    return _NumpyRays.name


@dataclass
class ShadowContext:
    """Shadow geometry, per-object lookups for linking, transparency, and the tracers.

    ``geometry`` fixes the triangle order that ``transparent`` (per triangle: lets light
    through) and ``transparency(triangles, bary)`` use. The numpy BVH (:attr:`bvh`, for
    the GLSL and numpy tracers) is built on first use, since Embree does not need it:
    a BVH over half a million triangles takes seconds in Python. ``cpu_tracer`` names
    the CPU tracer (:func:`resolve_cpu_tracer`); its scenes are built on the first ray
    and kept (:meth:`rays`) until :meth:`release`.
    """

    geometry: ShadowGeometry
    object_ids: dict[str, int]  # object name -> object id (largest id wins for instances)
    max_id: int
    transparent: np.ndarray | None = None  # per geometry triangle: lets light through
    transparency: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None
    cpu_tracer: str = "numpy"
    _bvh: BVH | None = None
    _order: np.ndarray | None = None  # BVH order -> geometry order (None: the same)
    _rays: Any = None

    @classmethod
    def from_bvh(cls, bvh: BVH, object_ids: dict[str, int], max_id: int,
                 **kw: Any) -> "ShadowContext":
        """A context over a BVH already built (its geometry order is the context's)."""
        return cls(bvh.geometry, object_ids, max_id, _bvh=bvh, **kw)

    @property
    def bvh(self) -> BVH:
        """The numpy BVH over the geometry, built on first use."""
        if self._bvh is None:
            self._bvh = build_bvh(self.geometry)
            self._order = self._bvh.order
        return self._bvh

    def rays(self) -> Any:
        """The CPU tracer over this geometry (Embree scenes or the numpy BVH)."""
        if self._rays is None:
            if self.cpu_tracer == "embree":
                from .embree_rays import EmbreeRays

                self._rays = EmbreeRays(self.geometry)
                self._rays.name = cpu_tracer_name("embree")
            else:
                bvh = self.bvh
                self._rays = _NumpyRays(bvh, self._order)
        return self._rays

    def release(self) -> None:
        """Drop the CPU tracer's scenes and threads (rebuilt on the next ray)."""
        if self._rays is not None:
            self._rays.release()
            self._rays = None


def shadow_context(scene: SceneSnapshot, result: BakeResult | None = None,
                   world: bool = False, cpu_tracer: str | None = None,
                   origin: np.ndarray | None = None) -> ShadowContext | None:
    """The shadow BVH, or None when no light casts shadows (nothing to build).

    With a bake ``result``, triangles of its transparent materials let light through,
    attenuated by the material's transparency at the hit (Cycles' transparent shadows;
    the mean over RGB, since visibility is one number per light sample).
    ``cpu_tracer``: which CPU tracer :func:`trace_light` uses (:data:`CPU_TRACERS`;
    None: :data:`CPU_TRACER_ENV`, else Embree when available).  ``origin``: the
    triangles are stored relative to it (rays must be too; None: world space).
    """
    tracer = resolve_cpu_tracer(cpu_tracer)
    if not world and not any(lt.cast_shadow for lt in scene.lights):
        return None
    geom = shadow_geometry(scene, origin)
    ids = {i.object_name: i.object_id for i in scene.instances}
    ctx = ShadowContext(geom, ids, max((i.object_id for i in scene.instances), default=0),
                        cpu_tracer=tracer)
    if result is not None:
        _add_transparency(ctx, scene, result)
    return ctx


def _add_transparency(ctx: ShadowContext, scene: SceneSnapshot, result: BakeResult) -> None:

    see_through = {m.name: m for m in result.materials if not m.opaque}
    g = ctx.geometry
    if not see_through or g.instance is None or g.triangle_count == 0:
        return
    names = [m.name for m in result.materials]
    all_instances = tuple(i.name for i in scene.instances)
    known = set(names)
    mat_of = np.full(g.triangle_count, -1, dtype=np.int64)
    for k in np.unique(g.instance):
        sel = g.instance == k
        inst = scene.instances[int(k)]
        slots = [m if m in known else None for m in (inst.materials or [""])]
        if all(s is None for s in slots):
            continue  # a material the camera never sees: its shadow is opaque
        table = np.array([names.index(s) if s is not None else -1 for s in slots])
        mi = scene.meshes[inst.mesh].material_index[g.triangle[sel]]
        mat_of[sel] = table[np.clip(mi, 0, len(table) - 1)]
    transparent = np.zeros(g.triangle_count, dtype=bool)
    for k, name in enumerate(names):
        if name in see_through:
            transparent |= mat_of == k
    if not transparent.any():
        return
    images: dict[str, np.ndarray] = {}

    def transparency(tri: np.ndarray, uv: np.ndarray) -> np.ndarray:
        out = np.zeros(len(tri))
        mats = mat_of[tri]
        for k in np.unique(mats):
            sel = np.nonzero(mats == k)[0]
            mb = result.materials[int(k)]
            prog = mb.lowered.with_outputs([("transparency", mb.lowered.output("transparency"))])
            geom = geometry_inputs(scene, all_instances, g.instance[tri[sel]],
                                   g.triangle[tri[sel]], uv[sel], _geom_names(prog))
            env = nb.Env(n=len(sel), geom=geom, images=load_images(scene, _images(prog), images))
            t = nb.full(np.asarray(nb.evaluate(prog, env)["transparency"], np.float64),
                        len(sel)).reshape(len(sel), -1)
            out[sel] = t.mean(axis=1)
        return out

    ctx.transparent = transparent
    ctx.transparency = transparency


def blocker_mask(ctx: ShadowContext, scene: SceneSnapshot, light: Light) -> np.ndarray | None:
    """Which object ids may block ``light`` (None: all casters)."""
    if light.blockers is None:
        return None
    mask = np.zeros(ctx.max_id + 1, dtype=bool)
    for inst in scene.instances:
        mask[inst.object_id] = light.blockers.contains(inst.object_name)
    return mask


def receiver_mask(scene: SceneSnapshot, light: Light, instances: tuple[str, ...],
                  sample_instance: np.ndarray) -> np.ndarray | None:
    """Per shading sample, whether ``light`` reaches it (None: all)."""
    if light.receivers is None:
        return None
    per_inst = np.array([light.receivers.contains(scene.instance(n).object_name)
                         for n in instances], dtype=bool)
    return per_inst[sample_instance]


def ray_offset(P: np.ndarray, Ng: np.ndarray, L: np.ndarray) -> np.ndarray:
    """Shadow ray origins: pushed off the surface along the geometric normal facing L.

    By ``max(1e-5, 1e-6 |P|)``: about 8 float32 ulps of the position, so the lift stays
    in proportion to float precision far from the origin (``1e-5 |P|`` was 1 m at 1e5 m
    and lost every contact shadow there).
    """
    # Reductions over 3 columns written out (the same sums, left to right, and maxima):
    # numpy's axis reductions cost more than the rest of the ray setup.
    side = np.sign(_sum3(Ng * L))[:, None]
    side = np.where(side == 0, 1.0, side)
    scale = np.maximum(1e-5, 1e-6 * _max3(np.abs(P)))[:, None]
    return P + Ng * side * scale


def _sum3(v: np.ndarray) -> np.ndarray:
    """``v.sum(axis=1)`` of ``(n, 3)`` values, summed left to right as numpy does."""
    return (v[:, 0] + v[:, 1]) + v[:, 2]


def _max3(v: np.ndarray) -> np.ndarray:
    """``v.max(axis=1)`` of ``(n, 3)`` values (NaN propagates, as there)."""
    return np.maximum(np.maximum(v[:, 0], v[:, 1]), v[:, 2])


#: How far each shadow ray starts along itself past the lifted origin, relative to the
#: origin's magnitude (about two float32 ulps: tnear, which no tracer is given). A shading
#: sample on a concave edge (a floor against a wall), lifted along its own face's normal,
#: stays in the adjacent face's plane and hit it at t ~ 1e-12: a false shadow along every
#: such edge. GLSL repeats it term by term (shaders/shadow_light.glsl, shadow_ray_setup.glsl).
RAY_TNEAR = 2.5e-7
#: tmax of a shadow ray as a fraction of the distance to the light sample.
RAY_SHORTEN = 1.0 - 1e-4


def shadow_rays(P: np.ndarray, Ng: np.ndarray, L: np.ndarray, distance: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The float32 shadow rays ``(origin, direction, tmax)`` toward light samples at
    ``distance`` along the unit directions ``L`` (float64 in): origins lifted off the
    surface (:func:`ray_offset`) and moved :data:`RAY_TNEAR` along the ray, tmax just
    short of the light and shortened by the same amount. Every tracer traces these."""
    dist = np.where(np.isfinite(distance), distance, 1e30)
    o = ray_offset(P, Ng, L)
    tn = RAY_TNEAR * _max3(np.abs(o))
    o = o + L * tn[:, None]
    return (o.astype(np.float32), L.astype(np.float32),
            (dist * RAY_SHORTEN - tn).astype(np.float32))


def _sample_count(li: nb.LightInstance, first_sample: int) -> int:
    """Light samples ``first_sample .. li.samples - 1``: how many (checked)."""
    if not 0 <= first_sample <= li.samples:
        raise ValueError(f"light '{li.name}': first sample {first_sample} outside "
                         f"0..{li.samples}")
    return li.samples - first_sample


def trace_light(ctx: ShadowContext, li: nb.LightInstance, P: np.ndarray, Ng: np.ndarray,
                blockers: np.ndarray | None, index: np.ndarray | None = None,
                first_sample: int = 0) -> np.ndarray:
    """Shadow-ray visibility ``(n, samples - first_sample)`` of one light's samples
    ``first_sample ..`` through the CPU tracer (``ctx.rays()``: Embree, or the numpy
    BVH).

    Sample ``j`` of point ``i`` goes toward the light's ``L`` (:func:`shadow_rays`:
    lifted origins, tnear, ``tmax`` just short of the light); transparent triangles attenuate by the
    material's transparency (``ctx.transparency``).  ``blockers``: which object ids may
    block (:func:`blocker_mask`; None: every caster).  ``index``: the points'
    shading-sample indices (their light-sample rotation; None: ``0 .. n - 1``).
    """
    n = len(P)
    index = np.arange(n) if index is None else np.asarray(index)
    vis = np.ones((n, _sample_count(li, first_sample)), dtype=np.float32)
    if not n:
        return vis
    rays = ctx.rays()
    samples = nb.LightSamples(li, P.astype(np.float32), index, Ng)
    for c, j in enumerate(range(first_sample, li.samples)):
        lo = samples.at(j)
        L = nb.full(np.asarray(lo["L"], np.float64), n)
        dist = nb.full(np.asarray(lo["distance"], np.float64), n).reshape(n)
        o, d, tmax = shadow_rays(P, Ng, L, dist)
        vis[:, c] *= rays.transmittance(o, d, tmax, blocker_mask=blockers,
                                        transparent=ctx.transparent,
                                        transparency=ctx.transparency).astype(np.float32)
    return vis


def trace_rays(ctx: ShadowContext, origin: np.ndarray, direction: np.ndarray,
               tmax: np.ndarray, blockers: np.ndarray | None) -> np.ndarray:
    """Visibility (float32) along rays made elsewhere (the GL runtime's light function,
    ``GpuShadowTracer.light_rays``) through the CPU tracer, transparent shadows
    included: what :func:`trace_light` does for one light sample, given its rays."""
    return ctx.rays().transmittance(origin, direction, tmax, blocker_mask=blockers,
                                    transparent=ctx.transparent,
                                    transparency=ctx.transparency).astype(np.float32)


def light_visibility(ctx: ShadowContext | None, scene: SceneSnapshot, light: Light,
                     li: nb.LightInstance, P: np.ndarray, Ng: np.ndarray,
                     receive: np.ndarray | None, index: np.ndarray | None = None,
                     first_sample: int = 0) -> np.ndarray | None:
    """Visibility ``(n, samples - first_sample)`` of one light's samples
    ``first_sample .. samples - 1`` at points P (None when fully visible).

    Shadows by :func:`trace_light` when ``ctx`` is given and the light casts them;
    ``receive`` (light linking) zeroes the points the light does not reach.
    ``index``: the points' shading-sample indices, whose rotated light samples the
    shading uses (:func:`numpy_backend.sample_rotation`; None: ``0 .. n - 1``).
    """
    if ctx is None or not light.cast_shadow:
        ctx = None
    if ctx is None and receive is None:
        return None
    if ctx is not None:
        vis = trace_light(ctx, li, P, Ng, blocker_mask(ctx, scene, light), index,
                          first_sample)
    else:
        vis = np.ones((len(P), _sample_count(li, first_sample)), dtype=np.float32)
    if receive is not None:
        vis[~receive] = 0.0
    return vis


WORLD_LIGHT = "World"  # the name the world light goes by among a bake's lights
#: World-light samples unless told otherwise, for the session and the reference alike
#: (their one home is ``needs.SESSION_WORLD_SAMPLES``, which the bake's report also
#: reads).  Light samples have theirs in ``lights.default_light_samples``: None = 16 for
#: a light with an extent, 1 for one without.
WORLD_SAMPLES = SESSION_WORLD_SAMPLES


def world_light(background: tuple[float, float, float], samples: int = WORLD_SAMPLES
                ) -> nb.LightInstance | None:
    """The world as a light (Cycles lights surfaces with the background), or None when
    the background is black."""
    if max(background) <= 0.0:
        return None
    return nb.LightInstance(light_program_for("WORLD"), {"color": tuple(background)},
                            samples, WORLD_LIGHT)


def scene_lights(scene: SceneSnapshot, samples: int | None = None,
                 background: tuple[float, float, float] | None = None,
                 world_samples: int = WORLD_SAMPLES) -> list[nb.LightInstance]:
    """Light instances of the scene's lights (light node trees applied), plus the world
    when ``background`` is given and not black."""
    from ..frontends.blender_nodes import lower_light_tree

    out = []
    for lt in scene.lights:
        li = light_instance(lt, samples)
        prog, extra, _ = lower_light_tree(scene, lt)
        if extra or prog is not li.program:
            li = nb.LightInstance(prog, {**li.params, **extra}, li.samples, li.name)
        out.append(li)
    if background is not None:
        w = world_light(background, world_samples)
        if w is not None:
            out.append(w)
    return out


def per_material_colors(result: BakeResult,
                        shade_one: Callable[[Any, int, int], np.ndarray]) -> np.ndarray:
    """RGB ``(n, 3)`` of every shading sample, ``shade_one(material_bake, a, b)`` giving
    the colours of each material's range ``a:b`` (materials with no samples skipped)."""
    n = len(result.sample_triangle)
    cols = np.zeros((n, 3), dtype=np.float64)
    for mb in result.materials:
        if mb.count == 0:
            continue
        a, b = mb.start, mb.start + mb.count
        cols[a:b] = shade_one(mb, a, b)
    return cols


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", a, b)


def terminator_offset(result: BakeResult, view_ng: np.ndarray) -> np.ndarray:
    """World-space lift of each shading sample's shadow-ray origin (Cycles' shadow
    terminator geometry offset, ``shadow_ray_smooth_surface_offset``).

    A smooth-shaded low-poly surface lit near its terminator is shadowed by its own
    neighbouring facets unless the shadow ray starts on the smooth surface the vertex
    normals describe: Cycles lifts the origin by ``h`` along the interpolated normal,
    ``h`` the parabolic fit of the triangle's vertex normals bounded by the local linear
    envelope (the other side's envelope when the normal faces away from ``view_ng``, the
    geometric normal on the viewer's side).  Flat triangles get exactly 0.  Cycles blends
    the lift in only for light directions within its ``shadow_terminator_geometry_offset``
    (0.1, the default) of grazing; the shadow rays here have one origin per shading
    sample for every light, so the full lift is used for all of them (elsewhere it moves
    the origin by a small fraction of a facet's size, off a convex surface).  Cycles'
    per-ray blend measured against this full lift (reference vs Cycles, mean / p99
    8-bit %): basic 0.298 / 2.75 against 0.297 / 2.75, the demo 0.396 / 3.92 both (no
    lift: basic 0.322 / 3.92), so one origin per sample is kept.
    """
    scene = result.scene
    out = np.zeros((len(result.sample_triangle), 3))
    b = np.asarray(result.sample_bary, dtype=np.float64)
    w = np.stack([1.0 - b[:, 0] - b[:, 1], b[:, 0], b[:, 1]], axis=1)
    by_name = {i.name: i for i in scene.instances}
    for idx in np.unique(result.sample_instance):
        sel = np.nonzero(result.sample_instance == idx)[0]
        inst = by_name[result.instances[idx]]
        mesh = scene.meshes[inst.mesh]
        tri = result.sample_triangle[sel]
        V = mesh.positions[mesh.triangles[tri]].astype(np.float64)  # (k, 3 corners, 3)
        N = mesh.corner_normals[tri].astype(np.float64)
        # Cycles' vertex normals are unit; a snapshot's may not be (zero or scaled
        # custom normals): the lift is made from their directions, zero stays zero.
        # Unit ones are kept bit for bit.
        length = np.linalg.norm(N, axis=2, keepdims=True)
        scaled = np.divide(N, length, out=np.zeros_like(N), where=length > 0)
        N = np.where(np.abs(length - 1.0) <= 1e-6, N, scaled)
        u, v, t = w[sel, 0], w[sel, 1], w[sel, 2]
        p = np.einsum("kc,kcd->kd", w[sel], V)
        n = np.einsum("kc,kcd->kd", w[sel], N)  # not normalised, as Cycles
        a = _dot(N[:, 2] - N[:, 0], V[:, 0] - V[:, 2])
        bb = _dot(N[:, 2] - N[:, 1], V[:, 1] - V[:, 2])
        c = _dot(N[:, 1] - N[:, 0], V[:, 1] - V[:, 0])
        h = a * u * (u - 1.0) + (a + bb + c) * u * v + bb * v * (v - 1.0)
        m = np.asarray(inst.matrix_world, dtype=np.float64)[:3, :3]
        n_world = n @ m.T  # Cycles' object_dir_transform: normal x scale
        front = _dot(n_world, view_ng[sel]) > 0.0
        others = ((1, 2), (0, 2), (0, 1))
        sgn = np.where(front, 1.0, -1.0)[:, None]
        env = []
        for i, (j, k) in enumerate(others):
            # Front: max(dot(Vj - Vi, Ni), dot(Vk - Vi, Ni), 0) + dot(Vi - P, Ni);
            # back: the same with the differences reversed.
            e = np.maximum(np.maximum(_dot(sgn * (V[:, j] - V[:, i]), N[:, i]),
                                      _dot(sgn * (V[:, k] - V[:, i]), N[:, i])), 0.0)
            env.append(np.maximum(_dot(sgn * (V[:, i] - p), N[:, i]) + e, 0.0))
        lo = np.minimum(np.minimum(env[0], env[1]), env[2])
        h = np.where(front, np.maximum(lo, 0.5 * h), np.minimum(-lo, 0.5 * h))
        out[sel] = n_world * h[:, None]
    return out


def _facing_viewer(g: dict[str, np.ndarray]) -> np.ndarray:
    """Per sample, +1 or -1: the sign that turns geometry ``Ng`` toward ``I``."""
    return np.where(_dot(g["Ng"].astype(np.float64), g["I"].astype(np.float64)) < 0.0,
                    -1.0, 1.0)


def light_normals(result: BakeResult) -> np.ndarray:
    """The geometric normal facing the viewer of every ordered shading sample (float32;
    :func:`shading_points`' ``Ng`` without its lifted origins): what light programs see
    as ``geom('Ng')``."""
    g = geometry_inputs(result.scene, result.instances, result.sample_instance,
                        result.sample_triangle, result.sample_bary, {"Ng", "I"})
    return np.asarray(g["Ng"], np.float32) * _facing_viewer(g)[:, None].astype(np.float32)


def shading_points(result: BakeResult) -> dict[str, np.ndarray]:
    """Shadow-ray origins ``P`` and geometric normals ``Ng`` of every ordered shading
    sample: the surface point lifted by :func:`terminator_offset` (Cycles' shadow
    terminator geometry offset) and the geometric normal facing the viewer (the light
    normal the world light samples about)."""
    g = geometry_inputs(result.scene, result.instances, result.sample_instance,
                        result.sample_triangle, result.sample_bary, {"P", "Ng", "I"})
    view = _facing_viewer(g)
    view_ng = g["Ng"].astype(np.float64) * view[:, None]
    lifted = g["P"].astype(np.float64) + terminator_offset(result, view_ng)
    # Facing the viewer (an exact sign flip of float32): the rays' lift and the
    # horizon test do not depend on the sign, the world light's samples do.
    return {"P": lifted.astype(np.float32),
            "Ng": (np.asarray(g["Ng"], np.float32) * view[:, None].astype(np.float32))}


def preview_colors(result: BakeResult, lights: list[nb.LightInstance],
                   visibility: list[np.ndarray | None],
                   params: dict | None = None, level: int = LEVELS - 1) -> np.ndarray:
    """The dynamic programs over the cached channels (the numpy twin of the runtime).

    Only the prefix of each material that ``level`` needs is shaded; the rest stays 0.
    """
    ng = light_normals(result) if any(
        nb.light_reads_normal(li.program) for li in lights) else None

    def one(mb, a, b):
        m = mb.prefix[level] if level < LEVELS - 1 else mb.count
        out = np.zeros((b - a, 3))
        if m == 0:
            return out
        chans = mb.layout.unpack(mb.channels[:m].astype(np.float32))
        env = nb.Env(n=m, channels=chans, params=params or {}, sample_index=np.arange(a, a + m))
        vis = [None if v is None else v[a:a + m] for v in visibility]
        out[:m] = nb.shade(mb.dynamic, env, lights, vis,
                           normals=None if ng is None else ng[a:a + m])
        return out

    return per_material_colors(result, one)


def gather(result: BakeResult, colors: np.ndarray, level: int = LEVELS - 1,
           background: tuple[float, float, float] | None = None) -> np.ndarray:
    """RGBA image from per-sample colours through the IFB (alpha: coverage).

    ``background`` overrides the bake's (a light-group pass gathers with black).
    """
    bgc = result.background if background is None else background
    rgb = resolve(result.ifb, colors, np.asarray(bgc), level)
    bg = result.ifb.background if level >= LEVELS - 1 else None
    if bg is None:
        from .ifb import LEVEL_BLOCKS

        b = LEVEL_BLOCKS[level]
        lb = result.ifb.level_background[level]
        lb = lb if lb.ndim == 1 else lb.mean(axis=1)
        bh, bw = -(-result.height // b), -(-result.width // b)
        alpha = 1.0 - np.repeat(np.repeat(lb.reshape(bh, bw), b, 0), b, 1)[
            :result.height, :result.width]
    else:
        bgw = bg if bg.ndim == 1 else bg.mean(axis=1)
        alpha = (1.0 - bgw).reshape(result.height, result.width)
    if not result.scene.render.film_transparent:
        alpha = np.ones_like(alpha)
    return np.concatenate([rgb, alpha[..., None]], axis=2).astype(np.float32)
