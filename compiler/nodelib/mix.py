"""Mix node (Cycles' svm_node_mix_float / _vector / _vector_non_uniform / _color and the
blend modes of svm_color_util).

LibFuncs
--------
``mix_float(factor, a, b, clamp_factor) -> (result)``
    ShaderNodeMix, data_type FLOAT (sockets Factor_Float, A_Float, B_Float).
``mix_vector(factor, a, b, clamp_factor) -> (result)``
    data_type VECTOR, factor_mode UNIFORM (Factor_Float, A_Vector, B_Vector).
``mix_vector_non_uniform(factor, a, b, clamp_factor) -> (result)``
    data_type VECTOR, factor_mode NON_UNIFORM (Factor_Vector, A_Vector, B_Vector).
``mix_color(factor, a, b, blend, clamp_factor, clamp_result) -> (result)``
    data_type RGBA (Factor_Float, A_Color, B_Color); ``blend = BLEND_TYPES[node.blend_type]``.
    The legacy MixRGB node is ``mix_color(fac, color1, color2, blend, 1, use_clamp)``.

``clamp_factor`` / ``clamp_result`` are ``int(node.clamp_factor)`` / ``int(node.clamp_result)``.
"""

from __future__ import annotations

import numpy as np

from . import LibFunc, register
from ._util import F32, batch_size, const_int, errstate, out_scal, out_vec, saturate, scal, vec
from .color import hsv_to_rgb, rgb_to_hsv

BLEND_TYPES: dict[str, int] = {name: i for i, name in enumerate([
    "MIX", "DARKEN", "MULTIPLY", "BURN", "LIGHTEN", "SCREEN", "DODGE", "ADD", "OVERLAY",
    "SOFT_LIGHT", "LINEAR_LIGHT", "DIFFERENCE", "EXCLUSION", "SUBTRACT", "DIVIDE", "HUE",
    "SATURATION", "COLOR", "VALUE"])}


def _interp(a, b, t):
    return (F32(1) - t) * a + t * b


def _dodge(t, c1, c2):
    tmp = F32(1) - t * c2
    with errstate():
        q = c1 / np.where(tmp > 0, tmp, F32(1))
    r = np.where(tmp <= 0, F32(1), np.where(q > 1, F32(1), q))
    return np.where(c1 != 0, r, c1)


def _burn(t, c1, c2):
    tmp = (F32(1) - t) + t * c2
    with errstate():
        q = F32(1) - (F32(1) - c1) / np.where(tmp > 0, tmp, F32(1))
    return np.where(tmp <= 0, F32(0), np.where(q < 0, F32(0), np.where(q > 1, F32(1), q)))


def _overlay(t, c1, c2):
    tm = F32(1) - t
    return np.where(c1 < F32(0.5), c1 * (tm + F32(2) * t * c2),
                    F32(1) - (tm + F32(2) * t * (F32(1) - c2)) * (F32(1) - c1))


def _divide(t, c1, c2):
    tm = F32(1) - t
    with errstate():
        q = tm * c1 + t * c1 / np.where(c2 != 0, c2, F32(1))
    return np.where(c2 != 0, q, c1)


def _hue(t, c1, c2):
    hsv2 = rgb_to_hsv(c2)
    hsv = rgb_to_hsv(c1)
    hsv[:, 0] = hsv2[:, 0]
    return np.where((hsv2[:, 1] != 0)[:, None], _interp(c1, hsv_to_rgb(hsv), t), c1)


def _saturation(t, c1, c2):
    hsv = rgb_to_hsv(c1)
    hsv2 = rgb_to_hsv(c2)
    hsv[:, 1] = (F32(1) - t[:, 0]) * hsv[:, 1] + t[:, 0] * hsv2[:, 1]
    return np.where((rgb_to_hsv(c1)[:, 1] != 0)[:, None], hsv_to_rgb(hsv), c1)


def _value(t, c1, c2):
    hsv = rgb_to_hsv(c1)
    hsv2 = rgb_to_hsv(c2)
    hsv[:, 2] = (F32(1) - t[:, 0]) * hsv[:, 2] + t[:, 0] * hsv2[:, 2]
    return hsv_to_rgb(hsv)


def _color(t, c1, c2):
    hsv2 = rgb_to_hsv(c2)
    hsv = rgb_to_hsv(c1)
    hsv[:, 0] = hsv2[:, 0]
    hsv[:, 1] = hsv2[:, 1]
    return np.where((hsv2[:, 1] != 0)[:, None], _interp(c1, hsv_to_rgb(hsv), t), c1)


def _soft_light(t, c1, c2):
    scr = F32(1) - (F32(1) - c2) * (F32(1) - c1)
    return (F32(1) - t) * c1 + t * ((F32(1) - c1) * c2 * c1 + c1 * scr)


_BLEND_NP = {
    "MIX": lambda t, a, b: _interp(a, b, t),
    "DARKEN": lambda t, a, b: _interp(a, np.fmin(a, b), t),
    "MULTIPLY": lambda t, a, b: _interp(a, a * b, t),
    "BURN": _burn,
    "LIGHTEN": lambda t, a, b: _interp(a, np.fmax(a, b), t),
    "SCREEN": lambda t, a, b: F32(1) - ((F32(1) - t) + t * (F32(1) - b)) * (F32(1) - a),
    "DODGE": _dodge,
    "ADD": lambda t, a, b: _interp(a, a + b, t),
    "OVERLAY": _overlay,
    "SOFT_LIGHT": _soft_light,
    "LINEAR_LIGHT": lambda t, a, b: a + t * (F32(2) * b + F32(-1)),
    "DIFFERENCE": lambda t, a, b: _interp(a, np.abs(a - b), t),
    "EXCLUSION": lambda t, a, b: np.fmax(_interp(a, a + b - F32(2) * a * b, t), F32(0)),
    "SUBTRACT": lambda t, a, b: _interp(a, a - b, t),
    "DIVIDE": _divide,
    "HUE": _hue,
    "SATURATION": _saturation,
    "COLOR": _color,
    "VALUE": _value,
}
_BLEND_BY_CODE = {BLEND_TYPES[k]: f for k, f in _BLEND_NP.items()}


def mix_float_np(factor, a, b, clamp_factor):
    """numpy definition of ``mix_float``: a (1 - t) + b t."""
    t, a, b = scal(factor), scal(a), scal(b)
    n = batch_size(t, a, b)
    if const_int(clamp_factor, "clamp_factor"):
        t = saturate(t)
    return (out_scal(a * (F32(1) - t) + b * t, n),)


def mix_vector_np(factor, a, b, clamp_factor):
    """numpy definition of ``mix_vector`` (uniform factor)."""
    t, a, b = scal(factor), vec(a), vec(b)
    n = batch_size(t, a, b)
    if const_int(clamp_factor, "clamp_factor"):
        t = saturate(t)
    t = t[:, None]
    return (out_vec(a * (F32(1) - t) + b * t, n),)


def mix_vector_non_uniform_np(factor, a, b, clamp_factor):
    """numpy definition of ``mix_vector_non_uniform`` (per-component factor)."""
    t, a, b = vec(factor), vec(a), vec(b)
    n = batch_size(t, a, b)
    if const_int(clamp_factor, "clamp_factor"):
        t = saturate(t)
    return (out_vec(a * (F32(1) - t) + b * t, n),)


def mix_color_np(factor, a, b, blend, clamp_factor, clamp_result):
    """numpy definition of ``mix_color`` (every blend mode)."""
    t, a, b = scal(factor), vec(a), vec(b)
    n = batch_size(t, a, b)
    a, b = np.broadcast_to(a, (n, 3)), np.broadcast_to(b, (n, 3))
    t = np.broadcast_to(t, (n,))
    if const_int(clamp_factor, "clamp_factor"):
        t = saturate(t)
    with errstate():
        r = _BLEND_BY_CODE[const_int(blend, "blend")](t[:, None], a, b)
    if const_int(clamp_result, "clamp_result"):
        r = saturate(r)
    return (out_vec(r, n),)


_GLSL_BLEND = {
    "MIX": "r = ls_mix3(a, b, t);",
    "DARKEN": "r = ls_mix3(a, min(a, b), t);",
    "MULTIPLY": "r = ls_mix3(a, a * b, t);",
    "BURN": "for (int i = 0; i < 3; i++) { float tmp = (1.0 - t) + t * b[i];"
            " if (tmp <= 0.0) r[i] = 0.0; else { float q = 1.0 - (1.0 - a[i]) / tmp;"
            " r[i] = (q < 0.0) ? 0.0 : (q > 1.0) ? 1.0 : q; } }",
    "LIGHTEN": "r = ls_mix3(a, max(a, b), t);",
    "SCREEN": "r = vec3(1.0) - (vec3(1.0 - t) + t * (vec3(1.0) - b)) * (vec3(1.0) - a);",
    "DODGE": "r = a; for (int i = 0; i < 3; i++) if (a[i] != 0.0) { float tmp = 1.0 - t * b[i];"
             " if (tmp <= 0.0) r[i] = 1.0; else { float q = a[i] / tmp;"
             " r[i] = (q > 1.0) ? 1.0 : q; } }",
    "ADD": "r = ls_mix3(a, a + b, t);",
    "OVERLAY": "for (int i = 0; i < 3; i++) r[i] = (a[i] < 0.5)"
               " ? a[i] * ((1.0 - t) + 2.0 * t * b[i])"
               " : 1.0 - ((1.0 - t) + 2.0 * t * (1.0 - b[i])) * (1.0 - a[i]);",
    "SOFT_LIGHT": "{ vec3 scr = vec3(1.0) - (vec3(1.0) - b) * (vec3(1.0) - a);"
                  " r = (1.0 - t) * a + t * ((vec3(1.0) - a) * b * a + a * scr); }",
    "LINEAR_LIGHT": "r = a + t * (2.0 * b + vec3(-1.0));",
    "DIFFERENCE": "r = ls_mix3(a, abs(a - b), t);",
    "EXCLUSION": "r = max(ls_mix3(a, a + b - 2.0 * a * b, t), vec3(0.0));",
    "SUBTRACT": "r = ls_mix3(a, a - b, t);",
    "DIVIDE": "r = a; for (int i = 0; i < 3; i++) if (b[i] != 0.0)"
              " r[i] = (1.0 - t) * a[i] + t * a[i] / b[i];",
    "HUE": "{ r = a; vec3 h2 = ls_rgb_to_hsv(b); if (h2.y != 0.0) { vec3 h = ls_rgb_to_hsv(a);"
           " h.x = h2.x; r = ls_mix3(a, ls_hsv_to_rgb(h), t); } }",
    "SATURATION": "{ r = a; vec3 h = ls_rgb_to_hsv(a); if (h.y != 0.0) {"
                  " vec3 h2 = ls_rgb_to_hsv(b); h.y = (1.0 - t) * h.y + t * h2.y;"
                  " r = ls_hsv_to_rgb(h); } }",
    "COLOR": "{ r = a; vec3 h2 = ls_rgb_to_hsv(b); if (h2.y != 0.0) { vec3 h = ls_rgb_to_hsv(a);"
             " h.x = h2.x; h.y = h2.y; r = ls_mix3(a, ls_hsv_to_rgb(h), t); } }",
    "VALUE": "{ vec3 h = ls_rgb_to_hsv(a); vec3 h2 = ls_rgb_to_hsv(b);"
             " h.z = (1.0 - t) * h.z + t * h2.z; r = ls_hsv_to_rgb(h); }",
}

_GLSL_SIMPLE = {
    "mix_float": """
void mix_float(in float factor, in float a, in float b, in int clamp_factor, out float result) {
  float t = (clamp_factor != 0) ? clamp(factor, 0.0, 1.0) : factor;
  result = a * (1.0 - t) + b * t;
}
""",
    "mix_vector": """
void mix_vector(in float factor, in vec3 a, in vec3 b, in int clamp_factor, out vec3 result) {
  float t = (clamp_factor != 0) ? clamp(factor, 0.0, 1.0) : factor;
  result = a * (1.0 - t) + b * t;
}
""",
    "mix_vector_non_uniform": """
void mix_vector_non_uniform(in vec3 factor, in vec3 a, in vec3 b, in int clamp_factor,
                            out vec3 result) {
  vec3 t = (clamp_factor != 0) ? clamp(factor, vec3(0.0), vec3(1.0)) : factor;
  result = a * (vec3(1.0) - t) + b * t;
}
""",
}

_MIX_GLSL = """
vec3 ls_mix3(vec3 a, vec3 b, float t) { return (1.0 - t) * a + t * b; }
void mix_color(in float factor, in vec3 a, in vec3 b, in int blend, in int clamp_factor,
               in int clamp_result, out vec3 result) {
  float t = (clamp_factor != 0) ? clamp(factor, 0.0, 1.0) : factor;
  vec3 r = a;
  switch (blend) {
""" + "".join(f"    case {BLEND_TYPES[k]}: {v} break;\n" for k, v in _GLSL_BLEND.items()) + """
  }
  result = (clamp_result != 0) ? clamp(r, vec3(0.0), vec3(1.0)) : r;
}
"""

_RANGES = (("factor", -0.5, 1.5), ("a", -0.5, 2.0), ("b", -0.5, 2.0))
for _name, _params, _outs, _np, _doc in [
    ("mix_float", (("factor", "float"), ("a", "float"), ("b", "float"), ("clamp_factor", "int")),
     (("result", "float"),), mix_float_np, "ShaderNodeMix FLOAT."),
    ("mix_vector", (("factor", "float"), ("a", "vec3"), ("b", "vec3"), ("clamp_factor", "int")),
     (("result", "vec3"),), mix_vector_np, "ShaderNodeMix VECTOR, UNIFORM factor."),
    ("mix_vector_non_uniform", (("factor", "vec3"), ("a", "vec3"), ("b", "vec3"),
                                ("clamp_factor", "int")),
     (("result", "vec3"),), mix_vector_non_uniform_np, "ShaderNodeMix VECTOR, NON_UNIFORM."),
]:
    register(LibFunc(name=_name, params=_params, outputs=_outs, numpy=_np,
                     glsl=_GLSL_SIMPLE[_name], doc=_doc,
                     settings=(("clamp_factor", (0, 1)),), ranges=_RANGES))

register(LibFunc(
    name="mix_color",
    params=(("factor", "float"), ("a", "color"), ("b", "color"), ("blend", "int"),
            ("clamp_factor", "int"), ("clamp_result", "int")),
    outputs=(("result", "color"),),
    numpy=mix_color_np,
    glsl=_MIX_GLSL,
    glsl_deps=("separate_color",),
    doc="ShaderNodeMix RGBA: blend = BLEND_TYPES[node.blend_type].",
    settings=(("blend", tuple(BLEND_TYPES.values())), ("clamp_factor", (0, 1)),
              ("clamp_result", (0, 1))),
    ranges=_RANGES,
))
