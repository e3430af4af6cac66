"""Noise and White Noise textures, with Cycles' hash functions (Bob Jenkins' lookup3
``hash_uint*`` and the float hashes built on it) and Perlin noise (kernel/svm/noise.h,
fractal_noise.h, noise_texture.h of Blender 4.x/5.0).

The hashes work on the bit patterns of float32 values, so numpy evaluates everything in
float32 and uint32, exactly as Cycles and the GLSL twin do.

LibFuncs
--------
``tex_white_noise(vector, w, dimensions) -> (value, color)``
    ShaderNodeTexWhiteNoise; ``dimensions`` is 1..4 (``int(node.noise_dimensions[0])``).
    Its GLSL source also hosts the shared hash functions.
``tex_noise(vector, w, scale, detail, roughness, lacunarity, offset, gain, distortion,
dimensions, noise_type, normalize) -> (fac, color)``
    ShaderNodeTexNoise; inputs in socket order; ``dimensions`` 1..4,
    ``noise_type = NOISE_TYPES[node.noise_type]``, ``normalize = int(node.normalize)``.
    The Vector input defaults to the Generated coordinates in Blender: the frontend must
    connect them explicitly.  Texture mapping/colour mapping of the node (legacy, hidden
    in the UI) are not applied.
"""

from __future__ import annotations

import numpy as np

from . import LibFunc, register
from ._util import (F32, batch_size, const_int, errstate, f32, fma32, glsl_float, out_scal,
                    out_vec, scal, stack3, vec)

NOISE_TYPES: dict[str, int] = {"MULTIFRACTAL": 0, "RIDGED_MULTIFRACTAL": 1,
                               "HYBRID_MULTIFRACTAL": 2, "FBM": 3, "HETERO_TERRAIN": 4}

U32 = np.uint32


# ---------------------------------------------------------------------------- hashes
def _rot(x: np.ndarray, k: int) -> np.ndarray:
    return (x << U32(k)) | (x >> U32(32 - k))


def _final(a, b, c):
    c = c ^ b
    c = c - _rot(b, 14)
    a = a ^ c
    a = a - _rot(c, 11)
    b = b ^ a
    b = b - _rot(a, 25)
    c = c ^ b
    c = c - _rot(b, 16)
    a = a ^ c
    a = a - _rot(c, 4)
    b = b ^ a
    b = b - _rot(a, 14)
    c = c ^ b
    c = c - _rot(b, 24)
    return a, b, c


def _mix(a, b, c):
    a = a - c
    a = a ^ _rot(c, 4)
    c = c + b
    b = b - a
    b = b ^ _rot(a, 6)
    a = a + c
    c = c - b
    c = c ^ _rot(b, 8)
    b = b + a
    a = a - c
    a = a ^ _rot(c, 16)
    c = c + b
    b = b - a
    b = b ^ _rot(a, 19)
    a = a + c
    c = c - b
    c = c ^ _rot(b, 4)
    b = b + a
    return a, b, c


def _u32(x) -> np.ndarray:
    # 1-d at least: numpy warns about (intended) uint32 wrap-around on 0-d values only.
    a = np.atleast_1d(np.asarray(x))
    return a if a.dtype == np.uint32 else a.astype(np.uint32)


def hash_uint(kx) -> np.ndarray:
    """Cycles' hash_uint (lookup3 final mix of one word)."""
    kx = _u32(kx)
    a = b = c = np.full(kx.shape, 0xDEADBEEF + (1 << 2) + 13, dtype=np.uint32)
    a = a + kx
    return _final(a, b, c)[2]


def hash_uint2(kx, ky) -> np.ndarray:
    """Cycles' hash_uint2."""
    kx, ky = np.broadcast_arrays(_u32(kx), _u32(ky))
    a = b = c = np.full(kx.shape, 0xDEADBEEF + (2 << 2) + 13, dtype=np.uint32)
    b = b + ky
    a = a + kx
    return _final(a, b, c)[2]


def hash_uint3(kx, ky, kz) -> np.ndarray:
    """Cycles' hash_uint3."""
    kx, ky, kz = np.broadcast_arrays(_u32(kx), _u32(ky), _u32(kz))
    a = b = c = np.full(kx.shape, 0xDEADBEEF + (3 << 2) + 13, dtype=np.uint32)
    c = c + kz
    b = b + ky
    a = a + kx
    return _final(a, b, c)[2]


def hash_uint4(kx, ky, kz, kw) -> np.ndarray:
    """Cycles' hash_uint4."""
    kx, ky, kz, kw = np.broadcast_arrays(_u32(kx), _u32(ky), _u32(kz), _u32(kw))
    a = b = c = np.full(kx.shape, 0xDEADBEEF + (4 << 2) + 13, dtype=np.uint32)
    a = a + kx
    b = b + ky
    c = c + kz
    a, b, c = _mix(a, b, c)
    a = a + kw
    return _final(a, b, c)[2]


_INV_U32 = F32(1.0 / 4294967296.0)


def _u2f(h: np.ndarray) -> np.ndarray:
    # uint_to_float_incl: (float)n * (1 / (float)0xFFFFFFFF); (float)0xFFFFFFFF is 2^32.
    return h.astype(np.float32) * _INV_U32


def _bits(x) -> np.ndarray:
    return np.ascontiguousarray(f32(x)).view(np.uint32)


def hash_float_to_float(k) -> np.ndarray:
    """Cycles' hash_float_to_float."""
    return _u2f(hash_uint(_bits(k)))


def hash_float2_to_float(x, y) -> np.ndarray:
    """Cycles' hash_float2_to_float."""
    return _u2f(hash_uint2(_bits(x), _bits(y)))


def hash_float3_to_float(x, y, z) -> np.ndarray:
    """Cycles' hash_float3_to_float."""
    return _u2f(hash_uint3(_bits(x), _bits(y), _bits(z)))


def hash_float4_to_float(x, y, z, w) -> np.ndarray:
    """Cycles' hash_float4_to_float."""
    return _u2f(hash_uint4(_bits(x), _bits(y), _bits(z), _bits(w)))


def hash_to_float(p: list[np.ndarray]) -> np.ndarray:
    """hash_floatN_to_float for N = len(p) (components given separately)."""
    return [hash_float_to_float, hash_float2_to_float, hash_float3_to_float,
            hash_float4_to_float][len(p) - 1](*p)


def hash_to_float3(p: list[np.ndarray]) -> np.ndarray:
    """hash_floatN_to_float3 (Cycles' component permutations), as (N, 3)."""
    one, two = F32(1), F32(2)
    if len(p) == 1:
        (x,) = p
        return stack3(hash_float_to_float(x), hash_float2_to_float(x, one),
                      hash_float2_to_float(x, two))
    if len(p) == 2:
        x, y = p
        return stack3(hash_float2_to_float(x, y), hash_float3_to_float(x, y, one),
                      hash_float3_to_float(x, y, two))
    if len(p) == 3:
        x, y, z = p
        return stack3(hash_float3_to_float(x, y, z), hash_float4_to_float(x, y, z, one),
                      hash_float4_to_float(x, y, z, two))
    x, y, z, w = p
    return stack3(hash_float4_to_float(x, y, z, w), hash_float4_to_float(z, x, w, y),
                  hash_float4_to_float(w, z, y, x))


def hash_to_vecn(p: list[np.ndarray]) -> list[np.ndarray]:
    """hash_floatN_to_floatN: the per-cell random point of Voronoi, component list."""
    one, two = F32(1), F32(2)
    if len(p) == 1:
        return [hash_float_to_float(p[0])]
    if len(p) == 2:
        x, y = p
        return [hash_float2_to_float(x, y), hash_float3_to_float(x, y, one)]
    if len(p) == 3:
        x, y, z = p
        return [hash_float3_to_float(x, y, z), hash_float4_to_float(x, y, z, one),
                hash_float4_to_float(x, y, z, two)]
    x, y, z, w = p
    return [hash_float4_to_float(x, y, z, w), hash_float4_to_float(w, x, y, z),
            hash_float4_to_float(z, w, x, y), hash_float4_to_float(y, z, w, x)]


GLSL_HASH = """
uint ls_rot(uint x, uint k) { return (x << k) | (x >> (32u - k)); }
void ls_final(inout uint a, inout uint b, inout uint c) {
  c ^= b; c -= ls_rot(b, 14u);
  a ^= c; a -= ls_rot(c, 11u);
  b ^= a; b -= ls_rot(a, 25u);
  c ^= b; c -= ls_rot(b, 16u);
  a ^= c; a -= ls_rot(c, 4u);
  b ^= a; b -= ls_rot(a, 14u);
  c ^= b; c -= ls_rot(b, 24u);
}
void ls_mix(inout uint a, inout uint b, inout uint c) {
  a -= c; a ^= ls_rot(c, 4u); c += b;
  b -= a; b ^= ls_rot(a, 6u); a += c;
  c -= b; c ^= ls_rot(b, 8u); b += a;
  a -= c; a ^= ls_rot(c, 16u); c += b;
  b -= a; b ^= ls_rot(a, 19u); a += c;
  c -= b; c ^= ls_rot(b, 4u); b += a;
}
uint ls_hash_uint(uint kx) {
  uint a, b, c;
  a = b = c = 0xdeadbeefu + (1u << 2u) + 13u;
  a += kx;
  ls_final(a, b, c);
  return c;
}
uint ls_hash_uint2(uint kx, uint ky) {
  uint a, b, c;
  a = b = c = 0xdeadbeefu + (2u << 2u) + 13u;
  b += ky; a += kx;
  ls_final(a, b, c);
  return c;
}
uint ls_hash_uint3(uint kx, uint ky, uint kz) {
  uint a, b, c;
  a = b = c = 0xdeadbeefu + (3u << 2u) + 13u;
  c += kz; b += ky; a += kx;
  ls_final(a, b, c);
  return c;
}
uint ls_hash_uint4(uint kx, uint ky, uint kz, uint kw) {
  uint a, b, c;
  a = b = c = 0xdeadbeefu + (4u << 2u) + 13u;
  a += kx; b += ky; c += kz;
  ls_mix(a, b, c);
  a += kw;
  ls_final(a, b, c);
  return c;
}
float ls_u2f(uint h) { return float(h) * (1.0 / 4294967296.0); }
float ls_hash_f(float k) { return ls_u2f(ls_hash_uint(floatBitsToUint(k))); }
float ls_hash_f(vec2 k) {
  return ls_u2f(ls_hash_uint2(floatBitsToUint(k.x), floatBitsToUint(k.y)));
}
float ls_hash_f(vec3 k) {
  return ls_u2f(ls_hash_uint3(floatBitsToUint(k.x), floatBitsToUint(k.y), floatBitsToUint(k.z)));
}
float ls_hash_f(vec4 k) {
  return ls_u2f(ls_hash_uint4(floatBitsToUint(k.x), floatBitsToUint(k.y), floatBitsToUint(k.z),
                              floatBitsToUint(k.w)));
}
vec3 ls_hash_f3(float k) {
  return vec3(ls_hash_f(k), ls_hash_f(vec2(k, 1.0)), ls_hash_f(vec2(k, 2.0)));
}
vec3 ls_hash_f3(vec2 k) {
  return vec3(ls_hash_f(k), ls_hash_f(vec3(k, 1.0)), ls_hash_f(vec3(k, 2.0)));
}
vec3 ls_hash_f3(vec3 k) {
  return vec3(ls_hash_f(k), ls_hash_f(vec4(k, 1.0)), ls_hash_f(vec4(k, 2.0)));
}
vec3 ls_hash_f3(vec4 k) {
  return vec3(ls_hash_f(k), ls_hash_f(k.zxwy), ls_hash_f(k.wzyx));
}
float ls_hash_fn(float k) { return ls_hash_f(k); }
vec2 ls_hash_fn(vec2 k) { return vec2(ls_hash_f(k), ls_hash_f(vec3(k, 1.0))); }
vec3 ls_hash_fn(vec3 k) {
  return vec3(ls_hash_f(k), ls_hash_f(vec4(k, 1.0)), ls_hash_f(vec4(k, 2.0)));
}
vec4 ls_hash_fn(vec4 k) {
  return vec4(ls_hash_f(k), ls_hash_f(k.wxyz), ls_hash_f(k.zwxy), ls_hash_f(k.yzwx));
}
"""


# ---------------------------------------------------------------------------- white noise
def white_noise_np(vector, w, dimensions):
    """numpy definition of ``tex_white_noise``."""
    v, w = vec(vector), scal(w)
    n = batch_size(v, w)
    v, w = np.broadcast_to(v, (n, 3)), np.broadcast_to(w, (n,))
    d = const_int(dimensions, "dimensions")
    comps = {1: [w], 2: [v[:, 0], v[:, 1]], 3: [v[:, 0], v[:, 1], v[:, 2]],
             4: [v[:, 0], v[:, 1], v[:, 2], w]}[d]
    return out_scal(hash_to_float(comps), n), out_vec(hash_to_float3(comps), n)


register(LibFunc(
    name="tex_white_noise",
    params=(("vector", "vec3"), ("w", "float"), ("dimensions", "int")),
    outputs=(("value", "float"), ("color", "color")),
    numpy=white_noise_np,
    glsl=GLSL_HASH + """
void tex_white_noise(in vec3 vector, in float w, in int dimensions, out float value,
                     out vec3 color) {
  if (dimensions == 1) { value = ls_hash_f(w); color = ls_hash_f3(w); }
  else if (dimensions == 2) { value = ls_hash_f(vector.xy); color = ls_hash_f3(vector.xy); }
  else if (dimensions == 3) { value = ls_hash_f(vector); color = ls_hash_f3(vector); }
  else { value = ls_hash_f(vec4(vector, w)); color = ls_hash_f3(vec4(vector, w)); }
}
""",
    doc="ShaderNodeTexWhiteNoise: dimensions = 1..4.",
    settings=(("dimensions", (1, 2, 3, 4)),),
))


# ---------------------------------------------------------------------------- Perlin
_NOISE_SCALE = {1: F32(0.2500), 2: F32(0.6616), 3: F32(0.9820), 4: F32(0.8344)}
_WRAP = F32(100000.0)


def _fade(t):
    # t^3 (t (6 t - 15) + 10), the inner multiply-adds fused as in Cycles' CPU build.
    return t * t * t * fma32(t, fma32(t, F32(6), F32(-15)), F32(10))


def _negate_if(x, cond):
    return np.where(cond != 0, -x, x)


def _grad(h, d: list[np.ndarray]) -> np.ndarray:
    n = len(d)
    if n == 1:
        h = h & U32(15)
        g = F32(1) + (h & U32(7)).astype(np.float32)
        return np.where((h & U32(8)) != 0, -g, g) * d[0]
    if n == 2:
        x, y = d
        h = h & U32(7)
        u = np.where(h < 4, x, y)
        v = F32(2) * np.where(h < 4, y, x)
        return _negate_if(u, h & U32(1)) + _negate_if(v, h & U32(2))
    if n == 3:
        x, y, z = d
        h = h & U32(15)
        u = np.where(h < 8, x, y)
        vt = np.where((h == 12) | (h == 14), x, z)
        v = np.where(h < 4, y, vt)
        return _negate_if(u, h & U32(1)) + _negate_if(v, h & U32(2))
    x, y, z, w = d
    h = h & U32(31)
    u = np.where(h < 24, x, y)
    v = np.where(h < 16, y, z)
    s = np.where(h < 8, z, w)
    return _negate_if(u, h & U32(1)) + _negate_if(v, h & U32(2)) + _negate_if(s, h & U32(4))


_HASHN = {1: hash_uint, 2: hash_uint2, 3: hash_uint3, 4: hash_uint4}


def perlin(p: list[np.ndarray]) -> np.ndarray:
    """Unscaled Perlin noise of dimension len(p) (Cycles' perlin_1d .. perlin_4d)."""
    dims = len(p)
    fl = [np.floor(x) for x in p]
    ii = [f.astype(np.int32) for f in fl]
    fr = [x - f for x, f in zip(p, fl)]
    fd = [_fade(f) for f in fr]
    # Corner values in Cycles' order: x fastest, then y, z, w.
    vals = []
    for corner in range(1 << dims):
        bits = [(corner >> k) & 1 for k in range(dims)]
        keys = [(i + np.int32(b)).view(np.uint32) for i, b in zip(ii, bits)]
        h = _HASHN[dims](*keys)
        vals.append(_grad(h, [f - F32(b) for f, b in zip(fr, bits)]))
    # Multilinear interpolation in Cycles' nesting (x, then y, z, w) with mix(a, b, t) =
    # a + t * (b - a) fused into one rounding: Cycles' CPU kernels contract it (and the
    # fade polynomial), and matching that makes most pixels bit-identical to renders.
    level = vals
    for k in range(dims):
        t = fd[k]
        level = [fma32(t, level[2 * j + 1] - level[2 * j], level[2 * j])
                 for j in range(len(level) // 2)]
    return level[0]


def _compatible_fmod(x: np.ndarray, b: np.float32) -> np.ndarray:
    return np.fmod(x, b)


def snoise(p: list[np.ndarray]) -> np.ndarray:
    """Signed noise of Cycles (snoise_Nd): wrapped every 100000, scaled per dimension."""
    p = [_compatible_fmod(x, _WRAP) for x in p]
    r = perlin(p)
    r = np.where(np.isfinite(r), r, F32(0))
    return _NOISE_SCALE[len(p)] * r


def _scale(p, s):
    return [x * s for x in p]


def _octaves(detail):
    return int(np.max(detail.astype(np.int32))) if detail.size else 0


def noise_fbm(p, detail, roughness, lacunarity, normalize: bool):
    """Cycles' noise_fbm, vectorised over per-element parameters."""
    n = p[0].shape[0]
    fscale = np.ones(n, np.float32)
    amp = np.ones(n, np.float32)
    maxamp = np.zeros(n, np.float32)
    total = np.zeros(n, np.float32)
    di = detail.astype(np.int32)
    for i in range(_octaves(detail) + 1):
        act = i <= di
        t = snoise(_scale(p, fscale))
        total = np.where(act, fma32(t, amp, total), total)
        maxamp = np.where(act, maxamp + amp, maxamp)
        amp = np.where(act, amp * roughness, amp)
        fscale = np.where(act, fscale * lacunarity, fscale)
    rmd = detail - np.floor(detail)
    t = snoise(_scale(p, fscale))
    total2 = fma32(t, amp, total)
    with errstate():
        if normalize:
            a = F32(0.5) * total / maxamp + F32(0.5)
            b = F32(0.5) * total2 / (maxamp + amp) + F32(0.5)
        else:
            a, b = total, total2
    return np.where(rmd != 0, fma32(rmd, b - a, a), a)


def noise_multi_fractal(p, detail, roughness, lacunarity):
    """Cycles' noise_multi_fractal."""
    n = p[0].shape[0]
    value = np.ones(n, np.float32)
    pwr = np.ones(n, np.float32)
    di = detail.astype(np.int32)
    for i in range(_octaves(detail) + 1):
        act = i <= di
        value = np.where(act, value * (pwr * snoise(p) + F32(1)), value)
        pwr = np.where(act, pwr * roughness, pwr)
        p = [np.where(act, x * lacunarity, x) for x in p]
    rmd = detail - np.floor(detail)
    return np.where(rmd != 0, value * (rmd * pwr * snoise(p) + F32(1)), value)


def noise_hetero_terrain(p, detail, roughness, lacunarity, offset):
    """Cycles' noise_hetero_terrain."""
    pwr = roughness.copy()
    value = offset + snoise(p)
    p = _scale(p, lacunarity)
    di = detail.astype(np.int32)
    for i in range(1, _octaves(detail) + 1):
        act = i <= di
        increment = (snoise(p) + offset) * pwr * value
        value = np.where(act, value + increment, value)
        pwr = np.where(act, pwr * roughness, pwr)
        p = [np.where(act, x * lacunarity, x) for x in p]
    rmd = detail - np.floor(detail)
    increment = (snoise(p) + offset) * pwr * value
    return np.where(rmd != 0, value + rmd * increment, value)


def noise_hybrid_multi_fractal(p, detail, roughness, lacunarity, offset, gain):
    """Cycles' noise_hybrid_multi_fractal."""
    n = p[0].shape[0]
    pwr = np.ones(n, np.float32)
    value = np.zeros(n, np.float32)
    weight = np.ones(n, np.float32)
    di = detail.astype(np.int32)
    alive = np.ones(n, bool)
    for i in range(_octaves(detail) + 1):
        alive = alive & (weight > F32(0.001)) & (i <= di)
        weight = np.where(alive & (weight > 1), F32(1), weight)
        signal = (snoise(p) + offset) * pwr
        pwr = np.where(alive, pwr * roughness, pwr)
        value = np.where(alive, value + weight * signal, value)
        weight = np.where(alive, weight * gain * signal, weight)
        p = [np.where(alive, x * lacunarity, x) for x in p]
    rmd = detail - np.floor(detail)
    use = (rmd != 0) & (weight > F32(0.001))
    weight = np.where(weight > 1, F32(1), weight)
    signal = (snoise(p) + offset) * pwr
    return np.where(use, value + rmd * weight * signal, value)


def noise_ridged_multi_fractal(p, detail, roughness, lacunarity, offset, gain):
    """Cycles' noise_ridged_multi_fractal."""
    pwr = roughness.copy()
    signal = offset - np.abs(snoise(p))
    signal = signal * signal
    value = signal.copy()
    n = p[0].shape[0]
    weight = np.ones(n, np.float32)
    di = detail.astype(np.int32)
    for i in range(1, _octaves(detail) + 1):
        act = i <= di
        p = [np.where(act, x * lacunarity, x) for x in p]
        w_new = np.clip(signal * gain, F32(0), F32(1))
        s_new = offset - np.abs(snoise(p))
        s_new = s_new * s_new * w_new
        weight = np.where(act, w_new, weight)
        signal = np.where(act, s_new, signal)
        value = np.where(act, value + signal * pwr, value)
        pwr = np.where(act, pwr * roughness, pwr)
    return value


def noise_select(p, detail, roughness, lacunarity, offset, gain, ntype: int, normalize: bool):
    """Cycles' noise_select."""
    if ntype == NOISE_TYPES["MULTIFRACTAL"]:
        return noise_multi_fractal(p, detail, roughness, lacunarity)
    if ntype == NOISE_TYPES["FBM"]:
        return noise_fbm(p, detail, roughness, lacunarity, normalize)
    if ntype == NOISE_TYPES["HYBRID_MULTIFRACTAL"]:
        return noise_hybrid_multi_fractal(p, detail, roughness, lacunarity, offset, gain)
    if ntype == NOISE_TYPES["RIDGED_MULTIFRACTAL"]:
        return noise_ridged_multi_fractal(p, detail, roughness, lacunarity, offset, gain)
    return noise_hetero_terrain(p, detail, roughness, lacunarity, offset)


def _offset_consts(dims: int, seed: float) -> list[np.float32]:
    """random_floatN_offset(seed): 100 + hash * 100 per component."""
    s = np.array([seed], np.float32)
    if dims == 1:
        return [F32(100) + hash_float_to_float(s)[0] * F32(100)]
    return [F32(100) + hash_float2_to_float(s, np.array([float(k)], np.float32))[0] * F32(100)
            for k in range(dims)]


OFFSETS = {d: [_offset_consts(d, float(s)) for s in range(d + 2)] for d in (1, 2, 3, 4)}


def tex_noise_np(vector, w, scale, detail, roughness, lacunarity, offset, gain, distortion,
                 dimensions, noise_type, normalize):
    """numpy definition of ``tex_noise`` (svm_node_tex_noise)."""
    v = vec(vector)
    sc = [scal(x) for x in (w, scale, detail, roughness, lacunarity, offset, gain, distortion)]
    n = batch_size(v, *sc)
    v = np.broadcast_to(v, (n, 3))
    w, scale, detail, rough, lac, off, gain, dist = (np.broadcast_to(x, (n,)).copy() for x in sc)
    d = const_int(dimensions, "dimensions")
    ntype = const_int(noise_type, "noise_type")
    norm = bool(const_int(normalize, "normalize"))
    detail = np.clip(detail, F32(0), F32(15))
    rough = np.fmax(rough, F32(0))
    v = v * scale[:, None]
    w = w * scale
    p = {1: [w], 2: [v[:, 0], v[:, 1]], 3: [v[:, 0], v[:, 1], v[:, 2]],
         4: [v[:, 0], v[:, 1], v[:, 2], w]}[d]
    offs = OFFSETS[d]
    with errstate():
        if np.any(dist != 0):
            shifted = [snoise([x + o for x, o in zip(p, offs[k])]) * dist for k in range(d)]
            p = [np.where(dist != 0, x + s, x) for x, s in zip(p, shifted)]
        args = (detail, rough, lac, off, gain, ntype, norm)
        value = noise_select(p, *args)
        g = noise_select([x + o for x, o in zip(p, offs[d])], *args)
        b = noise_select([x + o for x, o in zip(p, offs[d + 1])], *args)
    return out_scal(value, n), out_vec(stack3(value, g, b), n)


# ---------------------------------------------------------------------------- GLSL
# Mesa inlines every GLSL function, so the twin is written once over vec4 with the
# dimension count as a parameter (loops whose trip count depends on it), instead of
# one copy per dimension: with the settings as uniforms the 4 x 5 x 3 combinations
# would otherwise take llvmpipe half a minute to compile.  With literal settings the
# compiler folds it down to the one case used.
_GLSL_PERLIN = """
float ls_fade(float t) { return t * t * t * fma(t, fma(t, 6.0, -15.0), 10.0); }
float ls_negate_if(float x, uint c) { return (c != 0u) ? -x : x; }
uint ls_hash_n(ivec4 k, int dims) {
  uvec4 u = uvec4(k);
  if (dims == 1) return ls_hash_uint(u.x);
  if (dims == 2) return ls_hash_uint2(u.x, u.y);
  if (dims == 3) return ls_hash_uint3(u.x, u.y, u.z);
  return ls_hash_uint4(u.x, u.y, u.z, u.w);
}
float ls_grad_n(uint h, vec4 d, int dims) {
  if (dims == 1) {
    h &= 15u;
    float g = 1.0 + float(h & 7u);
    return ((h & 8u) != 0u ? -g : g) * d.x;
  }
  if (dims == 2) {
    h &= 7u;
    float u = h < 4u ? d.x : d.y;
    float v = 2.0 * (h < 4u ? d.y : d.x);
    return ls_negate_if(u, h & 1u) + ls_negate_if(v, h & 2u);
  }
  if (dims == 3) {
    h &= 15u;
    float u = h < 8u ? d.x : d.y;
    float vt = (h == 12u || h == 14u) ? d.x : d.z;
    float v = h < 4u ? d.y : vt;
    return ls_negate_if(u, h & 1u) + ls_negate_if(v, h & 2u);
  }
  h &= 31u;
  float u = h < 24u ? d.x : d.y;
  float v = h < 16u ? d.y : d.z;
  float s = h < 8u ? d.z : d.w;
  return ls_negate_if(u, h & 1u) + ls_negate_if(v, h & 2u) + ls_negate_if(s, h & 4u);
}
/* Cycles' perlin_1d..4d: corners x fastest; interpolation nested x, y, z, w as
   mix(a, b, t) = a + t (b - a), fused like Cycles' CPU kernels. */
float ls_perlin(vec4 p, int dims) {
  vec4 f = floor(p);
  ivec4 I = ivec4(f);
  vec4 fr = p - f;
  vec4 t = vec4(ls_fade(fr.x), ls_fade(fr.y), ls_fade(fr.z), ls_fade(fr.w));
  float c[16];
  int nc = 1 << dims;
  for (int k = 0; k < nc; k++) {
    ivec4 b = ivec4(k & 1, (k >> 1) & 1, (k >> 2) & 1, (k >> 3) & 1);
    c[k] = ls_grad_n(ls_hash_n(I + b, dims), fr - vec4(b), dims);
  }
  for (int axis = 0; axis < dims; axis++) {
    int m = nc >> (axis + 1);
    float ta = t[axis];
    for (int j = 0; j < m; j++) c[j] = fma(ta, c[2 * j + 1] - c[2 * j], c[2 * j]);
  }
  return c[0];
}
float ls_finite(float x) { return (isnan(x) || isinf(x)) ? 0.0 : x; }
vec4 ls_fmodw(vec4 x) { return x - 100000.0 * trunc(x / 100000.0); }
float ls_snoise(vec4 p, int dims) {
  float s = (dims == 1) ? SCALE1 : (dims == 2) ? SCALE2 : (dims == 3) ? SCALE3 : SCALE4;
  return s * ls_finite(ls_perlin(ls_fmodw(p), dims));
}
float ls_noise_fbm(vec4 p, int dims, float detail, float roughness, float lacunarity,
                   bool normalize) {
  float fscale = 1.0, amp = 1.0, maxamp = 0.0, sum = 0.0;
  int n = int(detail);
  float rmd = detail - floor(detail);
  /* The last pass is the fractional octave. */
  for (int i = 0; i <= n + 1; i++) {
    if (i == n + 1 && rmd == 0.0) break;
    float t = ls_snoise(fscale * p, dims);
    if (i == n + 1) {
      float sum2 = fma(t, amp, sum);
      float a = normalize ? 0.5 * sum / maxamp + 0.5 : sum;
      float b = normalize ? 0.5 * sum2 / (maxamp + amp) + 0.5 : sum2;
      return fma(rmd, b - a, a);
    }
    sum = fma(t, amp, sum);
    maxamp += amp;
    amp *= roughness;
    fscale *= lacunarity;
  }
  return normalize ? 0.5 * sum / maxamp + 0.5 : sum;
}
float ls_noise_multi_fractal(vec4 p, int dims, float detail, float roughness, float lacunarity) {
  float value = 1.0, pwr = 1.0;
  int n = int(detail);
  float rmd = detail - floor(detail);
  for (int i = 0; i <= n + 1; i++) {
    if (i == n + 1 && rmd == 0.0) break;
    float t = ls_snoise(p, dims);
    if (i == n + 1) return value * (rmd * pwr * t + 1.0);
    value *= (pwr * t + 1.0);
    pwr *= roughness;
    p *= lacunarity;
  }
  return value;
}
float ls_noise_hetero_terrain(vec4 p, int dims, float detail, float roughness, float lacunarity,
                              float offset) {
  float pwr = roughness;
  float value = 0.0;
  int n = int(detail);
  float rmd = detail - floor(detail);
  for (int i = 0; i <= n + 1; i++) {
    if (i == n + 1 && rmd == 0.0) break;
    float t = ls_snoise(p, dims);
    if (i == 0) {
      value = offset + t;
    } else {
      float increment = (t + offset) * pwr * value;
      if (i == n + 1) return value + rmd * increment;
      value += increment;
      pwr *= roughness;
    }
    p *= lacunarity;
  }
  return value;
}
float ls_noise_hybrid_multi_fractal(vec4 p, int dims, float detail, float roughness,
                                    float lacunarity, float offset, float gain) {
  float pwr = 1.0, value = 0.0, weight = 1.0;
  int n = int(detail);
  float rmd = detail - floor(detail);
  for (int i = 0; i <= n + 1; i++) {
    if (weight <= 0.001) break;
    if (i == n + 1 && rmd == 0.0) break;
    if (weight > 1.0) weight = 1.0;
    float signal = (ls_snoise(p, dims) + offset) * pwr;
    if (i == n + 1) return value + rmd * weight * signal;
    pwr *= roughness;
    value += weight * signal;
    weight *= gain * signal;
    p *= lacunarity;
  }
  return value;
}
float ls_noise_ridged_multi_fractal(vec4 p, int dims, float detail, float roughness,
                                    float lacunarity, float offset, float gain) {
  float pwr = roughness;
  float signal = 0.0, value = 0.0, weight = 1.0;
  for (int i = 0; i <= int(detail); i++) {
    if (i > 0) {
      p *= lacunarity;
      weight = clamp(signal * gain, 0.0, 1.0);
    }
    float s = offset - abs(ls_snoise(p, dims));
    s *= s;
    if (i == 0) {
      signal = s;
      value = s;
    } else {
      signal = s * weight;
      value += signal * pwr;
      pwr *= roughness;
    }
  }
  return value;
}
float ls_noise_select(vec4 p, int dims, float detail, float roughness, float lacunarity,
                      float offset, float gain, int type, bool normalize) {
  if (type == 0) return ls_noise_multi_fractal(p, dims, detail, roughness, lacunarity);
  if (type == 3) return ls_noise_fbm(p, dims, detail, roughness, lacunarity, normalize);
  if (type == 2) return ls_noise_hybrid_multi_fractal(p, dims, detail, roughness, lacunarity,
                                                      offset, gain);
  if (type == 1) return ls_noise_ridged_multi_fractal(p, dims, detail, roughness, lacunarity,
                                                      offset, gain);
  return ls_noise_hetero_terrain(p, dims, detail, roughness, lacunarity, offset);
}
"""


def _glsl_offsets() -> str:
    """random_floatN_offset(seed) constants: OFFS[dims - 1][seed], unused components 0."""
    rows = []
    for d in (1, 2, 3, 4):
        vs = []
        for k in range(6):
            comps = list(OFFSETS[d][k]) if k < d + 2 else []
            comps = comps + [0.0] * (4 - len(comps))
            vs.append("vec4(" + ", ".join(glsl_float(c) for c in comps) + ")")
        rows.append(", ".join(vs))
    return ("const vec4 LS_NOISE_OFFS[24] = vec4[24](" + ",\n  ".join(rows) + ");\n")


def _glsl_noise_source() -> str:
    src = _GLSL_PERLIN
    for d in (1, 2, 3, 4):
        src = src.replace(f"SCALE{d}", glsl_float(_NOISE_SCALE[d]))
    return _glsl_offsets() + src + """
void tex_noise(in vec3 vector, in float w, in float scale, in float detail, in float roughness,
               in float lacunarity, in float offset, in float gain, in float distortion,
               in int dimensions, in int noise_type, in int normalize, out float fac,
               out vec3 color) {
  detail = clamp(detail, 0.0, 15.0);
  roughness = max(roughness, 0.0);
  vector *= scale;
  w *= scale;
  int d = dimensions;
  vec4 p = (d == 1) ? vec4(w, 0.0, 0.0, 0.0) : (d == 2) ? vec4(vector.xy, 0.0, 0.0)
         : (d == 3) ? vec4(vector, 0.0) : vec4(vector, w);
  int base = 6 * (d - 1);
  if (distortion != 0.0) {
    vec4 shift = vec4(0.0);
    for (int k = 0; k < d; k++)
      shift[k] = ls_snoise(p + LS_NOISE_OFFS[base + k], d) * distortion;
    p += shift;
  }
  vec3 c;
  for (int k = 0; k < 3; k++) {
    vec4 q = (k == 0) ? p : p + LS_NOISE_OFFS[base + d + k - 1];
    c[k] = ls_noise_select(q, d, detail, roughness, lacunarity, offset, gain, noise_type,
                           normalize != 0);
  }
  fac = c.x;
  color = c;
}
"""


register(LibFunc(
    name="tex_noise",
    params=(("vector", "vec3"), ("w", "float"), ("scale", "float"), ("detail", "float"),
            ("roughness", "float"), ("lacunarity", "float"), ("offset", "float"),
            ("gain", "float"), ("distortion", "float"), ("dimensions", "int"),
            ("noise_type", "int"), ("normalize", "int")),
    outputs=(("fac", "float"), ("color", "color")),
    numpy=tex_noise_np,
    glsl=_glsl_noise_source(),
    glsl_deps=("tex_white_noise",),
    doc="ShaderNodeTexNoise: dimensions 1..4, noise_type = NOISE_TYPES[node.noise_type], "
        "normalize = node.normalize.",
    settings=(("dimensions", (1, 2, 3, 4)), ("noise_type", tuple(NOISE_TYPES.values())),
              ("normalize", (0, 1))),
    ranges=(("vector", -3.0, 3.0), ("w", -3.0, 3.0), ("scale", 0.0, 6.0),
            ("detail", 0.0, 6.0), ("roughness", 0.0, 1.0), ("lacunarity", 0.0, 3.0),
            ("offset", -1.0, 1.0), ("gain", 0.0, 2.0), ("distortion", -1.0, 1.0)),
))
