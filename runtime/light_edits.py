"""A session's light edits checked and applied to a snapshot light (the properties an
edit may set, in Blender's names and units, and the error a bad one raises)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from lightspeed.compiler.scene import AREA_SHAPES, Light

#: Light properties an edit may set, in Blender's names and units.
LIGHT_PROPS = ("color", "energy", "exposure", "location", "rotation", "matrix_world",
               "radius", "spot_size", "spot_blend", "size", "size_y", "shape", "angle",
               "cast_shadow", "use_soft_falloff", "diffuse_factor", "specular_factor",
               "normalize")
#: Properties a light's contribution is linear in (colour x energy x 2^exposure): an edit
#: of only these rescales the unfrozen light's cached unit contribution, no shading.
SCALE_PROPS = ("color", "energy", "exposure")
#: The light's factors: the contribution is ``diffuse_factor * D + specular_factor * S``
#: (``compiler.closures.lower_closure``: diffuse lobes, translucent and sheen included,
#: read the diffuse factor, glossy lobes the specular one), so an edit of only these
#: and SCALE_PROPS recombines cached contributions (:func:`factor_terms`), no shading.
FACTOR_PROPS = ("diffuse_factor", "specular_factor")
#: Properties that move or reshape a light (its shadows must be traced again).
SHAPE_PROPS = ("location", "rotation", "matrix_world", "radius", "size", "size_y", "shape",
               "angle", "use_soft_falloff", "cast_shadow")


class SessionError(ValueError):
    """A bad edit (unknown light, property or value); the message says which."""



def _euler_to_matrix(rx: float, ry: float, rz: float) -> np.ndarray:
    cx, sx, cy, sy, cz, sz = (math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry),
                              math.cos(rz), math.sin(rz))
    rxm = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    rym = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rzm = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rzm @ rym @ rxm  # Blender's XYZ Euler


def _as_vec(value: Any, n: int, what: str) -> tuple[float, ...]:
    v = tuple(float(x) for x in (value if isinstance(value, (list, tuple, np.ndarray))
                                 else str(value).split(",")))
    if len(v) != n or not all(math.isfinite(x) for x in v):
        raise SessionError(f"{what}: expected {n} finite numbers, got {value!r}")
    return v


def _as_float(value: Any, what: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise SessionError(f"{what}: expected a number, got {value!r}") from None
    if not math.isfinite(v):
        raise SessionError(f"{what}: {v} is not finite")
    return v


def apply_light_props(light: Light, props: dict[str, Any]) -> bool:
    """Set Blender light properties on a snapshot light; returns whether it moved/reshaped."""
    moved = False
    for key, value in props.items():
        what = f"light '{light.name}'.{key}"
        if key not in LIGHT_PROPS:
            raise SessionError(f"{what}: unknown light property (known: "
                               f"{', '.join(LIGHT_PROPS)})")
        if key == "color":
            light.color = _as_vec(value, 3, what)
        elif key == "location":
            m = np.array(light.matrix_world, dtype=np.float64)
            m[:3, 3] = _as_vec(value, 3, what)
            light.matrix_world = m
        elif key == "rotation":
            m = np.array(light.matrix_world, dtype=np.float64)
            scale = np.linalg.norm(m[:3, :3], axis=0)
            m[:3, :3] = _euler_to_matrix(*_as_vec(value, 3, what)) * scale
            light.matrix_world = m
        elif key == "matrix_world":
            m = np.asarray(value, dtype=np.float64).reshape(4, 4)
            if not np.all(np.isfinite(m)):
                raise SessionError(f"{what}: not finite")
            light.matrix_world = m
        elif key == "shape":
            if value not in AREA_SHAPES:
                raise SessionError(f"{what}: expected one of {AREA_SHAPES}")
            light.shape = str(value)
        elif key in ("cast_shadow", "use_soft_falloff", "normalize"):
            setattr(light, key, str(value).lower() in ("1", "true", "yes", "on")
                    if isinstance(value, str) else bool(value))
        else:
            v = _as_float(value, what)
            if key in ("energy", "radius", "size", "size_y", "angle", "spot_blend") and v < 0:
                raise SessionError(f"{what}: must not be negative")
            setattr(light, key, v)
        moved |= key in SHAPE_PROPS
    return moved
