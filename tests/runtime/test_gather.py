"""The GPU gather equals the numpy definition (ifb.resolve) at every level."""

from __future__ import annotations

import numpy as np
import pytest

from lightspeed.compiler.bake.ifb import build_ifb, resolve
from lightspeed.runtime.gather import GpuGather


@pytest.mark.parametrize("colored", [False, True])
def test_gather_equals_numpy_at_every_level(gl_ctx, colored) -> None:
    rng = np.random.default_rng(2)
    w, h, s, e = 37, 23, 500, 9000
    pix = rng.integers(0, w * h, e)
    smp = rng.integers(0, s, e)
    wt = rng.random((e, 3) if colored else e) / 8
    bg = rng.random((w * h, 3) if colored else w * h) / 4
    ifb = build_ifb(w, h, pix, smp, wt, bg, s)
    cols = rng.random((len(ifb.order), 3)).astype(np.float32)
    bgc = np.array([0.3, 0.2, 0.1])
    colors = gl_ctx.buffer(cols.tobytes())
    g = GpuGather(gl_ctx, ifb)
    try:
        for level in range(4):
            g.run(colors, bgc, level=level, film_transparent=True)
            img = g.read()
            ref = resolve(ifb, cols, bgc, level)
            np.testing.assert_allclose(img[..., :3], ref, rtol=1e-5, atol=1e-6)
        # Opaque film: alpha is 1 everywhere.
        g.run(colors, bgc, level=3, film_transparent=False)
        assert np.all(g.read()[..., 3] == 1.0)
        with pytest.raises(ValueError, match="colour buffer holds"):
            small = gl_ctx.buffer(reserve=12)
            try:
                g.run(small, bgc)
            finally:
                small.release()
    finally:
        g.release()
        colors.release()
