"""The in-house reference image of a bake: full, unspecialized shading.

Every shading sample of the bake is shaded with the full lowered program of its
material (geometry inputs recomputed, textures sampled), against every light sampled
over its shape, with shadows ray-traced for each light sample by the tracer the caller
passes, and gathered through the bake's indirect framebuffer.  The preview must equal
it (DESIGN.md section 5: ``max_abs <= 1e-4`` of the image max), which is what proves
that specialization, caching and compression lose nothing.

Shadow rays follow the session's adaptive rule (``bake.shadow_sampling``: every light
sample only where the first ones disagree, near such samples, or where the light
straddles the horizon), so preview and reference make the same decisions;
``shadow_rule=FULL_RULE`` traces every sample everywhere (the unbiased check).

Sample counts: by default those of a relighting session (both read the
same constants): light samples from
``lights.default_light_samples`` (16 for a light with an extent, 1 without) and
``shade.WORLD_SAMPLES`` for the world, so a preview and a reference made with the same
settings see the same light samples.
"""

from __future__ import annotations

import copy
import dataclasses
import time
from typing import Any, Mapping, Sequence

import numpy as np

from ..backends import numpy_backend as nb
from ..bake import shade
from ..bake.baker import BakeResult, _geom_names, _images, load_images
from ..bake.geometry import geometry_inputs
from ..bake.shadow_sampling import DEFAULT_RULE, AdaptiveRule, PixelNeighbours, adaptive_visibility
from ..scene import Light
from .tracers import CpuTracer, ShadowTracer, shadow_geometry

#: Samples over each light's shape unless told otherwise: None is the session's own
#: default (``lights.default_light_samples``: 16 for a light with an extent, 1 without).
LIGHT_SAMPLES: int | None = None
#: World-light samples unless told otherwise: the session's (``shade.WORLD_SAMPLES``).
WORLD_SAMPLES: int = shade.WORLD_SAMPLES


def render_reference(result: BakeResult, lights: Sequence[Light],
                     tracer: ShadowTracer | None = None, *,
                     light_samples: int | None = LIGHT_SAMPLES,
                     world_samples: int = WORLD_SAMPLES,
                     params: Mapping[str, Any] | None = None,
                     stats: dict[str, Any] | None = None,
                     shadow_rule: AdaptiveRule = DEFAULT_RULE) -> np.ndarray:
    """The reference image (RGBA float32) of ``result`` lit by ``lights``.

    ``lights``: snapshot :class:`Light` objects (``result.scene.lights``, or a session's
    current ones, ``Session.light(name)``; the world light is not among them: it comes
    from the bake's background, sampled ``world_samples`` times).  Their light instances
    are made by ``shade.scene_lights`` (light node trees applied) with ``light_samples``
    per light (None: ``lights.default_light_samples``, as the session).
    ``tracer``: the shadow-ray tracer, made for ``result`` (None: the numpy tracer);
    lights it does not support are traced by the numpy tracer over the same geometry.
    ``params``: editable material input values (``Session.material_params``).
    ``stats``, when given, receives ``shadows_s``, ``shading_s``, ``tracers`` (per
    light, the name of the tracer that traced its shadows; absent: none needed),
    ``shadow_rays`` and ``shadow_uncertain`` (per light).  ``shadow_rule``: how light
    samples are spent (``bake.shadow_sampling``).
    """
    res = copy.copy(result)
    res.scene = dataclasses.replace(result.scene, lights=list(lights))
    instances = shade.scene_lights(res.scene, light_samples, result.background,
                                   world_samples)
    t0 = time.perf_counter()
    tracers: dict[str, str] = {}
    costs: dict[str, tuple[int, int]] = {}
    vis = reference_visibility(res, instances, tracer, tracers=tracers, rule=shadow_rule,
                               costs=costs)
    t1 = time.perf_counter()
    colors = reference_colors(res, instances, vis, params)
    if getattr(result, "translucency", None) is not None:  # issue #16
        from ..bake.translucency import translucency_colors

        ctx = tracer.shadows if tracer is not None else shadow_geometry(res)
        try:
            colors = colors + translucency_colors(res, result.translucency, instances,
                                                  ctx, params)
        finally:
            if tracer is None:
                ctx.release()
    img = shade.gather(res, colors)
    if stats is not None:
        stats.update(shadows_s=t1 - t0, shading_s=time.perf_counter() - t1,
                     tracers=tracers,
                     shadow_rays={k: v[0] for k, v in costs.items()},
                     shadow_uncertain={k: v[1] for k, v in costs.items()})
    return img


def reference_visibility(result: BakeResult, instances: Sequence[nb.LightInstance],
                         tracer: ShadowTracer | None = None,
                         points: Mapping[str, np.ndarray] | None = None,
                         tracers: dict[str, str] | None = None,
                         rule: AdaptiveRule = DEFAULT_RULE,
                         costs: dict[str, tuple[int, int]] | None = None
                         ) -> list[np.ndarray | None]:
    """Per light instance, the visibility ``(n, samples)`` of every shading sample (None
    when the light reaches every sample unshadowed).

    The instances' lights are ``result.scene.lights`` by name (the world: a shadowing
    sun-like light).  ``tracer``: see :func:`render_reference`; ``points``: the shading
    points (``shade.shading_points(result)``, computed when None).  ``tracers``, when
    given, receives per light the name of the tracer that traced it; ``rule``: the
    adaptive shadow rule (``bake.shadow_sampling``); ``costs``, when given, receives per
    light (rays traced, shading samples that traced every light sample).
    """
    scene = result.scene
    by_name = {lt.name: lt for lt in scene.lights}
    by_name.setdefault(shade.WORLD_LIGHT, Light(shade.WORLD_LIGHT, type="SUN"))
    pts = points if points is not None else shade.shading_points(result)
    P = np.ascontiguousarray(pts["P"], np.float32)
    Ng = np.ascontiguousarray(pts["Ng"], np.float32)
    fallback: CpuTracer | None = tracer if isinstance(tracer, CpuTracer) else None
    neighbours: PixelNeighbours | None = None
    out: list[np.ndarray | None] = []
    for li in instances:
        lt = by_name[li.name]
        recv = shade.receiver_mask(scene, lt, result.instances, result.sample_instance)
        if not lt.cast_shadow:  # no rays: only light linking can darken it
            out.append(shade.light_visibility(None, scene, lt, li, P, Ng, recv))
            continue
        use = tracer
        if use is None or not use.supports(lt):
            if fallback is None:  # made once, over the tracer's geometry when there is one
                fallback = CpuTracer(tracer.shadows if tracer is not None
                                       else shadow_geometry(result))
            use = fallback
        blockers = shade.blocker_mask(use.shadows, scene, lt)

        def trace(idx: np.ndarray | None, k: int, start: int = 0, use=use, li=li, lt=lt,
                  blockers=blockers, recv=recv) -> np.ndarray:
            sub = nb.LightInstance(li.program, li.params, k, li.name)
            if idx is None:
                v = use.visibility(P, Ng, sub, lt, blockers, recv, first_sample=start)
            else:
                v = use.visibility(P[idx], Ng[idx], sub, lt, blockers,
                                   None if recv is None else recv[idx], index=idx,
                                   first_sample=start)
            v = np.asarray(v, np.float32)
            want = (len(P) if idx is None else len(idx), k - start)
            if v.shape != want:
                raise ValueError(f"tracer {use.name!r} returned visibility {v.shape} for "
                                 f"light {li.name!r}, expected {want}")
            return v

        if neighbours is None:
            neighbours = PixelNeighbours(result.ifb, len(P))
        got = adaptive_visibility(trace, li, P, Ng, neighbours, rule)
        out.append(got.visibility)
        if costs is not None:
            costs[li.name] = (got.rays, got.uncertain)
        if tracers is not None:
            tracers[li.name] = use.name
    return out


def reference_colors(result: BakeResult, instances: Sequence[nb.LightInstance],
                     visibility: Sequence[np.ndarray | None],
                     params: Mapping[str, Any] | None = None,
                     emission: bool = True) -> np.ndarray:
    """Full, unspecialized shading ``(n, 3)`` of every shading sample: each material's
    lowered program, geometry inputs recomputed and textures sampled, against
    ``instances`` with their ``visibility`` (per instance, as
    :func:`reference_visibility` returns); ``params``: material input values;
    ``emission``: add the surfaces' own emission (False: the lights' part alone)."""
    scene = result.scene
    images: dict[str, np.ndarray] = {}
    ng = shade.light_normals(result) if any(
        nb.light_reads_normal(li.program) for li in instances) else None

    def one(mb: Any, a: int, b: int) -> np.ndarray:
        prog = mb.lowered
        geom = geometry_inputs(scene, result.instances, result.sample_instance[a:b],
                               result.sample_triangle[a:b], result.sample_bary[a:b],
                               _geom_names(prog))
        env = nb.Env(n=b - a, geom=geom, params=dict(params or {}),
                     images=load_images(scene, _images(prog), images),
                     sample_index=np.arange(a, b))
        vis = [None if v is None else v[a:b] for v in visibility]
        return nb.shade(prog, env, instances, vis, include_emission=emission,
                        normals=None if ng is None else ng[a:b])

    return shade.per_material_colors(result, one)
