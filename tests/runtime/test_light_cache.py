"""The light cache: exact sums, subtract/add patches, and drift under 100,000 edits."""

from __future__ import annotations

import numpy as np

from lightspeed.runtime.light_cache import LightCache


def _setup(n=64, lights=8, states=5, seed=0):
    rng = np.random.default_rng(seed)
    # Contributions of every (light, state), spanning 1e-3..1e3 like real scenes do.
    table = {(f"L{i}", s): (rng.random((n, 3)) * 10.0 ** rng.uniform(-3, 3))
             .astype(np.float32) for i in range(lights) for s in range(states)}
    emission = (rng.random((n, 3)) * 0.1).astype(np.float32)
    calls = {"contrib": 0}

    def contribution(level, name, key):
        calls["contrib"] += 1
        return table[(name, key)]

    cache = LightCache(1, n, contribution, lambda level: emission)
    return rng, table, emission, cache, calls


def _fresh(table, emission, wanted):
    acc = emission.astype(np.float64).copy()
    for name, key in wanted.items():
        acc += table[(name, key)]
    return acc


def test_patches_are_exact_sums_and_touch_only_changed_lights() -> None:
    rng, table, emission, cache, calls = _setup()
    wanted = {f"L{i}": 0 for i in range(8)}
    cache.sync(0, wanted)
    assert calls["contrib"] == 8
    calls["contrib"] = 0
    wanted["L3"] = 2
    work = cache.sync(0, wanted)
    assert work == {"subtracted": 1, "added": 1, "rebased": 0}
    assert calls["contrib"] == 2  # old configuration reshaded and subtracted, new added
    np.testing.assert_allclose(cache.colors(0), _fresh(table, emission, wanted), rtol=1e-5)
    del wanted["L5"]  # unfreezing a light subtracts it
    cache.sync(0, wanted)
    np.testing.assert_allclose(cache.colors(0), _fresh(table, emission, wanted), rtol=1e-5)


def test_100000_random_edits_drift_less_than_1e_5() -> None:
    rng, table, emission, cache, _ = _setup(seed=42)
    wanted = {f"L{i}": 0 for i in range(8)}
    cache.sync(0, wanted)
    worst = 0.0
    names = list(wanted)
    for step in range(100_000):
        name = names[rng.integers(len(names))]
        wanted[name] = int(rng.integers(5))
        cache.sync(0, wanted)
        if step % 5000 == 4999 or step == 99_999:
            fresh = _fresh(table, emission, wanted)
            err = float(np.abs(cache.colors(0) - fresh).max() / np.abs(fresh).max())
            worst = max(worst, err)
    print(f"worst relative drift {worst:.3g}, rebases {cache.levels[0].rebases}")
    assert worst <= 1e-5
    assert cache.levels[0].rebases > 0  # re-basing is what keeps the drift bounded
    assert cache.drift_bound(0) <= cache.rebase_threshold
