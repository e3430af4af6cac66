"""Deep-framebuffer channels stored as float16 (``BakeOptions.half_channels``).

float16 keeps 11 significant bits (relative rounding 4.9e-4) and reaches 65504.  Half
storage is decided per channel (``compress.choose_storage``): points and directions
(``geom.P``, ``geom.I``, normals: vec3) stay float32 unless float16 holds them exactly,
and so do channels beyond float16's range or whose rounding exceeds ``HALF_REL_TOL``
(1e-3) of their largest value (float16's subnormal range); colours, weights and cosines
go to float16.  Bounds (measured in brackets, 32x24 stress scene, llvmpipe and numpy):

* half preview vs the in-house reference (full precision) and vs the float32 bake's
  preview: max error <= 2e-3 of the image max (8.6e-5; 1.0e-3 when every channel was
  float16, before per-channel storage; base colours down to 1e-8 stay within it: the
  subnormal ones are kept float32);
* sharp glossy lobes (roughness 0.01..0.1) amplify float16 rounding of the view and
  position channels: 0.6-7% of the image max at roughness 0.01-0.1 when every channel
  was float16, 1.3e-4..4.2e-4 now that ``geom.I``/``geom.P`` stay float32, so
  ``test_half_channels_with_sharp_highlights`` keeps the same 2e-3 bound and the random
  test draws roughness from the whole 0..1;
* values beyond float16's range (positions 1e5 m from the origin) must not become Inf:
  that channel is stored as float32, with a diagnostic naming material and channel, and
  the image stays within the half bound of the reference;
* always: finite output, no pixel zeroed, the cache loads and verifies, the loaded
  channels are the float32 ``(n, k)`` view equal bit for bit to the bake's, and every
  channel keeps the storage type it was written with.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, note
from hypothesis import strategies as st

from lightspeed.compiler.bake.compress import FLOAT, HALF, VECTOR_TYPES
from lightspeed.runtime.session import Session

from tests.support import stresslib as sl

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


def _check_storage(half, back) -> None:
    """Per-channel storage: points and directions float32 unless exact, something
    float16 in every shown material, and the loaded cache identical to the bake."""
    for m, mb in zip(half.materials, back.materials):
        assert m.channels.dtype == mb.channels.dtype == np.float32
        assert np.array_equal(m.channels, mb.channels), m.name
        assert mb.storage.dtypes == m.storage.dtypes, m.name
        if not m.count:
            continue
        assert set(m.storage.dtypes) == set(m.layout.names)
        for c in m.layout.channels:
            if c.type in VECTOR_TYPES and m.storage.half_error.get(c.name) != 0.0:
                assert m.storage.dtype(c.name) == FLOAT, (m.name, c.name)
        assert m.storage.names(m.layout, HALF), m.name
        if "geom.P" in m.layout.names:
            assert m.storage.dtype("geom.P") == FLOAT
    report = back.manifest["needs"]["report"]["channels"]["half_storage"]
    assert report["needed"] and 0 < report["cost"]["bytes"] < report["cost"]["bytes_float32"]


def _half_against_float(scene, gl_ctx, tmp_path, tag: str) -> float:
    half_path, float_path = str(tmp_path / "half"), str(tmp_path / "float")
    half = sl.bake_cache(scene, half_path, gl_ctx, half_channels=True)
    sl.bake_cache(scene, float_path, gl_ctx)
    back = sl.assert_cache_intact(half_path, half.scene.content_hash())
    _check_storage(half, back)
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
       rough=st.one_of(st.sampled_from([0.0, 0.01, 0.03, 0.2, 1.0]), st.floats(0.01, 1.0)))
def test_half_channels_over_many_magnitudes(gl_ctx, tmp_path_factory, color, rough) -> None:
    note(f"box base colour {color}, roughness {rough}")
    scene = sl.stress_scene(box=sl.principled("Box", color, rough))
    _half_against_float(scene, gl_ctx, tmp_path_factory.mktemp("half"), "magnitudes")


def test_channels_beyond_the_half_range_stay_float(gl_ctx, tmp_path) -> None:
    path = str(tmp_path / "cache")
    result = sl.bake_cache(sl.stress_scene(offset=(1e5, 0.0, 0.0)), path, gl_ctx,
                           half_channels=True)
    for m in result.materials:
        assert m.storage.dtype("geom.P") == FLOAT
        assert "beyond float16's range" in m.storage.why["geom.P"], m.storage.why
        assert m.storage.names(m.layout, HALF), m.name  # the others still go half
    assert any("'geom.P'" in d and "float16's range" in d and "material 'Box'" in d
               for d in result.diagnostics), result.diagnostics
    imgs = _images(path, gl_ctx, sl.Reference(result))
    for backend in ("numpy", "gl"):
        sl.assert_close_to_reference(imgs[backend], imgs[f"{backend}-reference"],
                                     HALF_BOUND, f"half-far-{backend}")
    back = sl.assert_cache_intact(path, result.scene.content_hash())
    for m, mb in zip(result.materials, back.materials):
        assert mb.storage.dtypes == m.storage.dtypes
        assert mb.channels.dtype == np.float32 and np.array_equal(mb.channels, m.channels)
        assert np.all(np.abs(mb.channels[:, m.layout.channel("geom.P").offset]) > 9e4)


def test_half_channels_with_sharp_highlights(gl_ctx, tmp_path) -> None:
    """GGX lobes of roughness 0.03 everywhere: the view and position channels stay
    float32, so the half bake meets the same bound as the plain scene (6-7% of the image
    max when they were float16)."""
    scene = sl.stress_scene(box=sl.principled("Box", (0.01, 0.01, 0.01), 0.03),
                            floor=sl.principled("Floor", (0.01, 0.01, 0.01), 0.03))
    err = _half_against_float(scene, gl_ctx, tmp_path, "sharp")
    print(f"\nhalf channels, roughness 0.03: worst error {err:.3g} of the image max")
