"""Pixel reconstruction filters as Cycles defines them.

Cycles samples a separable filter: the 1-D function below in x and in y independently.
Its support grows with the filter type: Box covers ``width``, Gaussian ``3 * width`` and
Blackman-Harris ``2 * width`` (so the default 1.5 px Blackman-Harris spans 3 px).  The
hider weights every subpixel sample by ``f(dx) * f(dy)`` for each pixel within the
support and normalises per pixel, which has the same expectation as Cycles' importance
sampling of the same filter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PixelFilter:
    """A separable pixel filter: ``radius`` in pixels and the 1-D weight function."""

    type: str
    width: float

    @property
    def support(self) -> float:
        """Full support in pixels."""
        scale = {"BOX": 1.0, "GAUSSIAN": 3.0, "BLACKMAN_HARRIS": 2.0}[self.type]
        return max(self.width, 1e-6) * scale

    @property
    def radius(self) -> float:
        """Half the support, in pixels."""
        return 0.5 * self.support

    def weight_1d(self, x: np.ndarray) -> np.ndarray:
        """Filter value at offsets ``x`` (pixels) from the pixel centre; 0 outside."""
        x = np.asarray(x, dtype=np.float64)
        s = self.support
        inside = np.abs(x) <= 0.5 * s
        if self.type == "BOX":
            w = np.ones_like(x)
        elif self.type == "GAUSSIAN":
            v = x * 6.0 / s
            w = np.exp(-2.0 * v * v)
        else:
            t = 2.0 * np.pi * (x / s + 0.5)
            w = 0.35875 - 0.48829 * np.cos(t) + 0.14128 * np.cos(2 * t) - 0.01168 * np.cos(3 * t)
        return np.where(inside, w, 0.0)

    def weight(self, dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
        """Separable 2-D weight."""
        return self.weight_1d(dx) * self.weight_1d(dy)


def pixel_filter(filter_type: str, width: float) -> PixelFilter:
    """The filter a scene's render settings name."""
    if filter_type not in ("BOX", "GAUSSIAN", "BLACKMAN_HARRIS"):
        raise ValueError(f"unknown pixel filter '{filter_type}'")
    return PixelFilter(filter_type, float(width))
