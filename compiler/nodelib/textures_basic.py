"""Checker, Gradient, Magic and Wave textures (Cycles' svm_checker, svm_gradient,
svm_magic, svm_wave).

LibFuncs (the Vector input must be connected explicitly by the frontend: Blender's default
is the Generated coordinates)
--------
``tex_checker(vector, color1, color2, scale) -> (color, fac)``
    ShaderNodeTexChecker (Cycles nudges coordinates by (p + 1e-6) * 0.999999 first).
``tex_gradient(vector, gradient_type) -> (color, fac)``
    ShaderNodeTexGradient; ``gradient_type = GRADIENT_TYPES[node.gradient_type]``.
``tex_magic(vector, scale, distortion, depth) -> (color, fac)``
    ShaderNodeTexMagic; ``depth = node.turbulence_depth`` (0..10).
``tex_wave(vector, scale, distortion, detail, detail_scale, detail_roughness,
phase_offset, wave_type, direction, profile) -> (color, fac)``
    ShaderNodeTexWave; ``wave_type = WAVE_TYPES[node.wave_type]``; ``direction`` is
    ``WAVE_BANDS_DIRECTIONS[node.bands_direction]`` for BANDS and
    ``WAVE_RINGS_DIRECTIONS[node.rings_direction]`` for RINGS;
    ``profile = WAVE_PROFILES[node.wave_profile]``.
"""

from __future__ import annotations

import numpy as np

from . import LibFunc, register
from ._util import (F32, batch_size, const_int, errstate, glsl_float, len3, out_scal, out_vec,
                    scal, stack3, vec)
from .textures_noise import noise_fbm

GRADIENT_TYPES: dict[str, int] = {name: i for i, name in enumerate([
    "LINEAR", "QUADRATIC", "EASING", "DIAGONAL", "SPHERICAL", "QUADRATIC_SPHERE", "RADIAL"])}
WAVE_TYPES: dict[str, int] = {"BANDS": 0, "RINGS": 1}
WAVE_BANDS_DIRECTIONS: dict[str, int] = {"X": 0, "Y": 1, "Z": 2, "DIAGONAL": 3}
WAVE_RINGS_DIRECTIONS: dict[str, int] = {"X": 0, "Y": 1, "Z": 2, "SPHERICAL": 3}
WAVE_PROFILES: dict[str, int] = {"SIN": 0, "SAW": 1, "TRI": 2}

_PI_2 = F32(1.57079632679489661923)
_2PI = F32(6.28318530717958647692)


def _nudge(p: np.ndarray) -> np.ndarray:
    # "avoid precision issues on unit coordinates"
    return (p + F32(0.000001)) * F32(0.999999)


# ---------------------------------------------------------------------------- checker
def tex_checker_np(vector, color1, color2, scale):
    """numpy definition of ``tex_checker``."""
    v, c1, c2, s = vec(vector), vec(color1), vec(color2), scal(scale)
    n = batch_size(v, c1, c2, s)
    p = _nudge(v * s[:, None])
    with errstate():
        # abs(float_to_int(floorf(x))) % 2 is the parity of the floor.
        par = np.abs(np.floor(p).astype(np.int32)) % 2
    f = ((par[:, 0] == par[:, 1]).astype(np.int32) == par[:, 2]).astype(np.float32)
    color = np.where((f == 1)[:, None], c1, c2)
    return out_vec(color, n), out_scal(f, n)


register(LibFunc(
    name="tex_checker",
    params=(("vector", "vec3"), ("color1", "color"), ("color2", "color"), ("scale", "float")),
    outputs=(("color", "color"), ("fac", "float")),
    numpy=tex_checker_np,
    glsl="""
void tex_checker(in vec3 vector, in vec3 color1, in vec3 color2, in float scale,
                 out vec3 color, out float fac) {
  vec3 p = (vector * scale + 0.000001) * 0.999999;
  ivec3 i = abs(ivec3(floor(p))) % 2;
  fac = (int(i.x == i.y) == i.z) ? 1.0 : 0.0;
  color = (fac == 1.0) ? color1 : color2;
}
""",
    doc="ShaderNodeTexChecker (Vector, Color1, Color2, Scale).",
    ranges=(("vector", -3.0, 3.0), ("scale", 0.0, 8.0)),
))


# ---------------------------------------------------------------------------- gradient
def tex_gradient_np(vector, gradient_type):
    """numpy definition of ``tex_gradient`` (result clamped to [0, 1])."""
    v = vec(vector)
    n = batch_size(v)
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    t = const_int(gradient_type, "gradient_type")
    with errstate():
        if t == GRADIENT_TYPES["LINEAR"]:
            f = x
        elif t == GRADIENT_TYPES["QUADRATIC"]:
            r = np.fmax(x, F32(0))
            f = r * r
        elif t == GRADIENT_TYPES["EASING"]:
            r = np.fmin(np.fmax(x, F32(0)), F32(1))
            tt = r * r
            f = F32(3) * tt - F32(2) * tt * r
        elif t == GRADIENT_TYPES["DIAGONAL"]:
            f = (x + y) * F32(0.5)
        elif t == GRADIENT_TYPES["RADIAL"]:
            f = np.arctan2(y, x + F32(0)) / _2PI + F32(0.5)
        else:
            # Bias so that unit vectors give exactly 0.
            r = np.fmax(F32(0.999999) - np.sqrt(x * x + y * y + z * z), F32(0))
            f = r * r if t == GRADIENT_TYPES["QUADRATIC_SPHERE"] else r
    f = np.clip(f, F32(0), F32(1))
    return out_vec(stack3(f, f, f), n), out_scal(f, n)


register(LibFunc(
    name="tex_gradient",
    params=(("vector", "vec3"), ("gradient_type", "int")),
    outputs=(("color", "color"), ("fac", "float")),
    numpy=tex_gradient_np,
    glsl=f"""
void tex_gradient(in vec3 vector, in int gradient_type, out vec3 color, out float fac) {{
  float x = vector.x, y = vector.y, z = vector.z, f;
  if (gradient_type == 0) f = x;
  else if (gradient_type == 1) {{ float r = max(x, 0.0); f = r * r; }}
  else if (gradient_type == 2) {{
    float r = min(max(x, 0.0), 1.0);
    float t = r * r;
    f = 3.0 * t - 2.0 * t * r;
  }}
  else if (gradient_type == 3) f = (x + y) * 0.5;
  else if (gradient_type == 6) f = ls_atan2(y, x) / {glsl_float(_2PI)} + 0.5;
  else {{
    float r = max(0.999999 - sqrt(x * x + y * y + z * z), 0.0);
    f = (gradient_type == 5) ? r * r : r;
  }}
  fac = clamp(f, 0.0, 1.0);
  color = vec3(fac);
}}
""",
    glsl_deps=("math",),
    doc="ShaderNodeTexGradient: gradient_type = GRADIENT_TYPES[node.gradient_type].",
    settings=(("gradient_type", tuple(GRADIENT_TYPES.values())),),
    ranges=(("vector", -1.5, 1.5),),
))


# ---------------------------------------------------------------------------- magic
def tex_magic_np(vector, scale, distortion, depth):
    """numpy definition of ``tex_magic`` (svm_magic)."""
    v, s, d = vec(vector), scal(scale), scal(distortion)
    n = batch_size(v, s, d)
    depth = const_int(depth, "depth")
    p = v * s[:, None]
    px, py, pz = p[:, 0], p[:, 1], p[:, 2]
    d = np.broadcast_to(d, (n,))
    with errstate():
        x = np.sin((px + py + pz) * F32(5))
        y = np.cos((-px + py - pz) * F32(5))
        z = -np.cos((-px - py + pz) * F32(5))
        if depth > 0:
            x, y, z = x * d, y * d, z * d
            y = -np.cos(x - y + z) * d
            if depth > 1:
                x = np.cos(x - y - z) * d
                if depth > 2:
                    z = np.sin(-x - y - z) * d
                    if depth > 3:
                        x = -np.cos(-x + y - z) * d
                        if depth > 4:
                            y = -np.sin(-x + y + z) * d
                            if depth > 5:
                                y = -np.cos(-x + y + z) * d
                                if depth > 6:
                                    x = np.cos(x + y + z) * d
                                    if depth > 7:
                                        z = np.sin(x + y - z) * d
                                        if depth > 8:
                                            x = -np.cos(-x - y + z) * d
                                            if depth > 9:
                                                y = -np.sin(x - y + z) * d
        d2 = np.where(d != 0, d * F32(2), F32(1))
        x, y, z = x / d2, y / d2, z / d2
    color = stack3(F32(0.5) - x, F32(0.5) - y, F32(0.5) - z)
    fac = (color[:, 0] + color[:, 1] + color[:, 2]) * F32(1.0 / 3.0)
    return out_vec(color, n), out_scal(fac, n)


register(LibFunc(
    name="tex_magic",
    params=(("vector", "vec3"), ("scale", "float"), ("distortion", "float"), ("depth", "int")),
    outputs=(("color", "color"), ("fac", "float")),
    numpy=tex_magic_np,
    glsl="""
void tex_magic(in vec3 vector, in float scale, in float distortion, in int depth,
               out vec3 color, out float fac) {
  vec3 p = vector * scale;
  float x = sin((p.x + p.y + p.z) * 5.0);
  float y = cos((-p.x + p.y - p.z) * 5.0);
  float z = -cos((-p.x - p.y + p.z) * 5.0);
  float d = distortion;
  if (depth > 0) {
    x *= d; y *= d; z *= d;
    y = -cos(x - y + z) * d;
    if (depth > 1) { x = cos(x - y - z) * d;
    if (depth > 2) { z = sin(-x - y - z) * d;
    if (depth > 3) { x = -cos(-x + y - z) * d;
    if (depth > 4) { y = -sin(-x + y + z) * d;
    if (depth > 5) { y = -cos(-x + y + z) * d;
    if (depth > 6) { x = cos(x + y + z) * d;
    if (depth > 7) { z = sin(x + y - z) * d;
    if (depth > 8) { x = -cos(-x - y + z) * d;
    if (depth > 9) { y = -sin(x - y + z) * d; } } } } } } } } }
  }
  if (d != 0.0) { float d2 = d * 2.0; x /= d2; y /= d2; z /= d2; }
  color = vec3(0.5 - x, 0.5 - y, 0.5 - z);
  fac = (color.x + color.y + color.z) * (1.0 / 3.0);
}
""",
    doc="ShaderNodeTexMagic: depth = node.turbulence_depth.",
    settings=(("depth", tuple(range(11))),),
    ranges=(("vector", -2.0, 2.0), ("scale", 0.0, 3.0), ("distortion", -2.0, 2.0)),
))


# ---------------------------------------------------------------------------- wave
def tex_wave_np(vector, scale, distortion, detail, detail_scale, detail_roughness,
                phase_offset, wave_type, direction, profile):
    """numpy definition of ``tex_wave`` (svm_wave)."""
    v = vec(vector)
    sc = [scal(x) for x in (scale, distortion, detail, detail_scale, detail_roughness,
                            phase_offset)]
    n = batch_size(v, *sc)
    s, dist, det, dscale, drough, phase = (np.broadcast_to(x, (n,)) for x in sc)
    wtype = const_int(wave_type, "wave_type")
    dirn = const_int(direction, "direction")
    prof = const_int(profile, "profile")
    p = _nudge(v * s[:, None])
    with errstate():
        if wtype == WAVE_TYPES["BANDS"]:
            if dirn == 3:
                nv = (p[:, 0] + p[:, 1] + p[:, 2]) * F32(10)
            else:
                nv = p[:, dirn] * F32(20)
        else:
            rp = p.copy()
            if dirn < 3:
                rp[:, dirn] = 0
            nv = len3(rp) * F32(20)
        nv = nv + phase
        q = p * dscale[:, None]
        fbm = noise_fbm([q[:, 0], q[:, 1], q[:, 2]], np.clip(det, F32(0), F32(15)),
                        drough, np.full(n, 2, np.float32), True)
        nv = np.where(dist != 0, nv + dist * (fbm * F32(2) - F32(1)), nv)
        if prof == WAVE_PROFILES["SIN"]:
            f = F32(0.5) + F32(0.5) * np.sin(nv - _PI_2)
        elif prof == WAVE_PROFILES["SAW"]:
            nv = nv / _2PI
            f = nv - np.floor(nv)
        else:
            nv = nv / _2PI
            f = np.abs(nv - np.floor(nv + F32(0.5))) * F32(2)
    return out_vec(stack3(f, f, f), n), out_scal(f, n)


register(LibFunc(
    name="tex_wave",
    params=(("vector", "vec3"), ("scale", "float"), ("distortion", "float"),
            ("detail", "float"), ("detail_scale", "float"), ("detail_roughness", "float"),
            ("phase_offset", "float"), ("wave_type", "int"), ("direction", "int"),
            ("profile", "int")),
    outputs=(("color", "color"), ("fac", "float")),
    numpy=tex_wave_np,
    glsl=f"""
void tex_wave(in vec3 vector, in float scale, in float distortion, in float detail,
              in float detail_scale, in float detail_roughness, in float phase_offset,
              in int wave_type, in int direction, in int profile, out vec3 color,
              out float fac) {{
  vec3 p = (vector * scale + 0.000001) * 0.999999;
  float n;
  if (wave_type == 0) {{
    n = (direction == 3) ? (p.x + p.y + p.z) * 10.0 : p[direction] * 20.0;
  }} else {{
    vec3 rp = p;
    if (direction < 3) rp[direction] = 0.0;
    n = ls_len(rp) * 20.0;
  }}
  n += phase_offset;
  if (distortion != 0.0) {{
    float fbm = ls_noise_fbm(vec4(p * detail_scale, 0.0), 3, clamp(detail, 0.0, 15.0),
                             detail_roughness, 2.0, true);
    n += distortion * (fbm * 2.0 - 1.0);
  }}
  float f;
  if (profile == 0) f = 0.5 + 0.5 * sin(n - {glsl_float(_PI_2)});
  else if (profile == 1) {{ n /= {glsl_float(_2PI)}; f = n - floor(n); }}
  else {{ n /= {glsl_float(_2PI)}; f = abs(n - floor(n + 0.5)) * 2.0; }}
  fac = f;
  color = vec3(f);
}}
""",
    glsl_deps=("tex_noise", "math"),
    doc="ShaderNodeTexWave: wave_type = WAVE_TYPES[...], direction = "
        "WAVE_BANDS_DIRECTIONS / WAVE_RINGS_DIRECTIONS[...], profile = WAVE_PROFILES[...].",
    settings=(("wave_type", (0, 1)), ("direction", (0, 1, 2, 3)), ("profile", (0, 1, 2))),
    ranges=(("vector", -1.0, 1.0), ("scale", 0.0, 4.0), ("distortion", -3.0, 3.0),
            ("detail", 0.0, 6.0), ("detail_scale", 0.0, 3.0), ("detail_roughness", 0.0, 1.0),
            ("phase_offset", -3.0, 3.0)),
))
