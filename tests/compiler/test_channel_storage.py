"""Per-channel storage of half-float caches (``compress.choose_storage``).

With half storage asked for, a channel goes to float16 only where float16 holds it:
values beyond float16's range (1e5 m from the origin), points and directions (vec3:
positions, view vectors, normals) unless exact, ids not exact, and channels whose
rounding exceeds ``HALF_REL_TOL`` of their largest value stay float32; colours and
weights in [0, 1] go to float16.  The cache keeps the float16 and float32 columns
apart and loading joins them into the float32 ``(n, k)`` view the runtime reads; a
cache written before (one array per material, all float16 or all float32) still loads.
"""

from __future__ import annotations

import numpy as np
import pytest

from lightspeed.compiler.bake.cache import CacheContents, CacheError, read_cache, write_cache
from lightspeed.compiler.bake.cache_io import load_material_channels
from lightspeed.compiler.bake.compress import (FLOAT, HALF, HALF_MAX, HALF_REL_TOL,
                                               ChannelStorage, apply_storage,
                                               choose_storage)
from lightspeed.compiler.passes.split import ChannelLayout

N = 200


def _layout_and_values(rng: np.random.Generator):
    layout = ChannelLayout.of([
        ("base", "color", "Mat.BSDF"),  # a colour in [0, 1]
        ("far", "float", "Mat.Math"),  # a distance of 1e5 m
        ("geom.P", "vec3", ""),  # positions 1..4 m from the origin
        ("geom.I", "vec3", "Mat.BSDF"),  # unit view vectors
        ("facing", "vec3", "Mat.BSDF"),  # axis-aligned face normals: exact in float16
        ("tiny", "color", "Mat.BSDF"),  # a colour in float16's subnormal range
        ("id", "int", "Mat.Attr"),  # ids beyond 2048: not exact in float16
        ("flag", "bool", "Mat.Geo"),
    ])
    i = rng.normal(size=(N, 3))
    faces = np.eye(3)[rng.integers(0, 3, N)] * rng.choice([-1.0, 1.0], (N, 1))
    values = {
        "base": rng.random((N, 3)), "far": 1e5 + rng.random(N),
        "geom.P": rng.uniform(1.0, 4.0, (N, 3)), "geom.I": i / np.linalg.norm(i, axis=1,
                                                                              keepdims=True),
        "facing": faces, "tiny": rng.uniform(1e-7, 1e-5, (N, 3)),
        "id": rng.integers(3000, 9000, N), "flag": rng.random(N) > 0.5,
    }
    return layout, layout.pack(values, N)


def test_the_per_channel_rule() -> None:
    layout, packed = _layout_and_values(np.random.default_rng(1))
    s = choose_storage(layout, packed, half=True)
    assert s.dtypes == {"base": HALF, "far": FLOAT, "geom.P": FLOAT, "geom.I": FLOAT,
                        "facing": HALF, "tiny": FLOAT, "id": FLOAT, "flag": HALF}
    assert "beyond float16's range" in s.why["far"] and f"{HALF_MAX:g}" in s.why["far"]
    assert "far" not in s.half_error  # it would be Inf: no rounding error to state
    assert "point or direction" in s.why["geom.P"] and "point or direction" in s.why["geom.I"]
    assert "exact in float16" in s.why["facing"] and s.half_error["facing"] == 0.0
    assert "exceeds the tolerance" in s.why["tiny"] and s.half_error["tiny"] > HALF_REL_TOL
    assert "not exact" in s.why["id"]
    # Normal-range values round by at most 2**-11 of their magnitude: well within.
    assert 0.0 < s.half_error["base"] <= 2.0 ** -11 < HALF_REL_TOL
    assert s.diagnostics("Mat") == [f"material 'Mat': cached channel 'far' {s.why['far']}"]
    assert s.kind(layout) == "mixed"
    assert s.scalars(layout, HALF) == 3 + 3 + 1 and s.scalars(layout, FLOAT) == 1 + 3 + 3 + 3 + 1
    assert s.nbytes(layout, N) == N * (2 * 7 + 4 * 11)


def test_without_half_storage_every_channel_is_float32() -> None:
    layout, packed = _layout_and_values(np.random.default_rng(2))
    s = choose_storage(layout, packed, half=False)
    assert set(s.dtypes.values()) == {FLOAT} and s.kind(layout) == FLOAT
    assert np.array_equal(apply_storage(layout, packed, s), packed)


def test_a_far_channel_stays_float32_and_a_colour_goes_half() -> None:
    """The two cases of the issue, alone: 1e5 m stays float32, [0, 1] colour goes half."""
    layout = ChannelLayout.of([("dist", "float", ""), ("col", "color", "")])
    rng = np.random.default_rng(3)
    packed = layout.pack({"dist": np.full(N, 1e5) + rng.random(N),
                          "col": rng.random((N, 3))}, N)
    s = choose_storage(layout, packed, half=True)
    assert s.dtype("dist") == FLOAT and s.dtype("col") == HALF
    view = apply_storage(layout, packed, s)
    assert view.dtype == np.float32 and view.shape == packed.shape
    assert np.array_equal(view[:, 0], packed[:, 0])  # float32 channel untouched
    assert np.array_equal(view[:, 1:], packed[:, 1:].astype(np.float16).astype(np.float32))


def test_split_and_join_round_trip() -> None:
    layout, packed = _layout_and_values(np.random.default_rng(4))
    s = choose_storage(layout, packed, half=True)
    half, full = s.split(layout, packed)
    assert half.dtype == np.float16 and half.shape == (N, 7)
    assert full.dtype == np.float32 and full.shape == (N, 11)
    view = s.join(layout, half, full, N)
    assert np.array_equal(view, apply_storage(layout, packed, s))
    with pytest.raises(ValueError, match="float16 channels"):
        s.join(layout, half[:, :3], full, N)
    with pytest.raises(ValueError, match="float32 channels"):
        s.join(layout, half, full.astype(np.float64), N)


def _entry(layout: ChannelLayout, storage: ChannelStorage | None, dtype: str) -> dict:
    x = {"index": 0, "name": "Mat", "count": N, "layout": layout.to_json(),
         "channel_dtype": dtype}
    if storage is not None:
        x["channel_storage"] = storage.to_json()
    return x


def test_the_cache_keeps_both_parts_and_loading_returns_float32(tmp_path) -> None:
    layout, packed = _layout_and_values(np.random.default_rng(5))
    s = choose_storage(layout, packed, half=True)
    half, full = s.split(layout, packed)
    path = str(tmp_path / "cache")
    write_cache(path, CacheContents(manifest={"materials": [_entry(layout, s, "mixed")]},
                                    arrays={"dfb_0": full, "dfb_0_f16": half}))
    c = read_cache(path)  # checksums verified as for every array
    assert c.arrays["dfb_0_f16"].dtype == np.float16
    x = c.manifest["materials"][0]
    back, view = load_material_channels(path, x, ChannelLayout.from_json(x["layout"]),
                                        c.arrays)
    assert back.dtypes == s.dtypes and back.why == s.why
    assert view.dtype == np.float32 and view.shape == (N, layout.scalars)
    assert np.array_equal(view, apply_storage(layout, packed, s))
    # A missing float16 part is refused with "bake again", never half-loaded.
    del c.arrays["dfb_0_f16"]
    with pytest.raises(CacheError, match="bake again"):
        load_material_channels(path, x, layout, c.arrays)


@pytest.mark.parametrize("dtype", [np.float16, np.float32])
def test_a_cache_from_before_per_channel_storage_still_loads(tmp_path, dtype) -> None:
    layout, packed = _layout_and_values(np.random.default_rng(6))
    packed[:, layout.channel("far").offset] = 7.0  # an old float16 cache held no 1e5
    old = packed.astype(dtype)
    path = str(tmp_path / "old")
    name = np.dtype(dtype).name
    write_cache(path, CacheContents(manifest={"materials": [_entry(layout, None, name)]},
                                    arrays={"dfb_0": old}))
    c = read_cache(path)
    s, view = load_material_channels(path, c.manifest["materials"][0], layout, c.arrays)
    assert set(s.dtypes.values()) == {name} and "before per-channel" in s.why["base"]
    assert view.dtype == np.float32 and np.array_equal(view, old.astype(np.float32))
    with pytest.raises(CacheError, match="bake again"):  # the wrong width: refused
        load_material_channels(path, c.manifest["materials"][0], layout,
                               {"dfb_0": old[:, :5]})
