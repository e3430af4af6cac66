"""Colour nodes: Separate/Combine Color, Hue/Saturation/Value, Invert, Gamma,
Bright/Contrast, RGB to BW (Cycles' svm_color_util, svm_hsv, svm_gamma, svm_brightness,
svm_invert, svm_sepcomb_color).

LibFuncs
--------
``separate_color(color, mode) -> (red, green, blue)``
    ShaderNodeSeparateColor; ``mode = COLOR_MODES[node.mode]`` (RGB, HSV, HSL); in HSV/HSL
    modes the outputs are H, S, V/L.
``combine_color(red, green, blue, mode) -> (color)``
    ShaderNodeCombineColor, same modes.
``hue_saturation(hue, saturation, value, fac, color) -> (color)``
    ShaderNodeHueSaturation (inputs in socket order: Hue, Saturation, Value, Fac, Color).
``invert(fac, color) -> (color)``
    ShaderNodeInvert.
``gamma(color, gamma) -> (color)``
    ShaderNodeGamma.
``bright_contrast(color, bright, contrast) -> (color)``
    ShaderNodeBrightContrast.
``rgb_to_bw(color, luminance) -> (value)``
    ShaderNodeRGBToBW; ``luminance`` is the scene's linear RGB to Y weights
    (``REC709_LUMINANCE`` for Blender's default scene-linear colour space).
"""

from __future__ import annotations

import numpy as np

from . import LibFunc, register
from ._util import (F32, batch_size, const_int, errstate, f32, out_scal, out_vec, saturate,
                    scal, stack3, vec)

COLOR_MODES: dict[str, int] = {"RGB": 0, "HSV": 1, "HSL": 2}
# Blender 5.0's default scene-linear (Rec. 709) luminance weights, as Cycles reads them
# from the OCIO config (measured with RGB to BW on the unit colours).
REC709_LUMINANCE = (0.21263912320137024, 0.7151691317558289, 0.07219275832176208)


# ---------------------------------------------------------------------------- conversions
def rgb_to_hsv(rgb: np.ndarray) -> np.ndarray:
    """Cycles' rgb_to_hsv, row-wise on (N, 3) float32."""
    rgb = f32(rgb)
    r, g, b = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    cmax = np.fmax(r, np.fmax(g, b))
    cmin = np.fmin(r, np.fmin(g, b))
    cdelta = cmax - cmin
    with errstate():
        s = np.where(cmax != 0, cdelta / np.where(cmax != 0, cmax, F32(1)), F32(0))
        d = np.where(cdelta != 0, cdelta, F32(1))
        cr, cg, cb = (cmax - r) / d, (cmax - g) / d, (cmax - b) / d
    h = np.where(r == cmax, cb - cg, np.where(g == cmax, F32(2) + cr - cb, F32(4) + cg - cr))
    h = h / F32(6)
    h = np.where(h < 0, h + F32(1), h)
    h = np.where(s != 0, h, F32(0))
    return stack3(h, s, cmax)


def hsv_to_rgb(hsv: np.ndarray) -> np.ndarray:
    """Cycles' hsv_to_rgb, row-wise."""
    hsv = f32(hsv)
    h, s, v = hsv[:, 0], hsv[:, 1], hsv[:, 2]
    h = np.where(h == 1, F32(0), h) * F32(6)
    i = np.floor(h)
    f = h - i
    p = v * (F32(1) - s)
    q = v * (F32(1) - (s * f))
    t = v * (F32(1) - (s * (F32(1) - f)))
    conds = [i == 0, i == 1, i == 2, i == 3, i == 4]
    r = np.select(conds, [v, q, p, p, t], v)
    g = np.select(conds, [t, v, v, q, p], p)
    b = np.select(conds, [p, p, t, v, v], q)
    grey = s == 0
    return stack3(np.where(grey, v, r), np.where(grey, v, g), np.where(grey, v, b))


def rgb_to_hsl(rgb: np.ndarray) -> np.ndarray:
    """Cycles' rgb_to_hsl, row-wise."""
    rgb = f32(rgb)
    r, g, b = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    cmax = np.fmax(r, np.fmax(g, b))
    cmin = np.fmin(r, np.fmin(g, b))
    l = np.fmin(F32(1), (cmax + cmin) / F32(2))
    cdelta = cmax - cmin
    with errstate():
        d = np.where(cdelta != 0, cdelta, F32(1))
        s = np.where(l > F32(0.5), cdelta / (F32(2) - cmax - cmin), cdelta / (cmax + cmin))
        h = np.where(cmax == r, (g - b) / d + np.where(g < b, F32(6), F32(0)),
                     np.where(cmax == g, (b - r) / d + F32(2), (r - g) / d + F32(4)))
    grey = cmax == cmin
    h = np.where(grey, F32(0), h) / F32(6)
    s = np.where(grey, F32(0), s)
    return stack3(h, s, l)


def hsl_to_rgb(hsl: np.ndarray) -> np.ndarray:
    """Cycles' hsl_to_rgb, row-wise."""
    hsl = f32(hsl)
    h, s, l = hsl[:, 0], hsl[:, 1], hsl[:, 2]
    nr = np.clip(np.abs(h * F32(6) - F32(3)) - F32(1), F32(0), F32(1))
    ng = np.clip(F32(2) - np.abs(h * F32(6) - F32(2)), F32(0), F32(1))
    nb = np.clip(F32(2) - np.abs(h * F32(6) - F32(4)), F32(0), F32(1))
    chroma = (F32(1) - np.abs(F32(2) * l - F32(1))) * s
    return stack3((nr - F32(0.5)) * chroma + l, (ng - F32(0.5)) * chroma + l,
                  (nb - F32(0.5)) * chroma + l)


GLSL_COLOR = """
vec3 ls_rgb_to_hsv(vec3 rgb) {
  float cmax = max(rgb.r, max(rgb.g, rgb.b));
  float cmin = min(rgb.r, min(rgb.g, rgb.b));
  float cdelta = cmax - cmin;
  float h = 0.0, s = 0.0;
  if (cmax != 0.0) s = cdelta / cmax;
  if (s != 0.0) {
    vec3 c = (vec3(cmax) - rgb) / cdelta;
    if (rgb.r == cmax) h = c.b - c.g;
    else if (rgb.g == cmax) h = 2.0 + c.r - c.b;
    else h = 4.0 + c.g - c.r;
    h /= 6.0;
    if (h < 0.0) h += 1.0;
  }
  return vec3(h, s, cmax);
}
vec3 ls_hsv_to_rgb(vec3 hsv) {
  float h = hsv.x, s = hsv.y, v = hsv.z;
  if (s == 0.0) return vec3(v);
  if (h == 1.0) h = 0.0;
  h *= 6.0;
  float i = floor(h);
  float f = h - i;
  float p = v * (1.0 - s);
  float q = v * (1.0 - (s * f));
  float t = v * (1.0 - (s * (1.0 - f)));
  if (i == 0.0) return vec3(v, t, p);
  if (i == 1.0) return vec3(q, v, p);
  if (i == 2.0) return vec3(p, v, t);
  if (i == 3.0) return vec3(p, q, v);
  if (i == 4.0) return vec3(t, p, v);
  return vec3(v, p, q);
}
vec3 ls_rgb_to_hsl(vec3 rgb) {
  float cmax = max(rgb.r, max(rgb.g, rgb.b));
  float cmin = min(rgb.r, min(rgb.g, rgb.b));
  float l = min(1.0, (cmax + cmin) / 2.0);
  float h = 0.0, s = 0.0;
  if (cmax != cmin) {
    float cdelta = cmax - cmin;
    s = (l > 0.5) ? cdelta / (2.0 - cmax - cmin) : cdelta / (cmax + cmin);
    if (cmax == rgb.r) h = (rgb.g - rgb.b) / cdelta + ((rgb.g < rgb.b) ? 6.0 : 0.0);
    else if (cmax == rgb.g) h = (rgb.b - rgb.r) / cdelta + 2.0;
    else h = (rgb.r - rgb.g) / cdelta + 4.0;
  }
  return vec3(h / 6.0, s, l);
}
vec3 ls_hsl_to_rgb(vec3 hsl) {
  float h = hsl.x, s = hsl.y, l = hsl.z;
  float nr = clamp(abs(h * 6.0 - 3.0) - 1.0, 0.0, 1.0);
  float ng = clamp(2.0 - abs(h * 6.0 - 2.0), 0.0, 1.0);
  float nb = clamp(2.0 - abs(h * 6.0 - 4.0), 0.0, 1.0);
  float chroma = (1.0 - abs(2.0 * l - 1.0)) * s;
  return vec3((nr - 0.5) * chroma + l, (ng - 0.5) * chroma + l, (nb - 0.5) * chroma + l);
}
"""


# ---------------------------------------------------------------------------- separate/combine
def separate_color_np(color, mode):
    """numpy definition of ``separate_color``."""
    c = vec(color)
    n = batch_size(c)
    m = const_int(mode, "mode")
    out = rgb_to_hsv(c) if m == 1 else rgb_to_hsl(c) if m == 2 else c
    out = out_vec(out, n)
    return out[:, 0].copy(), out[:, 1].copy(), out[:, 2].copy()


def combine_color_np(red, green, blue, mode):
    """numpy definition of ``combine_color``."""
    r, g, b = scal(red), scal(green), scal(blue)
    n = batch_size(r, g, b)
    c = stack3(np.broadcast_to(r, (n,)), np.broadcast_to(g, (n,)), np.broadcast_to(b, (n,)))
    m = const_int(mode, "mode")
    out = hsv_to_rgb(c) if m == 1 else hsl_to_rgb(c) if m == 2 else c
    return (out_vec(out, n),)


register(LibFunc(
    name="separate_color",
    params=(("color", "color"), ("mode", "int")),
    outputs=(("red", "float"), ("green", "float"), ("blue", "float")),
    numpy=separate_color_np,
    glsl=GLSL_COLOR + """
void separate_color(in vec3 color, in int mode, out float red, out float green, out float blue) {
  vec3 c = (mode == 1) ? ls_rgb_to_hsv(color) : (mode == 2) ? ls_rgb_to_hsl(color) : color;
  red = c.x; green = c.y; blue = c.z;
}
""",
    doc="ShaderNodeSeparateColor: mode = COLOR_MODES[node.mode].",
    settings=(("mode", (0, 1, 2)),),
    ranges=(("color", -0.5, 2.0),),
))

register(LibFunc(
    name="combine_color",
    params=(("red", "float"), ("green", "float"), ("blue", "float"), ("mode", "int")),
    outputs=(("color", "color"),),
    numpy=combine_color_np,
    glsl="""
void combine_color(in float red, in float green, in float blue, in int mode, out vec3 color) {
  vec3 c = vec3(red, green, blue);
  color = (mode == 1) ? ls_hsv_to_rgb(c) : (mode == 2) ? ls_hsl_to_rgb(c) : c;
}
""",
    glsl_deps=("separate_color",),
    doc="ShaderNodeCombineColor: mode = COLOR_MODES[node.mode].",
    settings=(("mode", (0, 1, 2)),),
    ranges=(("red", -0.5, 1.5), ("green", -0.5, 1.5), ("blue", -0.5, 2.0)),
))


# ---------------------------------------------------------------------------- hue/sat/val
def hue_saturation_np(hue, saturation, value, fac, color):
    """numpy definition of ``hue_saturation`` (svm_node_hsv)."""
    hue, sat, val, fac, c = scal(hue), scal(saturation), scal(value), scal(fac), vec(color)
    n = batch_size(hue, sat, val, fac, c)
    c = np.broadcast_to(c, (n, 3))
    hsv = rgb_to_hsv(c)
    with errstate():
        h = np.fmod(hsv[:, 0] + hue + F32(0.5), F32(1))
        h = np.where(h < 0, h + F32(1), h)  # fmodf keeps the sign: wrap negatives
        s = saturate(hsv[:, 1] * sat)
        v = hsv[:, 2] * val
    rgb = hsv_to_rgb(stack3(h, s, v))
    f = np.broadcast_to(fac, (n,))[:, None]
    out = f * rgb + (F32(1) - f) * c
    return (out_vec(np.fmax(out, F32(0)), n),)


register(LibFunc(
    name="hue_saturation",
    params=(("hue", "float"), ("saturation", "float"), ("value", "float"), ("fac", "float"),
            ("color", "color")),
    outputs=(("color", "color"),),
    numpy=hue_saturation_np,
    glsl="""
void hue_saturation(in float hue, in float saturation, in float value, in float fac,
                    in vec3 color, out vec3 result) {
  vec3 hsv = ls_rgb_to_hsv(color);
  float h = hsv.x + hue + 0.5;
  hsv.x = h - trunc(h);  /* fmodf(h, 1.0), then negatives wrapped */
  if (hsv.x < 0.0) hsv.x += 1.0;
  hsv.y = clamp(hsv.y * saturation, 0.0, 1.0);
  hsv.z *= value;
  vec3 rgb = ls_hsv_to_rgb(hsv);
  result = max(fac * rgb + (1.0 - fac) * color, vec3(0.0));
}
""",
    glsl_deps=("separate_color",),
    doc="ShaderNodeHueSaturation (Hue, Saturation, Value, Fac, Color).",
    ranges=(("hue", -1.0, 2.0), ("saturation", 0.0, 2.0), ("value", 0.0, 2.0),
            ("fac", 0.0, 1.0), ("color", 0.0, 1.5)),
))


# ---------------------------------------------------------------------------- simple ops
def invert_np(fac, color):
    """numpy definition of ``invert``: fac * (1 - c) + (1 - fac) * c."""
    fac, c = scal(fac), vec(color)
    n = batch_size(fac, c)
    f = fac[:, None]
    return (out_vec(f * (F32(1) - c) + (F32(1) - f) * c, n),)


def gamma_np(color, gamma):
    """numpy definition of ``gamma``: positive components raised to gamma; gamma 0 -> 1."""
    c, g = vec(color), scal(gamma)
    n = batch_size(c, g)
    with errstate():
        p = np.power(np.where(c > 0, c, F32(1)), g[:, None])
    out = np.where(c > 0, p, c)
    out = np.where((g == 0)[:, None], F32(1), out)
    return (out_vec(out, n),)


def bright_contrast_np(color, bright, contrast):
    """numpy definition of ``bright_contrast``: max((1 + contrast) c + bright - contrast/2, 0)."""
    c, br, co = vec(color), scal(bright), scal(contrast)
    n = batch_size(c, br, co)
    a = F32(1) + co
    b = br - co * F32(0.5)
    return (out_vec(np.fmax(a[:, None] * c + b[:, None], F32(0)), n),)


def rgb_to_bw_np(color, luminance):
    """numpy definition of ``rgb_to_bw``: dot(color, luminance)."""
    c, w = vec(color), vec(luminance)
    n = batch_size(c, w)
    return (out_scal((c[:, 0] * w[:, 0] + c[:, 1] * w[:, 1]) + c[:, 2] * w[:, 2], n),)


register(LibFunc(
    name="invert",
    params=(("fac", "float"), ("color", "color")),
    outputs=(("color", "color"),),
    numpy=invert_np,
    glsl="""
void invert(in float fac, in vec3 color, out vec3 result) {
  result = fac * (vec3(1.0) - color) + (1.0 - fac) * color;
}
""",
    doc="ShaderNodeInvert (Fac, Color).",
))

register(LibFunc(
    name="gamma",
    params=(("color", "color"), ("gamma", "float")),
    outputs=(("color", "color"),),
    numpy=gamma_np,
    glsl="""
void gamma(in vec3 color, in float gamma, out vec3 result) {
  result = color;
  for (int i = 0; i < 3; i++)
    if (color[i] > 0.0) result[i] = pow(color[i], gamma);
  if (gamma == 0.0) result = vec3(1.0);
}
""",
    doc="ShaderNodeGamma (Color, Gamma).",
    ranges=(("color", -1.0, 3.0), ("gamma", 0.0, 4.0)),
))

register(LibFunc(
    name="bright_contrast",
    params=(("color", "color"), ("bright", "float"), ("contrast", "float")),
    outputs=(("color", "color"),),
    numpy=bright_contrast_np,
    glsl="""
void bright_contrast(in vec3 color, in float bright, in float contrast, out vec3 result) {
  float a = 1.0 + contrast;
  float b = bright - contrast * 0.5;
  result = max(a * color + b, vec3(0.0));
}
""",
    doc="ShaderNodeBrightContrast (Color, Bright, Contrast).",
))

register(LibFunc(
    name="rgb_to_bw",
    params=(("color", "color"), ("luminance", "vec3")),
    outputs=(("value", "float"),),
    numpy=rgb_to_bw_np,
    glsl="""
void rgb_to_bw(in vec3 color, in vec3 luminance, out float value) {
  value = (color.r * luminance.x + color.g * luminance.y) + color.b * luminance.z;
}
""",
    doc="ShaderNodeRGBToBW; luminance = the scene's RGB->Y weights (REC709_LUMINANCE).",
    ranges=(("luminance", 0.0, 1.0),),
))
