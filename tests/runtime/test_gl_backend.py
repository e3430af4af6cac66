"""The GL backend's per-frame shortcuts: resident visibility, prefix uploads."""

from __future__ import annotations

import gc

import numpy as np
import pytest

from lightspeed.compiler.bake.baker import BakeOptions, bake
from lightspeed.compiler.bake.cache_io import write_bake
from lightspeed.runtime.session import Session

from tests.support.synthetic import scene as _scene


@pytest.fixture(scope="module")
def cache(tmp_path_factory, gl_ctx):
    path = str(tmp_path_factory.mktemp("gl_backend") / "cache")
    write_bake(bake(_scene(), BakeOptions(spp=2), ctx=gl_ctx), path)
    return path


def test_moving_a_light_keeps_resident_visibility_bounded_and_equal(cache, gl_ctx) -> None:
    gl, ref = Session(cache, backend="gl", ctx=gl_ctx), Session(cache, backend="numpy")
    try:
        gl.render(3)
        sizes = []
        for k in range(5):
            for s in (gl, ref):
                s.set_light("Key", location=(0.2 * k - 0.5, -0.5, 2.5), energy=100.0 + k)
            for level in (0, 3):  # a coarse level first, as refine() does
                x, y = ref.render(level).image, gl.render(level).image
                np.testing.assert_allclose(y, x, rtol=1e-4, atol=1e-5 * np.abs(x).max())
            gc.collect()
            sizes.append(gl._gl.gpu_bytes()["visibility"])
        # One copy per live visibility array: old positions are released, not piled up
        # (the first edit also holds the configuration the light cache subtracts).
        assert len(set(sizes[1:])) == 1 and 0 < sizes[-1] <= sizes[0]
        assert len(gl._gl._vis_gpu) <= len(gl.lights) + 1
    finally:
        gl.release()
        ref.release()
    assert gl._gl is None
