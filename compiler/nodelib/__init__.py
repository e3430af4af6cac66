"""The node library: Cycles' node functions as IR library ops, in numpy and GLSL.

Each :class:`LibFunc` is one IR library op.  The numpy implementation is the executable
definition (it must match Cycles: the tests render the same node with Cycles); the GLSL
source is its twin for the GPU backend and must agree with numpy (rtol 1e-4).

Calling convention shared by both backends:

* Types are the IR type names: ``float``, ``int``, ``bool``, ``vec2``, ``vec3``,
  ``vec4``, ``color`` (RGB, a vec3 in both backends).
* numpy: ``numpy(*args)`` receives one array per parameter, broadcastable against each
  other: shape ``(N,)`` for scalars and ``(N, k)`` for vectors, or the same with ``N=1``
  for constants.  It returns a tuple with one array per output, shapes ``(N,)`` /
  ``(N, k)``.  Settings that change code paths (dimensions, blend mode, ...) are plain
  ``int`` parameters whose value is a constant; implementations may require that.
* GLSL: ``glsl`` defines ``void <name>(in T0 a0, ..., out U0 r0, ...)`` using only GLSL
  4.30 core; ``glsl_deps`` names other LibFuncs whose source must come first.
* ``gpu=False`` marks a cache-required op: the analysis forces it static.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np


@dataclass(frozen=True)
class LibFunc:
    """One library op of the IR with its numpy definition and GLSL twin."""

    name: str
    params: tuple[tuple[str, str], ...]  # (parameter name, IR type)
    outputs: tuple[tuple[str, str], ...]  # (output name, IR type)
    numpy: Callable[..., tuple[np.ndarray, ...]]
    glsl: str
    glsl_deps: tuple[str, ...] = ()
    gpu: bool = True
    doc: str = ""
    # Added for the node library: the values each int setting parameter accepts (the
    # frontend maps Blender's enum identifiers to them; tests iterate them), and the
    # typical range of float parameters (tests draw random inputs from it; default
    # [-10, 10]).  Both are documentation as well as test data.
    settings: tuple[tuple[str, tuple[int, ...]], ...] = ()
    ranges: tuple[tuple[str, float, float], ...] = ()


LIBRARY: dict[str, LibFunc] = {}


def register(func: LibFunc) -> LibFunc:
    """Add a LibFunc to the library (names are unique)."""
    if func.name in LIBRARY and LIBRARY[func.name] is not func:
        raise ValueError(f"library op '{func.name}' registered twice")
    LIBRARY[func.name] = func
    return func


def glsl_source(names: list[str] | tuple[str, ...]) -> str:
    """GLSL source for the named LibFuncs and their dependencies, dependencies first."""
    done: list[str] = []

    def visit(n: str) -> None:
        if n in done:
            return
        for d in LIBRARY[n].glsl_deps:
            visit(d)
        done.append(n)

    for n in names:
        visit(n)
    return "\n".join(LIBRARY[n].glsl for n in done)


def load_all() -> dict[str, LibFunc]:
    """Import every library module so that all LibFuncs are registered."""
    import importlib
    import pkgutil

    for info in pkgutil.iter_modules(__path__):
        if not info.name.startswith("_"):
            importlib.import_module(f"{__name__}.{info.name}")
    return LIBRARY


__all__ = ["LibFunc", "LIBRARY", "register", "glsl_source", "load_all"]
