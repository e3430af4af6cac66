"""Cache compression finds constants and duplicates exactly."""

from __future__ import annotations

import numpy as np

from lightspeed.compiler.bake.compress import compress_channels


def test_constants_and_duplicates() -> None:
    rng = np.random.default_rng(0)
    n = rng.normal(size=(50, 3)).astype(np.float32)
    values = {
        "N": n,
        "N_again": n.copy(),
        "base": np.tile(np.float32([0.8, 0.1, 0.1]), (50, 1)),
        "rough": np.full(50, 0.25, np.float32),
        "uv": rng.random((50, 2)).astype(np.float32),
        "almost": np.r_[np.full(49, 0.25, np.float32), np.float32(0.2500001)],
    }
    c = compress_channels(values)
    assert c.constants == {"base": [0.800000011920929, 0.10000000149011612,
                                    0.10000000149011612], "rough": 0.25}
    assert c.aliases == {"N_again": "N"}
    assert c.kept == ["N", "uv", "almost"]  # a one-ulp difference is not a constant
    assert c.report() == {"dynamic": 13, "varying": 9, "unique": 6}


def test_empty_material_is_all_constant() -> None:
    c = compress_channels({"x": np.zeros((0, 3), np.float32)})
    assert c.constants == {"x": [0.0, 0.0, 0.0]} and c.kept == []
