"""Error metrics (DESIGN.md section 4) on known images."""

from __future__ import annotations

import numpy as np
import pytest

from lightspeed.compiler.metrics import compare_images, error_8bit_pct, srgb_encode


def test_identical_images_have_zero_error() -> None:
    a = np.random.default_rng(1).random((5, 7, 4)).astype(np.float32)
    m = compare_images(a, a)
    assert m["rmse"] == 0 and m["max_abs"] == 0 and m["mean_8bit_pct"] == 0
    assert m["finite"]


def test_srgb_transfer_known_values() -> None:
    assert srgb_encode(np.array([0.0, 1.0, 2.0]))[1:].tolist() == pytest.approx([1.0, 1.0])
    assert float(srgb_encode(np.array(0.5))) == pytest.approx(0.7353569, abs=1e-6)


def test_8bit_error_in_percent() -> None:
    a = np.zeros((1, 1, 3))
    b = np.ones((1, 1, 3))
    assert float(error_8bit_pct(a, b)[0, 0]) == pytest.approx(100.0)


def test_nan_is_reported_not_hidden() -> None:
    a = np.zeros((2, 2, 3))
    b = a.copy()
    a[0, 0, 0] = np.nan
    m = compare_images(a, b)
    assert not m["finite"] and m["max_abs"] == np.inf
