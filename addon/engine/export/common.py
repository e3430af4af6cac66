"""Small helpers every export module uses: matrices, ``foreach_get``, unique names."""

from __future__ import annotations

from typing import Any

import numpy as np


def matrix(m: Any) -> np.ndarray:
    """A mathutils.Matrix as a (4, 4) float64 array (rows as in Blender)."""
    return np.array(m, dtype=np.float64).reshape(4, 4)


def get(collection: Any, prop: str, count: int, dtype: Any) -> np.ndarray:
    """``collection.foreach_get(prop)`` into a new flat numpy buffer."""
    buf = np.empty(count, dtype=dtype)
    if count:
        collection.foreach_get(prop, buf)
    return buf


def unique(name: str, used: set[str]) -> str:
    """``name``, or ``name~2``, ``name~3``... the first not in ``used`` (added to it)."""
    if name not in used:
        used.add(name)
        return name
    k = 2
    while f"{name}~{k}" in used:
        k += 1
    used.add(f"{name}~{k}")
    return f"{name}~{k}"


def one_line(exc: BaseException | str) -> str:
    """An exception's message on one line."""
    return " ".join(str(exc).split())
