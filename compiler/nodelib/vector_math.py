"""Vector Math node (Cycles' svm_vector_math).

LibFunc
-------
``vector_math(a, b, c, scale, op) -> (vector, value)``
    ShaderNodeVectorMath.  ``a, b, c`` are the three "Vector" inputs in socket order,
    ``scale`` the "Scale" input (also the IOR of REFRACT), ``op`` is
    ``VECTOR_MATH_OPS[node.operation]``.  Operations with a float result (DOT_PRODUCT,
    DISTANCE, LENGTH) write ``value`` and a zero ``vector``; the others write ``vector``
    and ``value = 0``.

Conventions: DIVIDE and SNAP use safe division per component, NORMALIZE is safe
(zero stays zero), REFLECT and REFRACT normalise the normal ``b`` first (safely),
PROJECT onto a zero vector is zero, FACEFORWARD returns ``a`` if dot(c, b) < 0 else -a,
POWER is the component-wise safe pow of the Math node.
"""

from __future__ import annotations

import numpy as np

from . import LibFunc, register
from ._util import (F32, batch_size, const_int, cross3, dot3, errstate, f32, len3, out_scal,
                    out_vec, safe_divide, safe_normalize, scal, vec)
from .math import compatible_signf, safe_modulo, safe_powf, wrapf

VECTOR_MATH_OPS: dict[str, int] = {name: i for i, name in enumerate([
    "ADD", "SUBTRACT", "MULTIPLY", "DIVIDE", "MULTIPLY_ADD", "CROSS_PRODUCT", "PROJECT",
    "REFLECT", "REFRACT", "FACEFORWARD", "DOT_PRODUCT", "DISTANCE", "LENGTH", "SCALE",
    "NORMALIZE", "ABSOLUTE", "POWER", "SIGN", "MINIMUM", "MAXIMUM", "FLOOR", "CEIL",
    "FRACTION", "MODULO", "WRAP", "SNAP", "SINE", "COSINE", "TANGENT"])}
_VALUE_OPS = {"DOT_PRODUCT", "DISTANCE", "LENGTH"}


def _project(a, b):
    l2 = dot3(b, b)
    with errstate():
        r = (dot3(a, b) / np.where(l2 != 0, l2, F32(1)))[:, None] * b
    return np.where((l2 != 0)[:, None], r, F32(0))


def reflect(incident: np.ndarray, unit_normal: np.ndarray) -> np.ndarray:
    """incident - 2 * unit_normal * dot(incident, unit_normal)."""
    return incident - F32(2) * unit_normal * dot3(incident, unit_normal)[:, None]


def refract(incident: np.ndarray, normal: np.ndarray, eta: np.ndarray) -> np.ndarray:
    """GLSL-style refract; zero on total internal reflection."""
    d = dot3(normal, incident)
    k = F32(1) - eta * eta * (F32(1) - d * d)
    with errstate():
        r = eta[:, None] * incident - (eta * d + np.sqrt(np.fmax(k, F32(0))))[:, None] * normal
    return np.where((k < 0)[:, None], F32(0), r)


def _vmath(op: str, a, b, c, s):
    """(vector, value) for one operation name."""
    z = np.zeros(1, np.float32)
    if op == "ADD":
        return a + b, z
    if op == "SUBTRACT":
        return a - b, z
    if op == "MULTIPLY":
        return a * b, z
    if op == "DIVIDE":
        return safe_divide(a, b), z
    if op == "MULTIPLY_ADD":
        return a * b + c, z
    if op == "CROSS_PRODUCT":
        return cross3(a, b), z
    if op == "PROJECT":
        return _project(a, b), z
    if op == "REFLECT":
        return reflect(a, safe_normalize(b)), z
    if op == "REFRACT":
        return refract(a, safe_normalize(b), np.broadcast_to(s, a.shape[:1])), z
    if op == "FACEFORWARD":
        return np.where((dot3(c, b) < 0)[:, None], a, -a), z
    if op == "DOT_PRODUCT":
        return np.zeros((1, 3), np.float32), dot3(a, b)
    if op == "DISTANCE":
        return np.zeros((1, 3), np.float32), len3(a - b)
    if op == "LENGTH":
        return np.zeros((1, 3), np.float32), len3(a)
    if op == "SCALE":
        return a * s[:, None], z
    if op == "NORMALIZE":
        return safe_normalize(a), z
    if op == "ABSOLUTE":
        return np.abs(a), z
    if op == "POWER":
        return safe_powf(a, b), z
    if op == "SIGN":
        return compatible_signf(a), z
    if op == "MINIMUM":
        return np.fmin(a, b), z
    if op == "MAXIMUM":
        return np.fmax(a, b), z
    if op == "FLOOR":
        return np.floor(a), z
    if op == "CEIL":
        return np.ceil(a), z
    if op == "FRACTION":
        return a - np.floor(a), z
    if op == "MODULO":
        return safe_modulo(a, b), z
    if op == "WRAP":
        return wrapf(a, b, c), z
    if op == "SNAP":
        return np.floor(safe_divide(a, b)) * b, z
    if op == "SINE":
        return np.sin(a), z
    if op == "COSINE":
        return np.cos(a), z
    if op == "TANGENT":
        return np.tan(a), z
    raise ValueError(f"unknown vector math operation {op}")


_NAMES = {v: k for k, v in VECTOR_MATH_OPS.items()}


def vector_math_np(a, b, c, scale, op):
    """numpy definition of the ``vector_math`` LibFunc."""
    a, b, c, s = vec(a), vec(b), vec(c), scal(scale)
    n = batch_size(a, b, c, s)
    a, b, c = (np.broadcast_to(x, (n, 3)) for x in (a, b, c))
    s = np.broadcast_to(s, (n,))
    with errstate():
        v, val = _vmath(_NAMES[const_int(op, "op")], a, b, c, s)
    return out_vec(f32(v), n), out_scal(f32(val), n)


_CASES = {
    "ADD": "vector = a + b;",
    "SUBTRACT": "vector = a - b;",
    "MULTIPLY": "vector = a * b;",
    "DIVIDE": "vector = ls_safe_divide(a, b);",
    "MULTIPLY_ADD": "vector = a * b + c;",
    "CROSS_PRODUCT": "vector = cross(a, b);",
    "PROJECT": "{ float l2 = ls_dot(b, b);"
               " vector = (l2 != 0.0) ? (ls_dot(a, b) / l2) * b : vec3(0.0); }",
    "REFLECT": "{ vec3 nb = ls_safe_normalize(b); vector = a - 2.0 * nb * ls_dot(a, nb); }",
    "REFRACT": "{ vec3 nb = ls_safe_normalize(b); float d = ls_dot(nb, a);"
               " float k = 1.0 - scale * scale * (1.0 - d * d);"
               " vector = (k < 0.0) ? vec3(0.0) : scale * a - (scale * d + sqrt(k)) * nb; }",
    "FACEFORWARD": "vector = (ls_dot(c, b) < 0.0) ? a : -a;",
    "DOT_PRODUCT": "value = ls_dot(a, b);",
    "DISTANCE": "value = ls_len(a - b);",
    "LENGTH": "value = ls_len(a);",
    "SCALE": "vector = a * scale;",
    "NORMALIZE": "vector = ls_safe_normalize(a);",
    "ABSOLUTE": "vector = abs(a);",
    "POWER": "vector = vec3(ls_safe_powf(a.x, b.x), ls_safe_powf(a.y, b.y),"
             " ls_safe_powf(a.z, b.z));",
    "SIGN": "vector = vec3(ls_compatible_signf(a.x), ls_compatible_signf(a.y),"
            " ls_compatible_signf(a.z));",
    "MINIMUM": "vector = min(a, b);",
    "MAXIMUM": "vector = max(a, b);",
    "FLOOR": "vector = floor(a);",
    "CEIL": "vector = ceil(a);",
    "FRACTION": "vector = a - floor(a);",
    "MODULO": "vector = vec3(ls_safe_modulo(a.x, b.x), ls_safe_modulo(a.y, b.y),"
              " ls_safe_modulo(a.z, b.z));",
    "WRAP": "vector = vec3(ls_wrapf(a.x, b.x, c.x), ls_wrapf(a.y, b.y, c.y),"
            " ls_wrapf(a.z, b.z, c.z));",
    "SNAP": "vector = floor(ls_safe_divide(a, b)) * b;",
    "SINE": "vector = sin(a);",
    "COSINE": "vector = cos(a);",
    "TANGENT": "vector = tan(a);",
}

register(LibFunc(
    name="vector_math",
    params=(("a", "vec3"), ("b", "vec3"), ("c", "vec3"), ("scale", "float"), ("op", "int")),
    outputs=(("vector", "vec3"), ("value", "float")),
    numpy=vector_math_np,
    glsl="""
void vector_math(in vec3 a, in vec3 b, in vec3 c, in float scale, in int op,
                 out vec3 vector, out float value) {
  vector = vec3(0.0);
  value = 0.0;
  switch (op) {
""" + "".join(f"    case {VECTOR_MATH_OPS[k]}: {v} break;\n" for k, v in _CASES.items()) + """
  }
}
""",
    glsl_deps=("math",),
    doc="ShaderNodeVectorMath: op = VECTOR_MATH_OPS[node.operation]; scale = 'Scale' input.",
    settings=(("op", tuple(VECTOR_MATH_OPS.values())),),
))

__all__ = ["VECTOR_MATH_OPS", "reflect", "refract"]
