"""Scenes far from the origin: everything (objects, lights, camera) moved by ~1e5 m.

Positions are float32 on the GPU and in the cache (DESIGN.md), so at 1e5 m a position
is known to ~8 mm (one float32 ulp): the image of an offset scene cannot equal the
image at the origin bit for bit.  What must hold, and the bounds (measured figures in
brackets, on the 32x24 stress scene):

* finite output, no pixel zeroed, the cache loads and verifies;
* preview vs in-house reference of the *same* offset scene: the 1e-4 bar (5e-7): both
  see the same float32 inputs, so specialisation and caching still lose nothing;
* unshadowed lighting vs the same scene at the origin: max error <= 2% of the image max
  (0.6%: float32 light-to-surface vectors over ~3 m at 8 mm precision), mean <= 0.2%;
* shadowed lighting vs the origin: hard shadow edges flip on sub-ulp changes, so the
  bound is on the share of pixels off by more than 1% of the image max: <= 5% at 1e4 m
  (3.9%), and at 1e5 m too (``test_shadows_far_from_the_origin``).  Shadow rays
  start ``max(1e-5, 1e-6 |P|)`` off the surface, about 8 float32 ulps of the
  position (``1e-5 |P|`` was 1-2 m at 1e5 m: 34% of the pixels were off).
"""

from __future__ import annotations

import numpy as np
import pytest

from lightspeed.runtime.session import Session

from tests.support import stresslib as sl

OFFSETS = {"1e5-xy": (1e5, 1e5, 0.0), "1e5-xyz": (-1e5, 3e4, 1e5)}


def _render(path: str, backend: str, gl_ctx) -> np.ndarray:
    s = Session(path, backend=backend, ctx=gl_ctx if backend == "gl" else None)
    try:
        return sl.render_checked(s, 3)
    finally:
        s.release()


def _unshadowed() -> list:
    lights = sl.default_lights()
    for lt in lights:
        lt.cast_shadow = False
    return lights


@pytest.mark.parametrize("where", sorted(OFFSETS))
def test_far_scenes_match_their_reference(where, gl_ctx, tmp_path) -> None:
    path = str(tmp_path / "cache")
    result = sl.bake_cache(sl.stress_scene(offset=OFFSETS[where]), path, gl_ctx)
    ref = sl.Reference(result)
    for backend in ("numpy", "gl"):
        s = Session(path, backend=backend, ctx=gl_ctx if backend == "gl" else None)
        try:
            img = sl.render_checked(s, 3)
            sl.assert_close_to_reference(img, ref.image(s), sl.REFERENCE_BAR,
                                         f"far-{where}-{backend}", [where])
        finally:
            s.release()
    sl.assert_cache_intact(path, result.scene.content_hash())


@pytest.fixture(scope="module")
def origin_images(tmp_path_factory, gl_ctx):
    """The stress scene at the origin, with and without shadows."""
    out = {}
    for shadows in (True, False):
        path = str(tmp_path_factory.mktemp("origin") / "cache")
        sl.bake_cache(sl.stress_scene(lights=None if shadows else _unshadowed(),
                                      world=0.05 if shadows else None), path, gl_ctx)
        out[shadows] = _render(path, "numpy", gl_ctx)
    return out


def _far(offset, shadows: bool, tmp_path, gl_ctx) -> tuple[np.ndarray, np.ndarray]:
    path = str(tmp_path / "far")
    sl.bake_cache(sl.stress_scene(offset=offset, lights=None if shadows else _unshadowed(),
                                  world=0.05 if shadows else None), path, gl_ctx)
    return _render(path, "numpy", gl_ctx), _render(path, "gl", gl_ctx)


def _diff(img: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return np.abs(img[..., :3] - ref[..., :3]).max(axis=2) / float(ref[..., :3].max())


@pytest.mark.parametrize("where", sorted(OFFSETS))
def test_unshadowed_light_far_away_is_the_light_at_the_origin(where, origin_images,
                                                             gl_ctx, tmp_path) -> None:
    for img in _far(OFFSETS[where], False, tmp_path, gl_ctx):
        d = _diff(img, origin_images[False])
        if not (d.max() <= 0.02 and d.mean() <= 2e-3):
            out = sl.write_failure_images(f"far-unshadowed-{where}", new=img,
                                          reference=origin_images[False])
            raise AssertionError(f"{where}: max {d.max():.3g} (bound 0.02), mean "
                                 f"{d.mean():.3g} (bound 2e-3); images in {out}")


def _shadow_check(offset, bound: float, origin_images, gl_ctx, tmp_path) -> None:
    for img in _far(offset, True, tmp_path, gl_ctx):
        d = _diff(img, origin_images[True])
        share = float((d > 0.01).mean())
        if not share <= bound:
            out = sl.write_failure_images(f"far-shadowed-{offset[0]:g}", new=img,
                                          reference=origin_images[True])
            raise AssertionError(f"offset {offset}: {share:.1%} of the pixels are off by "
                                 f"more than 1% of the image max (bound {bound:.0%}); "
                                 f"images in {out}")


def test_shadows_at_1e4_m_are_the_shadows_at_the_origin(origin_images, gl_ctx,
                                                        tmp_path) -> None:
    _shadow_check((1e4, 0.0, 0.0), 0.05, origin_images, gl_ctx, tmp_path)


def test_shadows_far_from_the_origin(origin_images, gl_ctx, tmp_path) -> None:
    _shadow_check((1e5, 1e5, 0.0), 0.05, origin_images, gl_ctx, tmp_path)
