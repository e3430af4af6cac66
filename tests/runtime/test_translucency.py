"""The translucency pass's GL compute twin equals the numpy definition (issue #16)."""

from __future__ import annotations

import numpy as np
import pytest

from lightspeed.compiler.bake import shade
from lightspeed.compiler.bake.baker import BakeOptions, bake
from lightspeed.compiler.bake.translucency import (gather_samples, node_values,
                                                   point_irradiance, sample_parameters)
from lightspeed.runtime.translucency import GLTranslucency

from tests.compiler.test_translucency import few_points, sss_scene  # noqa: F401

pytestmark = pytest.mark.gl

#: GLSL must be substitutable for numpy: within 1e-4 of the largest value.
TOLERANCE = 1e-4


@pytest.mark.parametrize("radius_scale,cache_weights",
                         [(1.0, True), (3.0, True), (1e-3, True), (1.0, False)])
def test_gl_gather_equals_numpy(gl_ctx, few_points, radius_scale: float,
                                cache_weights: bool) -> None:
    """The GL gather (with each lookup's weight kept, or evaluated every time) equals
    the numpy definition, for every row or a subset; kept weights follow an edit."""
    result = bake(sss_scene(), BakeOptions(spp=4, resolution=(48, 32)), ctx=gl_ctx)
    tr = result.translucency
    e = sum(point_irradiance(result, tr, shade.scene_lights(result.scene)))
    w, r = sample_parameters(result, tr.programs)
    ref = gather_samples(tr, node_values(tr, e), w, r * radius_scale)
    # A coarse level gathers only its rows (any subset, in any order).
    rows = np.random.default_rng(1).permutation(len(tr.samples))[:len(tr.samples) // 5]
    part = gather_samples(tr, node_values(tr, e), w, r * radius_scale, rows)
    np.testing.assert_array_equal(part, ref[rows])
    gl = GLTranslucency(gl_ctx, tr, cache_weights=cache_weights)
    try:
        if cache_weights:  # weights kept for other inputs must not leak into these
            gl.colors(e, w, r * radius_scale * 2.0, rows)
        got_rows = gl.colors(e, w, r * radius_scale, rows)
        got = gl.colors(e, w, r * radius_scale)
        assert (gl._weights is not None) == cache_weights
        if cache_weights:  # the rows seen before were not weighed again
            assert gl.stats["rows_weighed"] == 2 * len(rows) + (len(tr.samples) - len(rows))
    finally:
        gl.release()
    err = np.abs(got - ref).max()
    assert ref.max() > 0
    assert err <= TOLERANCE * ref.max(), f"max |GL - numpy| {err:.3g} of max {ref.max():.3g}"
    np.testing.assert_array_equal(got_rows, got[rows])


def test_gl_point_irradiance_equals_numpy(gl_ctx, few_points) -> None:
    """The points' irradiance shaded by the GLSL kernel equals the numpy definition for
    every light type, with shadows, on every point and on a coarse subset (each point
    keeps its own light-sample rotation)."""
    import math

    from lightspeed.compiler.bake.translucency import (irradiance_geometry, point_subset,
                                                       coarse_point_stride)
    from lightspeed.compiler.lights import light_instance
    from lightspeed.compiler.scene import Light
    from lightspeed.runtime.translucency import GLIrradiance

    from tests.support.stresslib import look_at

    result = bake(sss_scene(), BakeOptions(spp=4, resolution=(48, 32)), ctx=gl_ctx)
    tr = result.translucency
    m = look_at((1.5, -1.0, 2.0), (0.0, 0.0, 0.3))
    lights = [light_instance(Light("P", type="POINT", energy=50.0, matrix_world=m,
                                   radius=0.1)),
              light_instance(Light("S", type="SPOT", energy=80.0, matrix_world=m,
                                   spot_size=math.radians(40.0))),
              light_instance(Light("A", type="AREA", energy=60.0, matrix_world=m, size=0.5,
                                   size_y=0.3, shape="RECTANGLE")),
              light_instance(Light("U", type="SUN", energy=2.0, matrix_world=m,
                                   angle=math.radians(10.0)))]
    world = shade.world_light((0.2, 0.3, 0.4))
    lights.append(world)
    ctx = shade.shadow_context(result.scene, result, world=True)
    geo = irradiance_geometry(result, tr)
    gl = GLIrradiance(gl_ctx, geo)
    try:
        for subset in (None, point_subset(tr, coarse_point_stride(0))[0]):
            ref = point_irradiance(result, tr, lights, ctx, subset, geo)
            got = point_irradiance(result, tr, lights, ctx, subset, geo, shader=gl)
            for li, a, b in zip(lights, ref, got):
                assert a.max() > 0, li.name
                err = np.abs(a - b).max()
                assert err <= TOLERANCE * a.max(), (li.name, err, a.max())
    finally:
        gl.release()
        ctx.release()
