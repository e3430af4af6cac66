"""Math, Clamp and Map Range nodes (Cycles' svm_math, svm_clamp, svm_map_range).

LibFuncs
--------
``math(a, b, c, op, use_clamp) -> (value)``
    ShaderNodeMath.  ``a, b, c`` are the node's three "Value" inputs in socket order;
    ``op`` is ``MATH_OPS[node.operation]``; ``use_clamp`` is ``int(node.use_clamp)``
    (Cycles clamps the result to [0, 1] with an extra Clamp node).
``clamp_float(value, min, max, clamp_type) -> (result)``
    ShaderNodeClamp; ``clamp_type`` is ``CLAMP_TYPES[node.clamp_type]`` (MINMAX, RANGE).
``map_range(value, from_min, from_max, to_min, to_max, steps, interpolation, use_clamp)
-> (result)``
    ShaderNodeMapRange with ``data_type == 'FLOAT'``; ``interpolation`` is
    ``MAP_RANGE_TYPES[node.interpolation_type]``; ``use_clamp = int(node.clamp)``.
``map_range_vector(vector, from_min, from_max, to_min, to_max, steps, interpolation,
use_clamp) -> (vector)``
    ShaderNodeMapRange with ``data_type == 'FLOAT_VECTOR'`` (the ``*_FLOAT3`` sockets).

Cycles conventions reproduced: safe division (x/0 = 0), safe pow (negative base with a
non-integer exponent = 0), safe log (non-positive argument or base = 0), inverse sqrt of
a non-positive number = 0, arcsin/arccos clamp their argument, truncated MODULO uses
fmod, FLOORED_MODULO uses a - floor(a/b)*b, WRAP(a, max=b, min=c), COMPARE uses the
tolerance max(c, FLT_EPSILON).
"""

from __future__ import annotations

import numpy as np

from . import LibFunc, register
from ._util import (F32, FLT_EPSILON, GLSL_COMMON, batch_size, const_int, errstate, f32,
                    glsl_float, out_scal, out_vec, safe_divide, saturate, scal, smoothstep,
                    vec)

# Blender's ShaderNodeMath.operation identifiers, in Blender's enum order.
MATH_OPS: dict[str, int] = {name: i for i, name in enumerate([
    "ADD", "SUBTRACT", "MULTIPLY", "DIVIDE", "MULTIPLY_ADD", "POWER", "LOGARITHM", "SQRT",
    "INVERSE_SQRT", "ABSOLUTE", "EXPONENT", "MINIMUM", "MAXIMUM", "LESS_THAN",
    "GREATER_THAN", "SIGN", "COMPARE", "SMOOTH_MIN", "SMOOTH_MAX", "ROUND", "FLOOR", "CEIL",
    "TRUNC", "FRACT", "MODULO", "FLOORED_MODULO", "WRAP", "SNAP", "PINGPONG", "SINE",
    "COSINE", "TANGENT", "ARCSINE", "ARCCOSINE", "ARCTANGENT", "ARCTAN2", "SINH", "COSH",
    "TANH", "RADIANS", "DEGREES"])}
CLAMP_TYPES: dict[str, int] = {"MINMAX": 0, "RANGE": 1}
MAP_RANGE_TYPES: dict[str, int] = {"LINEAR": 0, "STEPPED": 1, "SMOOTHSTEP": 2,
                                   "SMOOTHERSTEP": 3}

_DEG2RAD = F32(np.float32(np.pi) / F32(180))
_RAD2DEG = F32(F32(180) / np.float32(np.pi))


# ---------------------------------------------------------------------------- numpy helpers
def safe_powf(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cycles' safe_powf: 0 for a negative base with a non-integer exponent, else powf."""
    a, b = f32(a), f32(b)
    with errstate():
        # float_to_int(b) truncates; out of int range x86 yields INT_MIN.
        bi = np.where(np.abs(b) < F32(2147483648.0), np.trunc(b), F32(-2147483648.0))
        r = np.power(a, b)
    # Cycles' compatible_powf: x^0 = 1 (0^0 too), 0^y = 0 for every other y.
    r = np.where(b == 0, F32(1), np.where(a == 0, F32(0), r))
    return np.where((a < 0) & (b != bi), F32(0), r).astype(np.float32)


def safe_logf(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cycles' safe_logf: log(a)/log(b), 0 for non-positive a or b (or log(b) == 0)."""
    a, b = f32(a), f32(b)
    ok = (a > 0) & (b > 0)
    with errstate():
        la = np.log(np.where(ok, a, F32(1)))
        lb = np.log(np.where(ok, b, F32(1)))
    return np.where(ok, safe_divide(la, lb), F32(0)).astype(np.float32)


def safe_modulo(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cycles' safe_modulo: fmodf(a, b), 0 where b == 0."""
    a, b = f32(a), f32(b)
    with errstate():
        r = np.fmod(a, np.where(b != 0, b, F32(1)))
    return np.where(b != 0, r, F32(0)).astype(np.float32)


def wrapf(value: np.ndarray, vmax: np.ndarray, vmin: np.ndarray) -> np.ndarray:
    """Cycles' wrapf(value, max, min)."""
    value, vmax, vmin = f32(value), f32(vmax), f32(vmin)
    rng = vmax - vmin
    with errstate():
        r = value - rng * np.floor((value - vmin) / np.where(rng != 0, rng, F32(1)))
    return np.where(rng != 0, r, vmin).astype(np.float32)


def compatible_signf(a: np.ndarray) -> np.ndarray:
    """Sign with sign(0) = 0."""
    a = f32(a)
    return np.where(a == 0, F32(0), np.where(a < 0, F32(-1), F32(1))).astype(np.float32)


def _smoothminf(a: np.ndarray, b: np.ndarray, k: np.ndarray) -> np.ndarray:
    with errstate():
        h = np.fmax(k - np.abs(a - b), F32(0)) / np.where(k != 0, k, F32(1))
        r = np.fmin(a, b) - h * h * h * k * F32(1.0 / 6.0)
    return np.where(k != 0, r, np.fmin(a, b))


def _pingpong(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    with errstate():
        q = (a - b) / np.where(b != 0, b * F32(2), F32(1))
        r = np.abs((q - np.floor(q)) * b * F32(2) - b)
    return np.where(b != 0, r, F32(0))


def _trunc(a: np.ndarray) -> np.ndarray:
    return np.where(a >= 0, np.floor(a), np.ceil(a))


def _atan2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # Cycles ignores the sign of a zero b (measured): atan2(0, -0) = 0, not pi.
    return np.arctan2(a, b + F32(0))


_MATH_NP = {
    "ADD": lambda a, b, c: a + b,
    "SUBTRACT": lambda a, b, c: a - b,
    "MULTIPLY": lambda a, b, c: a * b,
    "DIVIDE": lambda a, b, c: safe_divide(a, b),
    "MULTIPLY_ADD": lambda a, b, c: a * b + c,
    "POWER": lambda a, b, c: safe_powf(a, b),
    "LOGARITHM": lambda a, b, c: safe_logf(a, b),
    "SQRT": lambda a, b, c: np.sqrt(np.fmax(a, F32(0))),
    "INVERSE_SQRT": lambda a, b, c: np.where(a > 0, F32(1) / np.sqrt(np.where(a > 0, a, F32(1))),
                                             F32(0)),
    "ABSOLUTE": lambda a, b, c: np.abs(a),
    "EXPONENT": lambda a, b, c: np.exp(a),
    "MINIMUM": lambda a, b, c: np.fmin(a, b),
    "MAXIMUM": lambda a, b, c: np.fmax(a, b),
    "LESS_THAN": lambda a, b, c: (a < b).astype(np.float32),
    "GREATER_THAN": lambda a, b, c: (a > b).astype(np.float32),
    "SIGN": lambda a, b, c: compatible_signf(a),
    "COMPARE": lambda a, b, c: ((a == b) | (np.abs(a - b) <= np.fmax(c, F32(FLT_EPSILON))))
    .astype(np.float32),
    "SMOOTH_MIN": lambda a, b, c: _smoothminf(a, b, c),
    "SMOOTH_MAX": lambda a, b, c: -_smoothminf(-a, -b, c),
    "ROUND": lambda a, b, c: np.floor(a + F32(0.5)),
    "FLOOR": lambda a, b, c: np.floor(a),
    "CEIL": lambda a, b, c: np.ceil(a),
    "TRUNC": lambda a, b, c: _trunc(a),
    "FRACT": lambda a, b, c: a - np.floor(a),
    "MODULO": lambda a, b, c: safe_modulo(a, b),
    "FLOORED_MODULO": lambda a, b, c: np.where(
        b != 0, a - np.floor(a / np.where(b != 0, b, F32(1))) * b, F32(0)),
    "WRAP": lambda a, b, c: wrapf(a, b, c),
    "SNAP": lambda a, b, c: np.floor(safe_divide(a, b)) * b,
    "PINGPONG": lambda a, b, c: _pingpong(a, b),
    "SINE": lambda a, b, c: np.sin(a),
    "COSINE": lambda a, b, c: np.cos(a),
    "TANGENT": lambda a, b, c: np.tan(a),
    "ARCSINE": lambda a, b, c: np.arcsin(np.clip(a, F32(-1), F32(1))),
    "ARCCOSINE": lambda a, b, c: np.arccos(np.clip(a, F32(-1), F32(1))),
    "ARCTANGENT": lambda a, b, c: np.arctan(a),
    "ARCTAN2": lambda a, b, c: _atan2(a, b),
    "SINH": lambda a, b, c: np.sinh(a),
    "COSH": lambda a, b, c: np.cosh(a),
    "TANH": lambda a, b, c: np.tanh(a),
    "RADIANS": lambda a, b, c: a * _DEG2RAD,
    "DEGREES": lambda a, b, c: a * _RAD2DEG,
}
_MATH_BY_CODE = {MATH_OPS[k]: f for k, f in _MATH_NP.items()}


def math_op(op: int, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """One Math node operation (by code) on float32 arrays."""
    with errstate():
        return f32(_MATH_BY_CODE[op](f32(a), f32(b), f32(c)))


def math_np(a, b, c, op, use_clamp):
    """numpy definition of the ``math`` LibFunc."""
    a, b, c = scal(a), scal(b), scal(c)
    n = batch_size(a, b, c)
    r = math_op(const_int(op, "op"), a, b, c)
    if const_int(use_clamp, "use_clamp"):
        r = saturate(r)
    return (out_scal(r, n),)


_GLSL_MATH_CASES = {
    "ADD": "a + b",
    "SUBTRACT": "a - b",
    "MULTIPLY": "a * b",
    "DIVIDE": "ls_safe_divide(a, b)",
    "MULTIPLY_ADD": "a * b + c",
    "POWER": "ls_safe_powf(a, b)",
    "LOGARITHM": "(a <= 0.0 || b <= 0.0) ? 0.0 : ls_safe_divide(log(a), log(b))",
    "SQRT": "sqrt(max(a, 0.0))",
    "INVERSE_SQRT": "(a > 0.0) ? 1.0 / sqrt(a) : 0.0",
    "ABSOLUTE": "abs(a)",
    "EXPONENT": "exp(a)",
    "MINIMUM": "min(a, b)",
    "MAXIMUM": "max(a, b)",
    "LESS_THAN": "(a < b) ? 1.0 : 0.0",
    "GREATER_THAN": "(a > b) ? 1.0 : 0.0",
    "SIGN": "ls_compatible_signf(a)",
    "COMPARE": "((a == b) || (abs(a - b) <= max(c, LS_FLT_EPSILON))) ? 1.0 : 0.0",
    "SMOOTH_MIN": "ls_smoothminf(a, b, c)",
    "SMOOTH_MAX": "-ls_smoothminf(-a, -b, c)",
    "ROUND": "floor(a + 0.5)",
    "FLOOR": "floor(a)",
    "CEIL": "ceil(a)",
    "TRUNC": "(a >= 0.0) ? floor(a) : ceil(a)",
    "FRACT": "a - floor(a)",
    "MODULO": "ls_safe_modulo(a, b)",
    "FLOORED_MODULO": "(b != 0.0) ? a - floor(a / b) * b : 0.0",
    "WRAP": "ls_wrapf(a, b, c)",
    "SNAP": "floor(ls_safe_divide(a, b)) * b",
    "PINGPONG": "ls_pingpongf(a, b)",
    "SINE": "sin(a)",
    "COSINE": "cos(a)",
    "TANGENT": "tan(a)",
    "ARCSINE": "ls_asin(clamp(a, -1.0, 1.0))",
    "ARCCOSINE": "ls_acos(clamp(a, -1.0, 1.0))",
    "ARCTANGENT": "atan(a)",
    "ARCTAN2": "ls_atan2(a, b)",
    "SINH": "sinh(a)",
    "COSH": "cosh(a)",
    # GLSL's tanh may be (e^x - e^-x) / (e^x + e^-x), NaN once e^x overflows.
    "TANH": "tanh(clamp(a, -30.0, 30.0))",
    "RADIANS": f"a * {glsl_float(_DEG2RAD)}",
    "DEGREES": f"a * {glsl_float(_RAD2DEG)}",
}

_MATH_GLSL = GLSL_COMMON + """
float ls_smoothminf(float a, float b, float k) {
  if (k != 0.0) {
    float h = max(k - abs(a - b), 0.0) / k;
    return min(a, b) - h * h * h * k * (1.0 / 6.0);
  }
  return min(a, b);
}
float ls_pingpongf(float a, float b) {
  if (b == 0.0) return 0.0;
  float q = (a - b) / (b * 2.0);
  return abs((q - floor(q)) * b * 2.0 - b);
}
/* llvmpipe's asin/acos are off by ~3e-4; atan is accurate. */
float ls_asin(float x) { return atan(x, sqrt((1.0 - x) * (1.0 + x))); }
float ls_acos(float x) { return atan(sqrt((1.0 - x) * (1.0 + x)), x); }
float ls_atan2(float y, float x) {
  if (x == 0.0 && y == 0.0) return 0.0;
  return atan(y, x);
}
float ls_math(int op, float a, float b, float c) {
  switch (op) {
""" + "".join(f"    case {MATH_OPS[k]}: return {v};\n" for k, v in _GLSL_MATH_CASES.items()) + """
  }
  return 0.0;
}
void math(in float a, in float b, in float c, in int op, in int use_clamp, out float value) {
  value = ls_math(op, a, b, c);
  if (use_clamp != 0) value = clamp(value, 0.0, 1.0);
}
"""

register(LibFunc(
    name="math",
    params=(("a", "float"), ("b", "float"), ("c", "float"), ("op", "int"),
            ("use_clamp", "int")),
    outputs=(("value", "float"),),
    numpy=math_np,
    glsl=_MATH_GLSL,
    doc="ShaderNodeMath: op = MATH_OPS[node.operation], use_clamp = node.use_clamp.",
    settings=(("op", tuple(MATH_OPS.values())), ("use_clamp", (0, 1))),
))


# ---------------------------------------------------------------------------- Clamp
def clamp_np(value, vmin, vmax, clamp_type):
    """numpy definition of the ``clamp`` LibFunc (svm_node_clamp)."""
    value, vmin, vmax = scal(value), scal(vmin), scal(vmax)
    n = batch_size(value, vmin, vmax)
    if const_int(clamp_type, "clamp_type") == CLAMP_TYPES["RANGE"]:
        lo, hi = np.where(vmin > vmax, vmax, vmin), np.where(vmin > vmax, vmin, vmax)
    else:
        lo, hi = vmin, vmax
    return (out_scal(np.fmin(np.fmax(value, lo), hi), n),)


register(LibFunc(
    name="clamp_float",
    params=(("value", "float"), ("min", "float"), ("max", "float"), ("clamp_type", "int")),
    outputs=(("result", "float"),),
    numpy=clamp_np,
    glsl="""
void clamp_float(in float value, in float vmin, in float vmax, in int clamp_type,
                 out float result) {
  if (clamp_type == 1 && vmin > vmax) result = min(max(value, vmax), vmin);
  else result = min(max(value, vmin), vmax);
}
""",
    glsl_deps=("math",),
    doc="ShaderNodeClamp: clamp_type = CLAMP_TYPES[node.clamp_type].",
    settings=(("clamp_type", (0, 1)),),
))


# ---------------------------------------------------------------------------- Map Range
def _smootherstep(e0, e1, x):
    with errstate():
        t = np.clip(safe_divide(x - e0, e1 - e0), F32(0), F32(1))
        return t * t * t * (t * (t * F32(6) - F32(15)) + F32(10))


def map_range_np(value, from_min, from_max, to_min, to_max, steps, interpolation, use_clamp):
    """numpy definition of ``map_range`` (svm_node_map_range, float)."""
    v, fmn, fmx, tmn, tmx, st = (scal(x) for x in (value, from_min, from_max, to_min,
                                                   to_max, steps))
    n = batch_size(v, fmn, fmx, tmn, tmx, st)
    kind = const_int(interpolation, "interpolation")
    with errstate():
        den = np.where(fmx != fmn, fmx - fmn, F32(1))
        if kind == MAP_RANGE_TYPES["LINEAR"]:
            fac = (v - fmn) / den
        elif kind == MAP_RANGE_TYPES["STEPPED"]:
            fac = (v - fmn) / den
            fac = np.where(st > 0, np.floor(fac * (st + F32(1))) / np.where(st > 0, st, F32(1)),
                           F32(0))
        elif kind == MAP_RANGE_TYPES["SMOOTHSTEP"]:
            fac = np.where(fmn > fmx, F32(1) - smoothstep(fmx, fmn, v), smoothstep(fmn, fmx, v))
        else:
            fac = np.where(fmn > fmx, F32(1) - _smootherstep(fmx, fmn, v),
                           _smootherstep(fmn, fmx, v))
        r = np.where(fmx != fmn, tmn + fac * (tmx - tmn), F32(0))
        # Cycles adds a RANGE Clamp node (To Min, To Max) after the node whatever the
        # interpolation (it matters when From Min == From Max gives 0).
        if const_int(use_clamp, "use_clamp"):
            lo, hi = np.where(tmn > tmx, tmx, tmn), np.where(tmn > tmx, tmn, tmx)
            r = np.fmin(np.fmax(r, lo), hi)
    return (out_scal(r, n),)


def map_range_vector_np(vector, from_min, from_max, to_min, to_max, steps, interpolation,
                        use_clamp):
    """numpy definition of ``map_range_vector`` (svm_node_vector_map_range)."""
    v, fmn, fmx, tmn, tmx, st = (vec(x) for x in (vector, from_min, from_max, to_min,
                                                  to_max, steps))
    n = batch_size(v, fmn, fmx, tmn, tmx, st)
    kind = const_int(interpolation, "interpolation")
    with errstate():
        fac = safe_divide(v - fmn, fmx - fmn)
        if kind == MAP_RANGE_TYPES["STEPPED"]:
            fac = np.where(st > 0, np.floor(fac * (st + F32(1))) / np.where(st > 0, st, F32(1)),
                           F32(0))
        elif kind == MAP_RANGE_TYPES["SMOOTHSTEP"]:
            fac = np.clip(fac, F32(0), F32(1))
            fac = (F32(3) - F32(2) * fac) * (fac * fac)
        elif kind == MAP_RANGE_TYPES["SMOOTHERSTEP"]:
            fac = np.clip(fac, F32(0), F32(1))
            fac = fac * fac * fac * (fac * (fac * F32(6) - F32(15)) + F32(10))
        r = tmn + fac * (tmx - tmn)
        if const_int(use_clamp, "use_clamp") and kind in (0, 1):
            lo, hi = np.where(tmn > tmx, tmx, tmn), np.where(tmn > tmx, tmn, tmx)
            r = np.fmin(np.fmax(r, lo), hi)
    return (out_vec(r, n),)


register(LibFunc(
    name="map_range",
    params=(("value", "float"), ("from_min", "float"), ("from_max", "float"),
            ("to_min", "float"), ("to_max", "float"), ("steps", "float"),
            ("interpolation", "int"), ("use_clamp", "int")),
    outputs=(("result", "float"),),
    numpy=map_range_np,
    glsl="""
float ls_smootherstep(float e0, float e1, float x) {
  float t = clamp(ls_safe_divide(x - e0, e1 - e0), 0.0, 1.0);
  return t * t * t * (t * (t * 6.0 - 15.0) + 10.0);
}
void map_range(in float value, in float from_min, in float from_max, in float to_min,
               in float to_max, in float steps, in int interpolation, in int use_clamp,
               out float result) {
  float fac;
  if (from_max == from_min) {
    fac = 0.0;
  } else if (interpolation == 0) {
    fac = (value - from_min) / (from_max - from_min);
  } else if (interpolation == 1) {
    fac = (value - from_min) / (from_max - from_min);
    fac = (steps > 0.0) ? floor(fac * (steps + 1.0)) / steps : 0.0;
  } else if (interpolation == 2) {
    fac = (from_min > from_max) ? 1.0 - ls_smoothstep(from_max, from_min, value)
                                : ls_smoothstep(from_min, from_max, value);
  } else {
    fac = (from_min > from_max) ? 1.0 - ls_smootherstep(from_max, from_min, value)
                                : ls_smootherstep(from_min, from_max, value);
  }
  result = (from_max == from_min) ? 0.0 : to_min + fac * (to_max - to_min);
  if (use_clamp != 0) {
    result = (to_min > to_max) ? min(max(result, to_max), to_min)
                               : min(max(result, to_min), to_max);
  }
}
""",
    glsl_deps=("math",),
    doc="ShaderNodeMapRange, data_type FLOAT: interpolation = "
        "MAP_RANGE_TYPES[node.interpolation_type], use_clamp = node.clamp.",
    settings=(("interpolation", (0, 1, 2, 3)), ("use_clamp", (0, 1))),
))

register(LibFunc(
    name="map_range_vector",
    params=(("vector", "vec3"), ("from_min", "vec3"), ("from_max", "vec3"),
            ("to_min", "vec3"), ("to_max", "vec3"), ("steps", "vec3"),
            ("interpolation", "int"), ("use_clamp", "int")),
    outputs=(("vector", "vec3"),),
    numpy=map_range_vector_np,
    glsl="""
void map_range_vector(in vec3 value, in vec3 from_min, in vec3 from_max, in vec3 to_min,
                      in vec3 to_max, in vec3 steps, in int interpolation, in int use_clamp,
                      out vec3 result) {
  vec3 fac = ls_safe_divide(value - from_min, from_max - from_min);
  if (interpolation == 1) {
    for (int i = 0; i < 3; i++)
      fac[i] = (steps[i] > 0.0) ? floor(fac[i] * (steps[i] + 1.0)) / steps[i] : 0.0;
  } else if (interpolation == 2) {
    fac = clamp(fac, vec3(0.0), vec3(1.0));
    fac = (vec3(3.0) - 2.0 * fac) * (fac * fac);
  } else if (interpolation == 3) {
    fac = clamp(fac, vec3(0.0), vec3(1.0));
    fac = fac * fac * fac * (fac * (fac * 6.0 - 15.0) + 10.0);
  }
  result = to_min + fac * (to_max - to_min);
  if (use_clamp != 0 && interpolation <= 1) {
    for (int i = 0; i < 3; i++)
      result[i] = (to_min[i] > to_max[i]) ? min(max(result[i], to_max[i]), to_min[i])
                                          : min(max(result[i], to_min[i]), to_max[i]);
  }
}
""",
    glsl_deps=("math",),
    doc="ShaderNodeMapRange, data_type FLOAT_VECTOR (sockets Vector, From_Min_FLOAT3, ...).",
    settings=(("interpolation", (0, 1, 2, 3)), ("use_clamp", (0, 1))),
))
