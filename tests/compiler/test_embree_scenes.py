"""Embree against the numpy BVH on every bundled scene, on the rays a session traces.

Each ``blender_scenes`` scene (saved and exported once per session: the
``bundled_scenes`` fixture) is baked small; every light's shadow rays at every shading
sample (``shade.trace_light``: the lifted origins, the rotated light samples, tmax just
short of the light) are traced by both CPU tracers, and the disagreements checked must
graze an edge or end on a surface (``tests/support/rays.grazing``, on at most 40 of
them: the check is O(triangles) per ray). ``-s`` prints each scene's agreement.

Measured at this size: 99.99-100 % on every scene (basic 99.995 %, many_lights
99.995 %). Before shadow rays started a tnear along themselves (``shade.RAY_TNEAR``),
basic was at 99.1 %: samples on concave edges hit the adjacent face at t ~ 1e-12.
"""

from __future__ import annotations

import bpy  # noqa: F401 - scenes are built in-process
import numpy as np
import pytest

import blender_scenes
from lightspeed.compiler.backends import numpy_backend as nb
from lightspeed.compiler.bake import shade
from lightspeed.compiler.bake.baker import BakeOptions, bake
from tests.support.rays import grazing

pytest.importorskip("embreex")  # CI has it (pyproject); a skip there is a failure

MIN_AGREEMENT = 0.999  # issue #13; measured >= 99.99 % on every scene
RES = (64, 36)
GRAZE_CHECKS = 40
#: Samples per light: the first 4 of each light's sequence (every light with an extent
#: has 16 since 2026-12-21; the tracers' agreement needs the rays' variety, not all of
#: them: many_lights took 86 s with 16 for its 26 point and spot lights, 40 s before).
LIGHT_SAMPLES = 4


def _rays(li: nb.LightInstance, P: np.ndarray, Ng: np.ndarray, j: int, rows: np.ndarray):
    """The rays ``trace_light`` casts for sample ``j`` at the points ``rows``."""
    n = len(rows)
    lo = nb.evaluate_light(li, P[rows].astype(np.float32), j, rows, Ng[rows])
    L = nb.full(np.asarray(lo["L"], np.float64), n)
    dist = nb.full(np.asarray(lo["distance"], np.float64), n).reshape(n)
    return shade.shadow_rays(P[rows], Ng[rows], L, dist)


@pytest.mark.parametrize("name", blender_scenes.SCENES)
def test_embree_agrees_with_the_numpy_bvh(name: str, gl_ctx, bundled_scenes) -> None:
    result = bake(bundled_scenes.snapshot(name), BakeOptions(spp=1, resolution=RES),
                  ctx=gl_ctx)
    pts = shade.shading_points(result)
    P, Ng = pts["P"].astype(np.float64), pts["Ng"].astype(np.float64)
    scene = result.scene
    numpy_ctx = shade.shadow_context(scene, result, world=True, cpu_tracer="numpy")
    embree_ctx = shade.shadow_context(scene, result, world=True, cpu_tracer="embree")
    lights = {lt.name: lt for lt in scene.lights}
    total = differ = 0
    try:
        for li in shade.scene_lights(scene, LIGHT_SAMPLES, result.background, 4):
            lt = lights.get(li.name)
            if lt is not None and not lt.cast_shadow:
                continue
            blockers = None if lt is None else shade.blocker_mask(numpy_ctx, scene, lt)
            ref = shade.trace_light(numpy_ctx, li, P, Ng, blockers)
            got = shade.trace_light(embree_ctx, li, P, Ng, blockers)
            bad = np.argwhere(~np.isclose(got, ref, rtol=1e-5, atol=1e-6))
            total += ref.size
            differ += len(bad)
            for j in np.unique(bad[:GRAZE_CHECKS, 1]):
                rows = bad[:GRAZE_CHECKS][bad[:GRAZE_CHECKS, 1] == j, 0]
                o, d, t = _rays(li, P, Ng, int(j), rows)
                g = grazing(numpy_ctx.geometry, o, d, t)
                assert g.all(), (f"{name}, light {li.name}, sample {j}: rays at samples "
                                 f"{rows[~g][:5]} differ without grazing an edge")
    finally:
        embree_ctx.release()
    agree = 1.0 - differ / max(total, 1)
    print(f"{name}: {total} rays, agreement {agree:.5%} ({differ} differ)")
    assert total > 0 and agree >= MIN_AGREEMENT
