"""Indirect framebuffer: coalescing, culling, ordering and the numpy gather."""

from __future__ import annotations

import numpy as np

from lightspeed.compiler.bake.ifb import LEVELS, build_ifb, coalesce, resolve


def _raw(rng, w=8, h=6, s=40, e=600, colored=False):
    pix = rng.integers(0, w * h, e)
    smp = rng.integers(0, s // 2, e) * 2  # odd samples never referenced: must be culled
    wt = rng.random((e, 3) if colored else e)
    bg = rng.random((w * h, 3) if colored else w * h)
    return pix, smp, wt, bg


def _direct(w, h, pix, smp, wt, bg, cols, bgc):
    out = np.zeros((w * h, 3))
    ww = wt if wt.ndim == 2 else np.repeat(wt[:, None], 3, axis=1)
    for c in range(3):
        out[:, c] = np.bincount(pix, weights=ww[:, c] * cols[smp, c], minlength=w * h)
    out += (bg if bg.ndim == 2 else bg[:, None]) * bgc
    return out.reshape(h, w, 3)


def test_coalesce_sums_duplicates() -> None:
    p, s, w = coalesce(np.array([0, 0, 1, 0]), np.array([3, 3, 3, 2]),
                       np.array([0.25, 0.5, 1.0, 0.0]), 10)
    assert list(zip(p, s, w)) == [(0, 3, 0.75), (1, 3, 1.0)]


def test_full_level_equals_direct_sum_and_culls() -> None:
    rng = np.random.default_rng(0)
    for colored in (False, True):
        pix, smp, wt, bg = _raw(rng, colored=colored)
        ifb = build_ifb(8, 6, pix, smp, wt, bg, 40)
        cols = rng.random((40, 3))
        bgc = np.array([0.2, 0.3, 0.4])
        img = resolve(ifb, cols[ifb.order], bgc)
        np.testing.assert_allclose(img, _direct(8, 6, pix, smp, wt, bg, cols, bgc), rtol=1e-6)
        assert set(ifb.order.tolist()) == set(np.unique(smp).tolist())  # odd ones culled
        assert ifb.entries == len(np.unique(pix * 40 + smp))
        assert ifb.colored == colored


def test_entries_sorted_by_weight_and_levels_need_prefixes() -> None:
    rng = np.random.default_rng(1)
    pix, smp, wt, bg = _raw(rng)
    ifb = build_ifb(8, 6, pix, smp, wt, bg, 40)
    for p in range(48):
        seg = ifb.weight[ifb.offsets[p]:ifb.offsets[p + 1]]
        assert np.all(np.diff(seg) <= 0)
    assert ifb.prefix == sorted(ifb.prefix) and ifb.prefix[-1] == len(ifb.order)
    for lvl in range(LEVELS - 1):
        used = ifb.level_sample[lvl]
        assert used.max() < ifb.prefix[lvl]
    # Coarse levels keep each block's brightness: constant colour stays constant.
    cols = np.ones((40, 3))
    full = resolve(ifb, cols[ifb.order], np.ones(3))
    for lvl in range(LEVELS - 1):
        coarse = resolve(ifb, cols[ifb.order], np.ones(3), lvl)
        b = (4, 2, 1)[lvl]
        np.testing.assert_allclose(coarse[::b, ::b], full[::b, ::b], rtol=1e-6)


def test_groups_stay_contiguous_and_each_level_needs_a_prefix_of_each_group() -> None:
    rng = np.random.default_rng(4)
    pix, smp, wt, bg = _raw(rng)
    groups = rng.integers(0, 3, 40)
    ifb = build_ifb(8, 6, pix, smp, wt, bg, 40, groups=groups, n_groups=3)
    og = groups[ifb.order]
    assert np.all(np.diff(og) >= 0)
    assert ifb.group_offsets[-1] == len(ifb.order)
    for lvl in range(LEVELS - 1):
        for s in ifb.level_sample[lvl][ifb.level_sample[lvl] >= 0]:
            g = og[s]
            assert s < ifb.group_offsets[g] + ifb.group_prefix[g, lvl]
    np.testing.assert_array_equal(ifb.group_prefix[:, -1], np.diff(ifb.group_offsets))
    cols = rng.random((40, 3))
    img = resolve(ifb, cols[ifb.order], np.zeros(3))
    np.testing.assert_allclose(img, _direct(8, 6, pix, smp, wt, bg, cols, np.zeros(3)),
                               rtol=1e-6)
