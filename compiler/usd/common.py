"""What the USD writer, the native reader and the foreign importer share: the format's
constants (root prim, attribute namespace, file extensions, Blender's light and camera unit
conversions) and small value conversions.  Package-internal (see :mod:`..usd`)."""

from __future__ import annotations

from typing import Any

import numpy as np
from pxr import Gf

from ..scene import SnapshotError

USD_FORMAT_VERSION = 1
ROOT = "/root"
NS = "lightspeed"
EXTENSIONS = (".usd", ".usda", ".usdc")

# Blender's USD exporter writes sun strength / 4 and half the sun angle (see the package
# docstring, lightspeed.compiler.usd).
SUN_INTENSITY_SCALE = 4.0
SUN_ANGLE_SCALE = 2.0
# USD camera lengths are in tenths of a scene unit: at 1 m per unit, 1 USD unit = 100 mm.
MM_PER_TENTH_METRE = 100.0


def to_gf(m: np.ndarray) -> Gf.Matrix4d:
    """A snapshot matrix (4x4 numpy) as a Gf matrix."""
    # Snapshot matrices map column vectors; Gf matrices map row vectors: transpose.
    return Gf.Matrix4d(*np.asarray(m, dtype=np.float64).T.reshape(-1).tolist())


def from_gf(m: Gf.Matrix4d) -> np.ndarray:
    """A Gf matrix as a snapshot matrix (the inverse of :func:`to_gf`)."""
    return np.array(m, dtype=np.float64).T


def as_float(v: Any, fallback: float) -> float:
    """``float(v)``, or ``fallback`` when ``v`` is not a number."""
    try:
        x = float(v)
    except (TypeError, ValueError):
        return fallback
    return x


def as_rgb(v: Any, fallback: tuple[float, float, float]) -> tuple[float, float, float]:
    """The first three components of ``v`` as floats (padded from ``fallback``), or
    ``fallback`` when ``v`` is not a sequence of numbers."""
    try:
        t = tuple(float(x) for x in v)
    except (TypeError, ValueError):
        return fallback
    return (t + fallback)[:3] if len(t) < 3 else t[:3]


def check_geometry(where: str, points: np.ndarray, indices: np.ndarray) -> None:
    """Raise :class:`SnapshotError` naming prim ``where`` for non-finite points or face
    vertex indices outside the points."""
    if points.size and not np.all(np.isfinite(points)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(points.reshape(len(points), -1)), axis=1))[0])
        raise SnapshotError(f"USD prim <{where}>: points contain NaN or Inf (point {bad})")
    if indices.size:
        lo, hi = int(indices.min()), int(indices.max())
        if lo < 0 or hi >= len(points):
            bad = lo if lo < 0 else hi
            raise SnapshotError(
                f"USD prim <{where}>: face vertex index {bad} out of range (the mesh has "
                f"{len(points)} points)")


def unique_key(name: str, used: set[str] | dict[str, Any]) -> str:
    """Blender-style unique name: Name, Name.001, Name.002 ..."""
    name = name or "Unnamed"
    n, i = name, 1
    while n in used:
        n, i = f"{name}.{i:03d}", i + 1
    return n
