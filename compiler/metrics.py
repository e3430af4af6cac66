"""Error metrics between two scene-linear images (DESIGN.md section 4), and heat maps.

``rmse`` and ``max_abs`` are on the scene-linear RGB values.  ``mean_8bit_pct`` and
``p99_8bit_pct`` clamp to [0, 1], apply the sRGB transfer function, and give the per-pixel
error (max over RGB) in percent of the maximum 8-bit value, as the paper's heat maps do.
"""

from __future__ import annotations

import numpy as np


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """The sRGB transfer function on values clamped to [0, 1]."""
    x = np.clip(np.nan_to_num(linear, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def _rgb(img: np.ndarray) -> np.ndarray:
    a = np.asarray(img, dtype=np.float64)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.shape[2] == 1:
        a = np.repeat(a, 3, axis=2)
    return a[:, :, :3]


def error_8bit_pct(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-pixel display error (max over RGB) in percent of the maximum 8-bit value."""
    ea = np.round(srgb_encode(_rgb(a)) * 255.0)
    eb = np.round(srgb_encode(_rgb(b)) * 255.0)
    return np.abs(ea - eb).max(axis=2) / 255.0 * 100.0


def compare_images(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    """The DESIGN.md metrics of image ``a`` against reference ``b`` (same shape)."""
    ra, rb = _rgb(a), _rgb(b)
    if ra.shape != rb.shape:
        raise ValueError(f"images differ in size: {ra.shape[1]}x{ra.shape[0]} vs "
                         f"{rb.shape[1]}x{rb.shape[0]}")
    finite = bool(np.all(np.isfinite(ra)) and np.all(np.isfinite(rb)))
    d = np.nan_to_num(ra - rb, nan=np.inf)
    e8 = error_8bit_pct(ra, rb)
    ref_max = float(np.nanmax(np.abs(rb))) if rb.size else 0.0
    max_abs = float(np.max(np.abs(d))) if d.size else 0.0
    return {
        "rmse": float(np.sqrt(np.mean(d * d))) if d.size else 0.0,
        "max_abs": max_abs,
        "max_rel": max_abs / ref_max if ref_max > 0 else (0.0 if max_abs == 0 else np.inf),
        "reference_max": ref_max,
        "mean_8bit_pct": float(e8.mean()) if e8.size else 0.0,
        "p99_8bit_pct": float(np.percentile(e8, 99)) if e8.size else 0.0,
        "finite": finite,
    }


def heatmap(a: np.ndarray, b: np.ndarray, scale_pct: float = 10.0) -> np.ndarray:
    """An RGB heat map of the 8-bit error: black 0, through blue and red, white >= scale."""
    t = np.clip(error_8bit_pct(a, b) / scale_pct, 0.0, 1.0)
    # A small piecewise-linear ramp: black -> blue -> magenta -> red -> yellow -> white.
    stops = np.array([0.0, 0.2, 0.4, 0.6, 0.8, 1.0])
    cols = np.array([[0, 0, 0], [0, 0, 1], [1, 0, 1], [1, 0, 0], [1, 1, 0], [1, 1, 1]],
                    dtype=np.float64)
    out = np.stack([np.interp(t, stops, cols[:, k]) for k in range(3)], axis=2)
    return out.astype(np.float32)
