"""The hider's pixel-by-pixel splat and incremental coalescing equal the plain method.

``hider._splat_layer`` gathers each layer's entries pixel by pixel and coalesces them,
and ``hider._Entries`` merges the layers' sorted runs.  The reference here is the plain
method: splat every hit to each pixel its filter reaches (from ``floor`` of its raster
position, tap by tap), concatenate every entry of every layer and sum per (pixel, key)
at once.  Random layers reuse keys across layers (the cross-pass duplicates of a bake),
leave holes (no hit), mix grey (one column) and RGB weights, use jitters at the edges of
[0, 1), and small block sizes force many row blocks and merges.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from lightspeed.compiler.bake import hider
from lightspeed.compiler.bake.filters import pixel_filter
from lightspeed.compiler.stats import StageMeter

Layer = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]

JITTERS = [0.0, 0.25, 0.5, 0.75, 1.0 - 2.0 ** -53]


def _reference(layers: list[Layer], flt, w: int, h: int) -> tuple[dict, int]:
    """(key, pixel) -> summed weight, splatting hit by hit; and the raw entry count."""
    reach = int(math.ceil(flt.radius + 0.5))
    offs = np.arange(-reach, reach + 1)
    pix, key, wt = [], [], []
    for sx, sy, keys, iw, lw in layers:
        yy, xx = np.nonzero(keys[..., 0] >= 0)
        hx, hy = sx[xx], sy[yy]
        k, i, lw_ = keys[yy, xx], iw[yy, xx], lw[yy, xx]
        bx, by = np.floor(hx).astype(np.int64), np.floor(hy).astype(np.int64)
        for oy in offs:
            py = by + oy
            fy = flt.weight_1d(py + 0.5 - hy)
            for ox in offs:
                px = bx + ox
                f = flt.weight_1d(px + 0.5 - hx) * fy
                ok = (f > 0) & (px >= 0) & (px < w) & (py >= 0) & (py < h)
                for c in range(k.shape[1]):
                    pix.append((py * w + px)[ok])
                    key.append(k[ok, c])
                    wt.append(lw_[ok] * (f[ok] * i[ok, c])[:, None])
    if not pix:
        return {}, 0
    cols = max(x.shape[1] for x in wt)
    pix, key = np.concatenate(pix), np.concatenate(key)
    wt = np.concatenate([np.repeat(x, cols // x.shape[1], axis=1) for x in wt])
    ukey, kid = np.unique(key, return_inverse=True)
    comb, inv = np.unique(kid * (w * h) + pix, return_inverse=True)
    sums = np.stack([np.bincount(inv, weights=wt[:, c], minlength=len(comb))
                     for c in range(cols)], axis=1)
    return {(int(ukey[c // (w * h)]), int(c % (w * h))): sums[n]
            for n, c in enumerate(comb)}, len(pix)


def _layers(rng: np.random.Generator, n: int, w: int, h: int, margin: int, corners: int,
            coloured_from: int | None) -> list[Layer]:
    gh, gw = h + 2 * margin, w + 2 * margin
    # Sparse int64 keys like the hider's packed micro-vertex keys, few enough that most
    # recur in many layers; every third layer brings keys not seen before.
    pool = rng.choice(2 ** 62, size=120, replace=False).astype(np.int64)
    out = []
    for b in range(n):
        jx, jy = rng.choice(JITTERS + [float(rng.random())], 2)
        sx = np.arange(gw) - margin + jx
        sy = np.arange(gh) - margin + jy
        keys = rng.choice(pool if b % 3 == 0 else pool[:60], (gh, gw, corners))
        keys[rng.random((gh, gw)) < 0.3] = -1  # no hit there
        if b % 2:  # a deep layer: hits in one rectangle only (maybe none, maybe a corner)
            y0, y1 = np.sort(rng.integers(0, gh + 1, 2))
            x0, x1 = np.sort(rng.integers(0, gw + 1, 2))
            inside = np.zeros((gh, gw), dtype=bool)
            inside[y0:y1, x0:x1] = True
            keys[~inside] = -1
        iw = rng.random((gh, gw, corners))
        iw[..., 0] = np.where(rng.random((gh, gw)) < 0.1, 0.0, iw[..., 0])  # on a vertex
        cols = 3 if coloured_from is not None and b >= coloured_from else 1
        lw = rng.random((gh, gw, cols))
        iw[keys < 0], lw[keys[..., 0] < 0] = 0.0, 0.0  # no hit, no weight
        out.append((sx, sy, keys, iw, lw))
    return out


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("flt_spec", [("BLACKMAN_HARRIS", 1.5), ("GAUSSIAN", 0.7),
                                      ("BOX", 1.0), ("BLACKMAN_HARRIS", 3.1),
                                      ("BLACKMAN_HARRIS", 0.8)])  # taps past the band
def test_pixel_by_pixel_coalescing_equals_the_plain_splat(monkeypatch, seed: int,
                                                          flt_spec) -> None:
    rng = np.random.default_rng(seed)
    monkeypatch.setattr(hider, "FLUSH_ENTRIES", int(rng.choice([1, 40, 10 ** 9])))
    monkeypatch.setattr(hider, "SPLAT_CANDIDATES", int(rng.choice([1, 100, 1 << 21])))
    flt = pixel_filter(*flt_spec)
    margin = int(math.ceil(flt.radius))
    offs = np.arange(-int(math.ceil(flt.radius + 0.5)), int(math.ceil(flt.radius + 0.5)) + 1)
    w, h = int(rng.integers(1, 9)), int(rng.integers(1, 7))
    layers = _layers(rng, int(rng.integers(1, 7)), w, h, margin, [1, 3][seed % 2],
                     coloured_from=[None, 0, 2, None][seed % 4])
    ent = hider._Entries(w * h, keyed=True, meter=StageMeter())
    for sx, sy, keys, iw, lw in layers:
        hit = keys[..., 0] >= 0
        ids = np.full(keys.shape, -1, dtype=np.int64)
        ids[hit] = ent.ids(keys[hit])
        ent.add(*hider._splat_layer(flt, offs, margin, sx, sy, w, h, ids, iw, lw,
                                    ent.id_span))
    pix, smp, wt, keys = ent.result()
    ref, raw = _reference(layers, flt, w, h)
    assert ent.raw == raw
    # Samples: the distinct keys some entry uses, sorted; every one used.
    assert keys.tolist() == sorted({k for k, _ in ref})
    assert len(np.unique(smp)) == len(keys)
    got = {(int(keys[s]), int(p)): wt[n] for n, (s, p) in enumerate(zip(smp, pix))}
    assert len(got) == len(pix) == len(ref)  # every (key, pixel) once
    for k, v in ref.items():  # the same sums, up to their order
        np.testing.assert_allclose(got[k], v, rtol=1e-12, atol=1e-15)
    assert wt.shape[1] == max(x[4].shape[2] for x in layers) or not len(pix)


def test_grey_rows_are_repeated_exactly_when_colour_arrives(monkeypatch) -> None:
    monkeypatch.setattr(hider, "FLUSH_ENTRIES", 1)
    ent = hider._Entries(4, keyed=True)
    span = ent.id_span
    a, b = ent.ids(np.array([7, 9]))
    ent.add(np.array([0 * span + a, 1 * span + a]), np.array([[0.25], [0.5]]), 2)
    ent.add(np.array([1 * span + a, 2 * span + b]),
            np.array([[0.1, 0.2, 0.3], [1.0, 2.0, 3.0]]), 2)
    pix, smp, w, keys = ent.result()
    assert keys.tolist() == [7, 9] and ent.raw == 4 and ent.flushes == 2
    got = {(int(keys[s]), int(p)): w[k].tolist() for k, (s, p) in enumerate(zip(smp, pix))}
    assert got == {(7, 0): [0.25] * 3, (7, 1): [0.6, 0.7, 0.8], (9, 2): [1.0, 2.0, 3.0]}


def test_keys_no_entry_uses_are_not_samples() -> None:
    ent = hider._Entries(4, keyed=True)
    ids = ent.ids(np.array([[30, 10], [20, 10]]))  # a guard-band hit registers 20 and 30
    assert ids[0, 1] == ids[1, 1] and len(np.unique(ids)) == 3
    ent.add(np.array([1, 3]) * ent.id_span + ids[0, 1], np.array([[2.0], [1.0]]), 2)
    pix, smp, w, keys = ent.result()
    assert keys.tolist() == [10] and pix.tolist() == [1, 3] and smp.tolist() == [0, 0]


def test_hit_indices_are_their_own_ids() -> None:
    ent = hider._Entries(4, keyed=False)
    ids = ent.ids(np.array([[0], [1], [2]]))
    assert ids[:, 0].tolist() == [0, 1, 2]
    ent.add(np.array([0 * ent.id_span + 2, 3 * ent.id_span + 0]), np.array([[1.0], [4.0]]),
            2)
    pix, smp, w, keys = ent.result()
    assert keys.tolist() == [0, 2] and pix.tolist() == [0, 3] and smp.tolist() == [1, 0]


def test_nothing_added() -> None:
    for keyed in (True, False):
        pix, smp, w, keys = hider._Entries(4, keyed=keyed).result()
        assert len(pix) == len(smp) == len(w) == len(keys) == 0


def test_stage_meter_partitions_nested_stages() -> None:
    meter = StageMeter()
    t0 = time.perf_counter()
    with meter.stage("visibility"):
        for _ in range(3):
            with meter.stage("splat"):
                with meter.stage("coalesce"):
                    np.ones(10)
    with meter.stage("ifb"):
        pass
    total = time.perf_counter() - t0
    st = meter.to_dict()["stages"]
    assert [v["name"] for v in st] == ["visibility", "visibility/splat",
                                       "visibility/coalesce", "ifb"]
    assert all(v["s"] >= 0.0 and v["peak_growth_mb"] >= 0.0 for v in st)
    assert sum(v["s"] for v in st) <= total + 1e-6
