"""Color Ramp node: Blender's colour-band evaluation and Cycles' 257-entry table lookup.

Cycles does not evaluate the colour band per shading point: at sync time it samples
``ColorRamp.evaluate(i / 256)`` for i = 0..256 into a table and the kernel interpolates
that table linearly (or not at all for CONSTANT) in svm_node_rgb_ramp.  This module
reproduces both steps:

* :func:`colorband_evaluate` is Blender's BKE_colorband_evaluate (RGB mode with CONSTANT,
  LINEAR, EASE, B_SPLINE, CARDINAL; HSV and HSL modes with every hue interpolation),
  vectorised over the positions; :func:`colorband_table` samples it like Cycles' sync.
* :func:`rgb_ramp` returns (and registers) a LibFunc ``rgb_ramp_<digest>(fac) ->
  (color, alpha)`` with the table baked in as constants (the IR has no array types, so
  every distinct ramp is its own library op; the same table gives the same op).

Frontend: for a ShaderNodeValToRGB, read the ramp's elements (position, RGBA colour),
``interpolation``, ``color_mode`` and ``hue_interpolation``, call
``rgb_ramp(colorband_table(...), interpolate=(interpolation != 'CONSTANT'))`` and call the
returned op with the node's Fac input.
"""

from __future__ import annotations

import hashlib

import numpy as np

from . import LIBRARY, LibFunc, register
from ._util import F32, batch_size, f32, glsl_float, out_scal, out_vec, scal

# Cycles samples ramps and curves at i / 256, i = 0..256 (257 entries: measured, a
# 256-entry table is off by up to 6e-5 on smooth ramps).
RAMP_TABLE_SIZE = 257
INTERPOLATIONS = ("EASE", "CARDINAL", "LINEAR", "B_SPLINE", "CONSTANT")
COLOR_MODES = ("RGB", "HSV", "HSL")
HUE_INTERPOLATIONS = ("NEAR", "FAR", "CW", "CCW")


# ---------------------------------------------------------------------------- Blender colour
def bli_rgb_to_hsv(rgb: np.ndarray) -> np.ndarray:
    """Blender's rgb_to_hsv (BLI, not Cycles': the chroma + 1e-20 form), (N, 3)."""
    rgb = f32(rgb)
    r, g, b = rgb[:, 0].copy(), rgb[:, 1].copy(), rgb[:, 2].copy()
    k = np.zeros_like(r)
    sw = g < b
    g, b = np.where(sw, b, g), np.where(sw, g, b)
    k = np.where(sw, F32(-1), k)
    min_gb = b.copy()
    sw2 = r < g
    r, g = np.where(sw2, g, r), np.where(sw2, r, g)
    k = np.where(sw2, F32(-2.0 / 6.0) - k, k)
    min_gb = np.where(sw2, np.fmin(g, b), min_gb)
    chroma = r - min_gb
    h = np.abs(k + (g - b) / (F32(6) * chroma + F32(1e-20)))
    s = chroma / (r + F32(1e-20))
    return np.stack([h, s, r], axis=-1).astype(np.float32)


def bli_hsv_to_rgb(hsv: np.ndarray) -> np.ndarray:
    """Blender's hsv_to_rgb (BLI), (N, 3)."""
    h, s, v = hsv[:, 0], hsv[:, 1], hsv[:, 2]
    nr = np.clip(np.abs(h * F32(6) - F32(3)) - F32(1), F32(0), F32(1))
    ng = np.clip(F32(2) - np.abs(h * F32(6) - F32(2)), F32(0), F32(1))
    nb = np.clip(F32(2) - np.abs(h * F32(6) - F32(4)), F32(0), F32(1))
    return np.stack([((nr - F32(1)) * s + F32(1)) * v, ((ng - F32(1)) * s + F32(1)) * v,
                     ((nb - F32(1)) * s + F32(1)) * v], axis=-1).astype(np.float32)


def bli_rgb_to_hsl(rgb: np.ndarray) -> np.ndarray:
    """Blender's rgb_to_hsl (BLI)."""
    from .color import rgb_to_hsl
    return rgb_to_hsl(rgb)


def bli_hsl_to_rgb(hsl: np.ndarray) -> np.ndarray:
    """Blender's hsl_to_rgb (BLI)."""
    from .color import hsl_to_rgb
    return hsl_to_rgb(hsl)


def _hue_interp(mode: str, mfac, fac, h1, h2):
    """Blender's colorband_hue_interp."""
    h1 = np.where(h1 < 1, h1, h1 - F32(1))
    h2 = np.where(h2 < 1, h2, h2 - F32(1))
    if mode == "NEAR":
        m = np.where((h1 < h2) & (h2 - h1 > F32(0.5)), 1,
                     np.where((h1 > h2) & (h2 - h1 < F32(-0.5)), 2, 0))
    elif mode == "FAR":
        m = np.where(h1 == h2, 1, np.where((h1 < h2) & (h2 - h1 < F32(0.5)), 1,
                                           np.where((h1 > h2) & (h2 - h1 > F32(-0.5)), 2, 0)))
    elif mode == "CCW":
        m = np.where(h1 > h2, 2, 0)
    else:
        m = np.where(h1 < h2, 1, 0)
    i0 = mfac * h1 + fac * h2
    i1 = mfac * (h1 + F32(1)) + fac * h2
    i2 = mfac * h1 + fac * (h2 + F32(1))
    mod = lambda h: np.where(h < 1, h, h - F32(1))  # noqa: E731
    return np.where(m == 1, mod(i1), np.where(m == 2, mod(i2), i0))


def _key_weights(t: np.ndarray, kind: str) -> list[np.ndarray]:
    """Blender's key_curve_position_weights for KEY_CARDINAL / KEY_BSPLINE."""
    t2 = t * t
    t3 = t2 * t
    if kind == "CARDINAL":
        fc = F32(0.71)
        return [-fc * t3 + F32(2) * fc * t2 - fc * t,
                (F32(2) - fc) * t3 + (fc - F32(3)) * t2 + F32(1),
                (fc - F32(2)) * t3 + (F32(3) - F32(2) * fc) * t2 + fc * t,
                fc * t3 - fc * t2]
    return [F32(-0.16666666) * t3 + F32(0.5) * t2 - F32(0.5) * t + F32(0.16666666),
            F32(0.5) * t3 - t2 + F32(0.66666666),
            F32(-0.5) * t3 + F32(0.5) * t2 + F32(0.5) * t + F32(0.16666666),
            F32(0.16666666) * t3]


def colorband_evaluate(positions, colors, x, interpolation: str = "LINEAR",
                       color_mode: str = "RGB", hue_interpolation: str = "NEAR") -> np.ndarray:
    """Blender's BKE_colorband_evaluate at positions ``x``: (M,) -> (M, 4) RGBA.

    ``positions`` (K,) and ``colors`` (K, 4) are the ramp's elements in Blender's order
    (sorted by position, as ColorRamp.elements keeps them)."""
    pos = f32(positions).reshape(-1)
    col = f32(colors).reshape(-1, 4)
    x = f32(x).reshape(-1)
    tot = pos.size
    if tot == 0:
        return np.zeros((x.size, 4), np.float32)
    if tot == 1:
        return np.repeat(col[:1], x.size, axis=0)
    ipo = interpolation if color_mode == "RGB" else "LINEAR"
    # a = index of the first element with pos > x (tot if none).
    a = np.sum(pos[None, :] <= x[:, None], axis=1)
    before = (x <= pos[0]) & (ipo in ("LINEAR", "EASE", "CONSTANT"))
    after = (a == tot) & (ipo in ("LINEAR", "EASE", "CONSTANT"))
    # cbd1 = element a (or the last one moved to pos 1), cbd2 = element a-1 (or the first
    # one moved to pos 0).
    i1 = np.minimum(a, tot - 1)
    i2 = np.maximum(a - 1, 0)
    p1 = np.where(a == tot, F32(1), pos[i1])
    p2 = np.where(a == 0, F32(0), pos[i2])
    c1 = np.where((a == tot)[:, None], col[tot - 1], col[i1])
    c2 = np.where((a == 0)[:, None], col[0], col[i2])
    with np.errstate(all="ignore"):
        fac = np.where(p2 != p1, (x - p1) / np.where(p2 != p1, p2 - p1, F32(1)),
                       np.where(a != tot, F32(0), F32(1))).astype(np.float32)
    if ipo == "CONSTANT":
        out = c2
    elif ipo in ("B_SPLINE", "CARDINAL"):
        i0 = np.where(a >= tot - 1, i1, np.minimum(a + 1, tot - 1))
        c0 = np.where((a >= tot - 1)[:, None], c1, col[i0])
        i3 = np.where(a < 2, i2, a - 2)
        c3 = np.where((a < 2)[:, None], c2, col[np.maximum(i3, 0)])
        t = np.clip(fac, F32(0), F32(1))
        w = _key_weights(t, ipo)
        out = (w[3][:, None] * c3 + w[2][:, None] * c2 + w[1][:, None] * c1
               + w[0][:, None] * c0)
        out = np.clip(out, F32(0), F32(1))
    else:
        if ipo == "EASE":
            f2 = fac * fac
            fac = F32(3) * f2 - F32(2) * f2 * fac
        mfac = F32(1) - fac
        if color_mode == "RGB":
            out = mfac[:, None] * c1 + fac[:, None] * c2
        else:
            to_, from_ = ((bli_rgb_to_hsv, bli_hsv_to_rgb) if color_mode == "HSV"
                          else (bli_rgb_to_hsl, bli_hsl_to_rgb))
            h1, h2 = to_(c1[:, :3]), to_(c2[:, :3])
            hue = _hue_interp(hue_interpolation, mfac, fac, h1[:, 0], h2[:, 0])
            rest = mfac[:, None] * h1[:, 1:] + fac[:, None] * h2[:, 1:]
            rgb = from_(np.concatenate([hue[:, None], rest], axis=1).astype(np.float32))
            alpha = mfac * c1[:, 3] + fac * c2[:, 3]
            out = np.concatenate([rgb, alpha[:, None]], axis=1)
    out = np.where(before[:, None], col[0], out)
    out = np.where(after[:, None], np.where((a == tot)[:, None], col[tot - 1], out), out)
    return f32(out)


def colorband_table(positions, colors, interpolation: str = "LINEAR", color_mode: str = "RGB",
                    hue_interpolation: str = "NEAR", size: int = RAMP_TABLE_SIZE) -> np.ndarray:
    """The (size, 4) table Cycles samples from the ramp: evaluate(i / (size - 1))."""
    x = (np.arange(size, dtype=np.float32) / F32(size - 1)).astype(np.float32)
    return colorband_evaluate(positions, colors, x, interpolation, color_mode,
                              hue_interpolation)


# ---------------------------------------------------------------------------- table lookup
def table_lookup(table: np.ndarray, f: np.ndarray, interpolate: bool,
                 extrapolate: bool = False) -> np.ndarray:
    """Cycles' rgb_ramp_lookup / float_ramp_lookup on a (size, k) table; f: (N,)."""
    table = f32(table)
    size = table.shape[0]
    f = f32(f)
    with np.errstate(all="ignore"):
        ff = np.fmin(np.fmax(f, F32(0)), F32(1)) * F32(size - 1)
        i = np.clip(ff.astype(np.int32), 0, size - 1)
        t = ff - i.astype(np.float32)
        a = table[i]
        if interpolate:
            b = table[np.minimum(i + 1, size - 1)]
            a = np.where((t > 0)[:, None], (F32(1) - t)[:, None] * a + t[:, None] * b, a)
        if extrapolate:
            lo = f < 0
            hi = f > 1
            t0 = np.where(lo[:, None], table[0], table[size - 1])
            dy = np.where(lo[:, None], table[0] - table[1], table[size - 1] - table[size - 2])
            ft = np.where(lo, -f, f - F32(1))
            ext = t0 + dy * (ft * F32(size - 1))[:, None]
            a = np.where((lo | hi)[:, None], ext, a)
    return f32(a)


def glsl_table(name: str, table: np.ndarray) -> str:
    """A GLSL constant array holding the table's rows (vec4 rows, zero-padded)."""
    t = f32(table)
    k = t.shape[1]
    rows = []
    for r in t:
        comps = list(r) + [0.0] * (4 - k)
        rows.append("vec4(" + ", ".join(glsl_float(c) for c in comps) + ")")
    body = ",\n  ".join(rows)
    return f"const vec4 {name}[{t.shape[0]}] = vec4[{t.shape[0]}](\n  {body});\n"


GLSL_LOOKUP = """
vec4 TABLE_lookup(float f, bool interpolate, bool extrapolate) {
  const int size = SIZE;
  if (extrapolate && (f < 0.0 || f > 1.0)) {
    vec4 t0, dy;
    if (f < 0.0) { t0 = TABLE[0]; dy = t0 - TABLE[1]; f = -f; }
    else { t0 = TABLE[size - 1]; dy = t0 - TABLE[size - 2]; f = f - 1.0; }
    return t0 + dy * (f * float(size - 1));
  }
  f = clamp(f, 0.0, 1.0) * float(size - 1);
  int i = clamp(int(f), 0, size - 1);
  float t = f - float(i);
  vec4 a = TABLE[i];
  if (interpolate && t > 0.0) a = (1.0 - t) * a + t * TABLE[min(i + 1, size - 1)];
  return a;
}
"""


def table_digest(*parts: object) -> str:
    """A short stable digest of tables and flags (names of generated LibFuncs)."""
    h = hashlib.sha1()
    for p in parts:
        if isinstance(p, np.ndarray):
            h.update(np.ascontiguousarray(f32(p)).tobytes())
            h.update(str(p.shape).encode())
        else:
            h.update(repr(p).encode())
    return h.hexdigest()[:12]


def rgb_ramp(table: np.ndarray, interpolate: bool = True) -> LibFunc:
    """The LibFunc ``rgb_ramp_<digest>(fac) -> (color, alpha)`` for a (257, 4) table."""
    table = f32(table)
    name = f"rgb_ramp_{table_digest(table, bool(interpolate))}"
    if name in LIBRARY:
        return LIBRARY[name]
    tname = f"LS_T_{name}"

    def numpy_fn(fac):
        fac = scal(fac)
        n = batch_size(fac)
        c = table_lookup(table, np.broadcast_to(fac, (n,)), interpolate)
        return out_vec(c[:, :3], n), out_scal(c[:, 3], n)

    lookup = GLSL_LOOKUP.replace("TABLE", tname).replace("SIZE", str(table.shape[0]))
    glsl = glsl_table(tname, table) + lookup + f"""
void {name}(in float fac, out vec3 color, out float alpha) {{
  vec4 c = {tname}_lookup(fac, {str(bool(interpolate)).lower()}, false);
  color = c.rgb;
  alpha = c.a;
}}
"""
    return register(LibFunc(
        name=name, params=(("fac", "float"),), outputs=(("color", "color"), ("alpha", "float")),
        numpy=numpy_fn, glsl=glsl,
        doc="ShaderNodeValToRGB with its colour band baked into Cycles' lookup table.",
        ranges=(("fac", -0.2, 1.2),)))
