"""A moved light's coarse levels: a prefix of its light samples, traced and shaded.

The 4x4, 2x2 and per-pixel levels of a moved area light shade at most
``COARSE_SHADING_SAMPLES`` light samples (a quarter of the work of 16); the GL backend
equals the numpy definition there, and the full level is exactly a fresh session's.
"""

from __future__ import annotations

import numpy as np

from lightspeed.compiler.bake.baker import BakeOptions, bake
from lightspeed.compiler.bake.cache_io import write_bake
from lightspeed.runtime.session import Session
from lightspeed.runtime.visibility import COARSE_SHADING_SAMPLES, coarse_shading_samples
from tests.support.synthetic import scene_with_panel


def test_coarse_shading_samples() -> None:
    assert COARSE_SHADING_SAMPLES == 4
    assert [coarse_shading_samples(lv, 16) for lv in range(4)] == [4, 4, 4, 16]
    assert [coarse_shading_samples(lv, 64) for lv in range(4)] == [4, 4, 16, 64]
    assert [coarse_shading_samples(lv, 1) for lv in range(4)] == [1, 1, 1, 1]


def test_moved_area_light_coarse_levels(tmp_path, gl_ctx) -> None:
    sc = scene_with_panel()
    path = str(tmp_path / "c")
    write_bake(bake(sc, BakeOptions(spp=4), ctx=gl_ctx), path)
    images = {}
    for backend in ("numpy", "gl"):
        s = Session(path, backend=backend, ctx=gl_ctx if backend == "gl" else None)
        try:
            s.render(3)
            s.set_light("Panel", location=(-0.7, 0.3, 2.0))
            images[backend] = [s.render(lv).image for lv in range(4)]
        finally:
            s.release()
    fresh = Session(path, backend="numpy")
    try:
        fresh.set_light("Panel", location=(-0.7, 0.3, 2.0))
        full = fresh.render(3).image
        before = fresh.render(0).image  # full visibility exists: every sample at L0 too
    finally:
        fresh.release()
    scale = max(float(np.abs(full).max()), 1e-6)
    for lv in range(4):  # GL equals the numpy definition at every level
        d = np.abs(images["gl"][lv] - images["numpy"][lv]).max() / scale
        assert d <= 1e-5, (lv, d)
    assert np.abs(images["numpy"][3] - full).max() / scale <= 1e-6
    # The moved light's 4x4 level used its first samples only: not the full-sample L0.
    assert np.abs(images["numpy"][0] - before).max() / scale > 1e-4


def test_full_level_reuses_the_coarse_trace_of_the_first_samples(tmp_path, gl_ctx) -> None:
    """After the refinement loop's per-pixel level, the full level traces the first
    light samples only where that level did not: the same rays, the same image as a
    session that went straight to the full level, and fewer rays."""
    sc = scene_with_panel()
    path = str(tmp_path / "c")
    write_bake(bake(sc, BakeOptions(spp=4), ctx=gl_ctx), path)
    out, rays = {}, {}
    for way in ("refined", "direct"):
        s = Session(path, backend="gl", ctx=gl_ctx)
        try:
            s.render(3)
            s.set_light("Panel", location=(-0.7, 0.3, 2.0))
            if way == "refined":
                for lv in range(3):
                    s.render(lv)
            before = s.stats["shadow_rays"]
            out[way] = s.render(3).image
            rays[way] = s.stats["shadow_rays"] - before
        finally:
            s.release()
    assert np.array_equal(out["refined"], out["direct"])
    assert 0 < rays["refined"] < rays["direct"], rays


def test_each_level_shades_and_traces_only_what_the_level_below_did_not(tmp_path, gl_ctx
                                                                         ) -> None:
    """A moved one-sample light (the point light "Key", made hard: radius 0): each level
    after the 4x4 one traces and shades only the shading samples its prefix adds to the
    level below's, and gives bit for bit the image of a session that went straight to
    that level."""
    sc = scene_with_panel()
    sc.lights[0].radius = 0.0
    path = str(tmp_path / "c")
    write_bake(bake(sc, BakeOptions(spp=4), ctx=gl_ctx), path)
    for backend in ("numpy", "gl"):
        ctx = gl_ctx if backend == "gl" else None
        refined = Session(path, backend=backend, ctx=ctx)
        try:
            refined.render(3)
            refined.set_light("Key", location=(0.6, -0.7, 2.6))
            prefix = [sum(mb.prefix[lv] for mb in refined.bake.materials) for lv in range(3)]
            prefix.append(refined.n)
            for lv in range(4):
                rays0 = refined.stats["shadow_rays"]
                reused0 = refined.stats["rows_reused"]
                image = refined.render(lv).image
                rays = refined.stats["shadow_rays"] - rays0
                reused = refined.stats["rows_reused"] - reused0
                direct = Session(path, backend=backend, ctx=ctx)
                try:
                    direct.render(3)
                    direct.set_light("Key", location=(0.6, -0.7, 2.6))
                    assert np.array_equal(image, direct.render(lv).image), (backend, lv)
                finally:
                    direct.release()
                below = prefix[lv - 1] if lv else 0
                assert rays == prefix[lv] - below, (backend, lv, rays, prefix)
                assert reused == below, (backend, lv, reused, prefix)
        finally:
            refined.release()
