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


def test_tiled_resolve_equals_the_whole_image_at_every_level() -> None:
    from lightspeed.compiler.bake.tiles import plan_tiles, resolve_tiled

    rng = np.random.default_rng(9)
    w, h, s = 37, 29, 300
    pix = rng.integers(0, w * h, 5000)
    # Mostly local references, as real caches have, so tiles share few samples.
    smp = np.clip((pix % w) * s // w + rng.integers(-5, 6, 5000), 0, s - 1)
    wt = rng.random(5000)
    bg = rng.random(w * h) * 0.1
    ifb = build_ifb(w, h, pix, smp, wt, bg, s)
    cols = rng.random((len(ifb.order), 3))
    per_sample = np.full(len(ifb.order), 64)
    whole = plan_tiles(ifb, per_sample, 1 << 30)
    assert len(whole) == 1
    tiles = plan_tiles(ifb, per_sample, 20_000)
    assert len(tiles) > 1
    assert sum((t.x1 - t.x0) * (t.y1 - t.y0) for t in tiles) == w * h
    assert all(t.x0 % 4 == 0 and t.y0 % 4 == 0 for t in tiles)
    for level in range(LEVELS):
        np.testing.assert_allclose(resolve_tiled(ifb, tiles, cols, np.ones(3), level),
                                   resolve(ifb, cols, np.ones(3), level), rtol=1e-12)


def _tailed(rng, colored: bool, w=8, h=6, s=60):
    """Raw entries with a few heavy entries per pixel and many light 'filter tails'."""
    pix = np.concatenate([np.repeat(np.arange(w * h), 3), rng.integers(0, w * h, 2000)])
    smp = rng.integers(0, s, len(pix))
    heavy = rng.random((w * h * 3, 3) if colored else w * h * 3) + 0.5
    light = rng.random((2000, 3) if colored else 2000) * 1e-4
    return pix, smp, np.concatenate([heavy, light]), np.zeros((w * h, 3) if colored else w * h)


def test_pruning_keeps_each_pixels_weight_and_bounds_the_change() -> None:
    from lightspeed.compiler.bake.ifb import prune

    rng = np.random.default_rng(5)
    for colored in (False, True):
        pix, smp, wt, bg = _tailed(rng, colored)
        exact = build_ifb(8, 6, pix, smp, wt, bg, 60)
        stats: dict = {}
        pruned = build_ifb(8, 6, pix, smp, wt, bg, 60, min_weight=1e-3, stats=stats)
        assert 0 < stats["ifb_pruned"] and pruned.entries == exact.entries - stats["ifb_pruned"]
        frac = stats["ifb_pruned_max_fraction"]
        assert 0 < frac < 1e-3 * 12  # at most (entries of a pixel) x min_weight
        # Every pixel keeps its surface weight per channel: a flat colour is exact.
        flat = [resolve(f, np.full((len(f.order), 3), 0.7), np.zeros(3))
                for f in (exact, pruned)]
        np.testing.assert_allclose(flat[1], flat[0], rtol=1e-6)
        # Any colours: a pixel moves by at most 2 x the moved share x its weight x max|c|.
        cols = rng.random((60, 3)) * 5.0
        a = resolve(exact, cols[exact.order], np.zeros(3))
        b = resolve(pruned, cols[pruned.order], np.zeros(3))
        ww = exact.weight if exact.weight.ndim == 1 else exact.weight.sum(axis=1)
        tot = np.add.reduceat(ww.astype(np.float64), exact.offsets[:-1]).reshape(6, 8)
        assert np.all(np.abs(a - b) <= 2 * frac * tot[..., None] * 5.0 + 1e-6)
    # Nothing lighter than the threshold: nothing pruned, the IFB is unchanged.
    p0, s0, w0, b0 = _raw(np.random.default_rng(2))
    st: dict = {}
    same = build_ifb(8, 6, p0, s0, w0 + 1.0, b0, 40, min_weight=1e-6, stats=st)
    assert st["ifb_pruned"] == 0 and same.entries == build_ifb(8, 6, p0, s0, w0 + 1.0,
                                                               b0, 40).entries
    # A pixel all of whose entries are under the threshold keeps them all.
    p, s, w, n = prune(np.zeros(20, np.int64), np.arange(20), np.full(20, 0.05), 1, 0.1)
    assert len(p) == 20 and n["pruned"] == 0
