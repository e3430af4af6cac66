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


@pytest.mark.parametrize("radius_scale", [1.0, 3.0, 1e-3])
def test_gl_gather_equals_numpy(gl_ctx, few_points, radius_scale: float) -> None:
    result = bake(sss_scene(), BakeOptions(spp=4, resolution=(48, 32)), ctx=gl_ctx)
    tr = result.translucency
    e = sum(point_irradiance(result, tr, shade.scene_lights(result.scene)))
    w, r = sample_parameters(result, tr.programs)
    ref = gather_samples(tr, node_values(tr, e), w, r * radius_scale)
    gl = GLTranslucency(gl_ctx, tr)
    try:
        got = gl.colors(e, w, r * radius_scale)
    finally:
        gl.release()
    err = np.abs(got - ref).max()
    assert ref.max() > 0
    assert err <= TOLERANCE * ref.max(), f"max |GL - numpy| {err:.3g} of max {ref.max():.3g}"
