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
