"""Mapping, Separate XYZ and Combine XYZ nodes (Cycles' svm_mapping).

LibFuncs
--------
``mapping(vector, location, rotation, scale, vector_type) -> (vector)``
    ShaderNodeMapping; inputs in socket order; ``vector_type = MAPPING_TYPES[node.vector_type]``
    (POINT, TEXTURE, VECTOR, NORMAL).  Rotation is Euler XYZ in radians (Cycles'
    euler_to_transform: R = Rz * Ry * Rx).  POINT: R (v * s) + loc; TEXTURE:
    R^T (v - loc) / s (safe division); VECTOR: R (v * s); NORMAL: normalize(R (v / s)).
``separate_xyz(vector) -> (x, y, z)`` / ``combine_xyz(x, y, z) -> (vector)``
    ShaderNodeSeparateXYZ / ShaderNodeCombineXYZ.
"""

from __future__ import annotations

import numpy as np

from . import LibFunc, register
from ._util import (batch_size, const_int, dot3, errstate, out_scal, out_vec, safe_divide,
                    safe_normalize, scal, stack3, vec)

MAPPING_TYPES: dict[str, int] = {"POINT": 0, "TEXTURE": 1, "VECTOR": 2, "NORMAL": 3}


def euler_to_rows(rot: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows of Cycles' euler_to_transform(rot) as three (N, 3) arrays."""
    with errstate():
        cx, cy, cz = np.cos(rot[:, 0]), np.cos(rot[:, 1]), np.cos(rot[:, 2])
        sx, sy, sz = np.sin(rot[:, 0]), np.sin(rot[:, 1]), np.sin(rot[:, 2])
    # t.x = (x.x, x.y, x.z) etc. as Cycles fills them.
    rx = stack3(cy * cz, sy * sx * cz - cx * sz, sy * cx * cz + sx * sz)
    ry = stack3(cy * sz, sy * sx * sz + cx * cz, sy * cx * sz - sx * cz)
    rz = stack3(-sy, cy * sx, cy * cx)
    return rx, ry, rz


def _apply(rows, v):
    rx, ry, rz = rows
    return stack3(dot3(rx, v), dot3(ry, v), dot3(rz, v))


def _apply_t(rows, v):
    rx, ry, rz = rows
    return stack3(rx[:, 0] * v[:, 0] + ry[:, 0] * v[:, 1] + rz[:, 0] * v[:, 2],
                  rx[:, 1] * v[:, 0] + ry[:, 1] * v[:, 1] + rz[:, 1] * v[:, 2],
                  rx[:, 2] * v[:, 0] + ry[:, 2] * v[:, 1] + rz[:, 2] * v[:, 2])


def mapping_np(vector, location, rotation, scale, vector_type):
    """numpy definition of ``mapping``."""
    v, loc, rot, s = vec(vector), vec(location), vec(rotation), vec(scale)
    n = batch_size(v, loc, rot, s)
    v, loc, rot, s = (np.broadcast_to(x, (n, 3)) for x in (v, loc, rot, s))
    rows = euler_to_rows(rot)
    t = const_int(vector_type, "vector_type")
    with errstate():
        if t == MAPPING_TYPES["POINT"]:
            r = _apply(rows, v * s) + loc
        elif t == MAPPING_TYPES["TEXTURE"]:
            r = safe_divide(_apply_t(rows, v - loc), s)
        elif t == MAPPING_TYPES["VECTOR"]:
            r = _apply(rows, v * s)
        else:
            r = safe_normalize(_apply(rows, safe_divide(v, s)))
    return (out_vec(r, n),)


register(LibFunc(
    name="mapping",
    params=(("vector", "vec3"), ("location", "vec3"), ("rotation", "vec3"), ("scale", "vec3"),
            ("vector_type", "int")),
    outputs=(("vector", "vec3"),),
    numpy=mapping_np,
    glsl="""
mat3 ls_euler_rows(vec3 e) {
  float cx = cos(e.x), cy = cos(e.y), cz = cos(e.z);
  float sx = sin(e.x), sy = sin(e.y), sz = sin(e.z);
  /* Columns of this mat3 are Cycles' rows t.x, t.y, t.z. */
  return mat3(vec3(cy * cz, sy * sx * cz - cx * sz, sy * cx * cz + sx * sz),
              vec3(cy * sz, sy * sx * sz + cx * cz, sy * cx * sz - sx * cz),
              vec3(-sy, cy * sx, cy * cx));
}
vec3 ls_rows_apply(mat3 m, vec3 v) {
  return vec3(ls_dot(m[0], v), ls_dot(m[1], v), ls_dot(m[2], v));
}
void mapping(in vec3 vector, in vec3 location, in vec3 rotation, in vec3 scale,
             in int vector_type, out vec3 result) {
  mat3 m = ls_euler_rows(rotation);
  if (vector_type == 0) result = ls_rows_apply(m, vector * scale) + location;
  else if (vector_type == 1) result = ls_safe_divide(m * (vector - location), scale);
  else if (vector_type == 2) result = ls_rows_apply(m, vector * scale);
  else result = ls_safe_normalize(ls_rows_apply(m, ls_safe_divide(vector, scale)));
}
""",
    glsl_deps=("math",),
    doc="ShaderNodeMapping: vector_type = MAPPING_TYPES[node.vector_type].",
    settings=(("vector_type", (0, 1, 2, 3)),),
    ranges=(("vector", -3.0, 3.0), ("location", -3.0, 3.0), ("rotation", -7.0, 7.0),
            ("scale", -3.0, 3.0)),
))


def separate_xyz_np(vector):
    """numpy definition of ``separate_xyz``."""
    v = vec(vector)
    n = batch_size(v)
    return out_scal(v[:, 0], n), out_scal(v[:, 1], n), out_scal(v[:, 2], n)


def combine_xyz_np(x, y, z):
    """numpy definition of ``combine_xyz``."""
    x, y, z = scal(x), scal(y), scal(z)
    n = batch_size(x, y, z)
    return (out_vec(stack3(np.broadcast_to(x, (n,)), np.broadcast_to(y, (n,)),
                           np.broadcast_to(z, (n,))), n),)


register(LibFunc(
    name="separate_xyz", params=(("vector", "vec3"),),
    outputs=(("x", "float"), ("y", "float"), ("z", "float")), numpy=separate_xyz_np,
    glsl="void separate_xyz(in vec3 v, out float x, out float y, out float z) "
         "{ x = v.x; y = v.y; z = v.z; }\n",
    doc="ShaderNodeSeparateXYZ."))

register(LibFunc(
    name="combine_xyz", params=(("x", "float"), ("y", "float"), ("z", "float")),
    outputs=(("vector", "vec3"),), numpy=combine_xyz_np,
    glsl="void combine_xyz(in float x, in float y, in float z, out vec3 v) "
         "{ v = vec3(x, y, z); }\n",
    doc="ShaderNodeCombineXYZ."))

__all__ = ["MAPPING_TYPES", "euler_to_rows"]
