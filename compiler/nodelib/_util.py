"""Shared helpers for the node library's numpy implementations and GLSL sources.

Not a library module itself (the leading underscore keeps :func:`load_all` from importing
it as one); every family module imports what it needs from here.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

F32 = np.float32
FLT_MAX = float(np.finfo(np.float32).max)
FLT_EPSILON = float(np.finfo(np.float32).eps)


def f32(x: object) -> np.ndarray:
    """``x`` as a float32 array (Cycles evaluates its kernels in single precision)."""
    return np.asarray(x, dtype=np.float32)


def glsl_float(x: float) -> str:
    """A GLSL literal that parses to exactly the float32 value of ``x``."""
    v = float(np.float32(x))
    if np.isinf(v):
        return "uintBitsToFloat(0x7f800000u)" if v > 0 else "uintBitsToFloat(0xff800000u)"
    return repr(v) if ("e" in repr(v) or "." in repr(v)) else repr(v) + ".0"


def const_int(x: object, name: str = "setting") -> int:
    """The integer value of a setting parameter, which must be the same for every element."""
    a = np.asarray(x)
    if a.size == 0:
        raise ValueError(f"{name}: empty setting array")
    flat = a.reshape(-1)
    v = flat[0]
    if flat.size > 1 and not np.all(flat == v):
        raise ValueError(f"{name}: setting parameters must be constant over the batch")
    return int(v)


def scal(x: object) -> np.ndarray:
    """A scalar parameter as a float32 array of shape (N,)."""
    a = f32(x)
    if a.ndim == 0:
        a = a.reshape(1)
    if a.ndim != 1:
        raise ValueError(f"scalar parameter must have shape (N,), got {a.shape}")
    return a


def vec(x: object, k: int = 3) -> np.ndarray:
    """A vector parameter as a float32 array of shape (N, k) (a bare (k,) is one constant)."""
    a = f32(x)
    if a.ndim == 1 and a.shape[0] == k:
        a = a.reshape(1, k)
    if a.ndim != 2 or a.shape[1] != k:
        raise ValueError(f"vector parameter must have shape (N, {k}), got {a.shape}")
    return a


def batch_size(*arrays: np.ndarray) -> int:
    """The common N of arrays shaped (N,) / (N, k) that broadcast (N=1 are constants)."""
    n = 1
    for a in arrays:
        m = a.shape[0]
        if m != 1:
            if n not in (1, m):
                raise ValueError(f"batch sizes {n} and {m} do not broadcast")
            n = m
    return n


def out_scal(x: np.ndarray, n: int) -> np.ndarray:
    """A float32 output of shape (n,)."""
    return np.ascontiguousarray(np.broadcast_to(f32(x), (n,)))


def out_vec(x: np.ndarray, n: int, k: int = 3) -> np.ndarray:
    """A float32 output of shape (n, k)."""
    return np.ascontiguousarray(np.broadcast_to(f32(x), (n, k)))


def stack3(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Three (N,) arrays as one (N, 3) float32 array (broadcasting constants)."""
    x, y, z = np.broadcast_arrays(f32(x), f32(y), f32(z))
    return np.stack([x, y, z], axis=-1).astype(np.float32, copy=False)


def dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product in float32, summed in Cycles' order (x*x + y*y) + z*z."""
    return (a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]) + a[..., 2] * b[..., 2]


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product."""
    return stack3(a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                  a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                  a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0])


def len3(a: np.ndarray) -> np.ndarray:
    """Row-wise Euclidean length."""
    return np.sqrt(dot3(a, a))


def safe_divide(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cycles' safe_divide: a / b, or 0 where b == 0."""
    a, b = f32(a), f32(b)
    with np.errstate(all="ignore"):
        return np.where(b != 0, a / np.where(b != 0, b, F32(1)), F32(0)).astype(np.float32)


def safe_normalize(a: np.ndarray) -> np.ndarray:
    """Cycles' safe_normalize: a / |a|, or a unchanged where |a| == 0."""
    t = len3(a)[..., None]
    with np.errstate(all="ignore"):
        return np.where(t != 0, a / np.where(t != 0, t, F32(1)), a).astype(np.float32)


def normalize(a: np.ndarray) -> np.ndarray:
    """a / |a| (NaN for a zero vector, as in Cycles)."""
    with np.errstate(all="ignore"):
        return (a / len3(a)[..., None]).astype(np.float32)


def fma32(a: object, b: object, c: object) -> np.ndarray:
    """a * b + c rounded once to float32, like a fused multiply-add.

    The float32 product is exact in float64, so only the final rounding (and a rare
    double rounding) differs from a true fma.  Used where Cycles' CPU kernels contract
    an expression and a one-ulp difference would be amplified (noise octaves)."""
    with np.errstate(all="ignore"):
        return (np.asarray(a, np.float64) * np.asarray(b, np.float64)
                + np.asarray(c, np.float64)).astype(np.float32)


def saturate(x: np.ndarray) -> np.ndarray:
    """Clamp to [0, 1] (fminf/fmaxf: a NaN becomes 0)."""
    return np.fmin(np.fmax(f32(x), F32(0)), F32(1))


def mix(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Cycles' mix(a, b, t) = a + t * (b - a)."""
    return a + t * (b - a)


def smoothstep(e0: object, e1: object, x: np.ndarray) -> np.ndarray:
    """Cycles' smoothstep: 0 below e0, 1 from e1 on, the cubic between."""
    e0, e1, x = f32(e0), f32(e1), f32(x)
    with np.errstate(all="ignore"):
        t = (x - e0) / (e1 - e0)
        r = (F32(3) - F32(2) * t) * (t * t)
    return np.where(x < e0, F32(0), np.where(x >= e1, F32(1), r)).astype(np.float32)


def errstate():
    """numpy error state for kernels: overflow/invalid are expected and handled."""
    return np.errstate(all="ignore")


def join(parts: Iterable[str]) -> str:
    """Join GLSL snippets."""
    return "\n".join(parts)


# GLSL helpers shared by many ops (hosted by the `math` LibFunc, which every user
# lists in glsl_deps so that they are defined once).
GLSL_COMMON = """
const float LS_FLT_MAX = 3.4028234663852886e+38;
const float LS_FLT_EPSILON = 1.1920928955078125e-07;
const float LS_PI = 3.1415927410125732;
float ls_safe_divide(float a, float b) { return (b != 0.0) ? a / b : 0.0; }
vec2 ls_safe_divide(vec2 a, vec2 b) {
  return vec2(ls_safe_divide(a.x, b.x), ls_safe_divide(a.y, b.y));
}
vec3 ls_safe_divide(vec3 a, vec3 b) {
  return vec3(ls_safe_divide(a.x, b.x), ls_safe_divide(a.y, b.y), ls_safe_divide(a.z, b.z));
}
vec4 ls_safe_divide(vec4 a, vec4 b) {
  return vec4(ls_safe_divide(a.xyz, b.xyz), ls_safe_divide(a.w, b.w));
}
vec3 ls_safe_divide(vec3 a, float b) { return (b != 0.0) ? a / b : vec3(0.0); }
vec4 ls_safe_divide(vec4 a, float b) { return (b != 0.0) ? a / b : vec4(0.0); }
float ls_dot(vec3 a, vec3 b) { return (a.x * b.x + a.y * b.y) + a.z * b.z; }
float ls_len(vec3 a) { return sqrt(ls_dot(a, a)); }
vec3 ls_safe_normalize(vec3 a) { float t = ls_len(a); return (t != 0.0) ? a / t : a; }
float ls_saturate(float x) { return clamp(x, 0.0, 1.0); }
vec3 ls_saturate(vec3 x) { return clamp(x, vec3(0.0), vec3(1.0)); }
float ls_smoothstep(float e0, float e1, float x) {
  if (x < e0) return 0.0;
  if (x >= e1) return 1.0;
  float t = (x - e0) / (e1 - e0);
  return (3.0 - 2.0 * t) * (t * t);
}
float ls_fmod(float a, float b) { return a - b * trunc(a / b); }
float ls_safe_modulo(float a, float b) { return (b != 0.0) ? ls_fmod(a, b) : 0.0; }
float ls_wrapf(float value, float vmax, float vmin) {
  float range = vmax - vmin;
  return (range != 0.0) ? value - (range * floor((value - vmin) / range)) : vmin;
}
float ls_compatible_signf(float f) { return (f == 0.0) ? 0.0 : ((f < 0.0) ? -1.0 : 1.0); }
float ls_powf(float x, float y) {
  /* Cycles' compatible_powf (GLSL pow is undefined for x < 0 and for x == 0). */
  if (y == 0.0) return 1.0;
  if (x == 1.0) return 1.0;
  if (x < 0.0) {
    float r = pow(-x, y);
    return (ls_fmod(-y, 2.0) == 0.0) ? r : -r;
  }
  if (x == 0.0) return 0.0;
  return pow(x, y);
}
float ls_safe_powf(float a, float b) {
  float bi = (abs(b) < 2147483648.0) ? trunc(b) : -2147483648.0;
  if (a < 0.0 && b != bi) return 0.0;
  return ls_powf(a, b);
}
"""
