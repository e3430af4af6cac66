"""Deep-framebuffer channels stored as float16 (``BakeOptions.half_channels``).

float16 keeps 11 significant bits (relative rounding 4.9e-4) and reaches 65504.  Bounds
(measured in brackets, 32x24 stress scene):

* half preview vs the in-house reference (full precision) and vs the float32 bake's
  preview: max error <= 2e-3 of the image max (4.3e-4; 6.6e-4 with base colours down in
  float16's subnormal range, 1e-7..1e-5);
* sharp glossy lobes (0 < roughness < 0.2) amplify the rounding of the cached view and
  position channels: 4% of the image max at roughness 0.01, 10% at 0.03, 1% at 0.1
  (2e-4 at roughness 0, 7e-4 at 0.2), so the random test keeps roughness at 0 or
  >= 0.2 and ``test_half_channels_with_sharp_highlights`` is xfail (see its reason);
* values beyond float16's range (positions 1e5 m from the origin) must not become Inf:
  that material is stored as float32, with a diagnostic naming material and channel,
  and then meets the 1e-4 bar exactly;
* always: finite output, no pixel zeroed, the cache loads and verifies and keeps the
  dtype it was written with.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, note
from hypothesis import strategies as st

from lightspeed.runtime.session import Session

import stresslib as sl

HALF_BOUND = 2e-3


def _images(path: str, gl_ctx, ref: sl.Reference | None = None):
    out = {}
    for backend in ("numpy", "gl"):
        s = Session(path, backend=backend, ctx=gl_ctx if backend == "gl" else None)
        try:
            out[backend] = sl.render_checked(s, 3)
            sl.render_checked(s, 0)
            if ref is not None:
                out[f"{backend}-reference"] = ref.image(s)
        finally:
            s.release()
    return out


def _half_against_float(scene, gl_ctx, tmp_path, tag: str) -> float:
    half_path, float_path = str(tmp_path / "half"), str(tmp_path / "float")
    half = sl.bake_cache(scene, half_path, gl_ctx, half_channels=True)
    sl.bake_cache(scene, float_path, gl_ctx)
    assert all(m.channels.dtype == np.float16 for m in half.materials if m.count)
    back = sl.assert_cache_intact(half_path, half.scene.content_hash())
    assert all(m.channels.dtype == np.float16 for m in back.materials if m.count)
    h = _images(half_path, gl_ctx, sl.Reference(half))
    f = _images(float_path, gl_ctx)
    worst = 0.0
    for backend in ("numpy", "gl"):
        worst = max(worst, sl.assert_close_to_reference(
            h[backend], h[f"{backend}-reference"], HALF_BOUND, f"half-ref-{tag}-{backend}"))
        worst = max(worst, sl.assert_close_to_reference(
            h[backend], f[backend], HALF_BOUND, f"half-float-{tag}-{backend}"))
    return worst


def test_half_channels_stay_within_their_precision(gl_ctx, tmp_path) -> None:
    err = _half_against_float(sl.stress_scene(), gl_ctx, tmp_path, "plain")
    print(f"\nhalf channels: worst error {err:.3g} of the image max")


@sl.stress_settings(max_examples=4)
@given(color=st.tuples(*[st.floats(-8, 0).map(lambda e: 10.0 ** e)] * 3),
       rough=st.one_of(st.sampled_from([0.0, 0.2, 1.0]), st.floats(0.2, 1.0)))
def test_half_channels_over_many_magnitudes(gl_ctx, tmp_path_factory, color, rough) -> None:
    note(f"box base colour {color}, roughness {rough}")
    scene = sl.stress_scene(box=sl.principled("Box", color, rough))
    _half_against_float(scene, gl_ctx, tmp_path_factory.mktemp("half"), "magnitudes")


def test_channels_beyond_the_half_range_stay_float(gl_ctx, tmp_path) -> None:
    path = str(tmp_path / "cache")
    result = sl.bake_cache(sl.stress_scene(offset=(1e5, 0.0, 0.0)), path, gl_ctx,
                           half_channels=True)
    assert all(m.channels.dtype == np.float32 for m in result.materials)
    assert any("'geom.P'" in d and "float16's range" in d and "material 'Box'" in d
               for d in result.diagnostics), result.diagnostics
    imgs = _images(path, gl_ctx, sl.Reference(result))
    for backend in ("numpy", "gl"):
        sl.assert_close_to_reference(imgs[backend], imgs[f"{backend}-reference"],
                                     sl.REFERENCE_BAR, f"half-far-{backend}")
    back = sl.assert_cache_intact(path, result.scene.content_hash())
    assert all(m.channels.dtype == np.float32 for m in back.materials)


@pytest.mark.xfail(strict=True, reason="float16 view/position channels (geom.I, geom.P) "
                   "feeding a GGX lobe of roughness 0.03 give 10% of the image max: "
                   "half storage needs those channels kept float32 (a per-channel dtype "
                   "in the deep framebuffer: baker, cache_io and runtime/gl_backend) or "
                   "a per-material fallback for sharp lobes")
def test_half_channels_with_sharp_highlights(gl_ctx, tmp_path) -> None:
    scene = sl.stress_scene(box=sl.principled("Box", (0.01, 0.01, 0.01), 0.03),
                            floor=sl.principled("Floor", (0.01, 0.01, 0.01), 0.03))
    _half_against_float(scene, gl_ctx, tmp_path, "sharp")
