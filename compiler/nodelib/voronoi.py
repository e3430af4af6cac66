"""Voronoi texture (Cycles' node_voronoi_texture.h of Blender 4.x/5.0: fractal Voronoi
with detail/roughness/lacunarity/normalize).

LibFunc
-------
``tex_voronoi(vector, w, scale, detail, roughness, lacunarity, smoothness, exponent,
randomness, dimensions, feature, distance, normalize) -> (distance, color, position, w,
radius)``
    ShaderNodeTexVoronoi; inputs in socket order; ``dimensions`` 1..4,
    ``feature = VORONOI_FEATURES[node.feature]``, the setting ``distance`` (the metric, named
    like the node property) ``= VORONOI_METRICS[node.distance]``,
    ``normalize = int(node.normalize)``.  Outputs the node does not have for a feature are 0
    (Distance to Edge writes only ``distance``, N-Sphere Radius only ``radius``; Position is
    (x, y, 0) in 2D and 0 in 1D; W is 0 in 2D/3D).  The Vector input must be connected
    explicitly (Blender's default is Generated coordinates).

Feature points come from Blender 5.0's hashes of the cell coordinates (the float hashes
of textures_noise in 1D, integer PCG hashes in 2D-4D), so cells and colours agree with
Cycles exactly; distances agree to float32 rounding.
"""

from __future__ import annotations

import itertools

import numpy as np

from . import LibFunc, register
from ._util import (F32, FLT_MAX, batch_size, const_int, errstate, fma32, out_scal, out_vec,
                    safe_divide, scal, smoothstep, stack3, vec)
from .textures_noise import hash_float_to_float, hash_to_float3, hash_to_vecn

VORONOI_FEATURES: dict[str, int] = {"F1": 0, "F2": 1, "SMOOTH_F1": 2, "DISTANCE_TO_EDGE": 3,
                                    "N_SPHERE_RADIUS": 4}
VORONOI_METRICS: dict[str, int] = {"EUCLIDEAN": 0, "MANHATTAN": 1, "CHEBYCHEV": 2,
                                   "MINKOWSKI": 3}


def _offsets(dims: int, reach: int) -> np.ndarray:
    """Cell offsets in Cycles' loop order (x fastest), shape (K, dims) float32."""
    rng = range(-reach, reach + 1)
    combos = [c[::-1] for c in itertools.product(rng, repeat=dims)]
    return np.array(combos, dtype=np.float32)


_OFF1 = {d: _offsets(d, 1) for d in (1, 2, 3, 4)}
_OFF2 = {d: _offsets(d, 2) for d in (1, 2, 3, 4)}


def _distance(a: np.ndarray, b: np.ndarray, metric: int, exponent: np.ndarray) -> np.ndarray:
    """voronoi_distance over the last axis (a, b: (..., dims))."""
    d = a - b
    dims = d.shape[-1]
    with errstate():
        if dims == 1:
            return np.abs(d[..., 0])
        if metric == 0:
            s = d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]
            for k in range(2, dims):
                s = s + d[..., k] * d[..., k]
            return np.sqrt(s)
        ad = np.abs(d)
        if metric == 1:
            s = ad[..., 0] + ad[..., 1]
            for k in range(2, dims):
                s = s + ad[..., k]
            return s
        if metric == 2:
            return np.max(ad, axis=-1)
        e = exponent
        s = np.power(ad[..., 0], e) + np.power(ad[..., 1], e)
        for k in range(2, dims):
            s = s + np.power(ad[..., k], e)
        return np.power(s, F32(1) / e)


def _euclid(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return _distance(a, b, 0, np.ones(1, np.float32))


# Blender 5.0 hashes 2D-4D Voronoi cells as integers with the PCG hashes of Jarzynski and
# Olano ("Hash Functions for GPU Rendering", JCGT 2020) on signed ints (arithmetic
# shift), mapped to [0, 1] by the low 31 bits; 1D keeps the float hashes.  (Found by
# matching renders: the float hashes of 4.0 do not reproduce 5.0's cells.)
_M = np.uint32(1664525)
_A = np.uint32(1013904223)
_INV31 = F32(1.0 / 2147483648.0)


def _sar16(v: np.ndarray) -> np.ndarray:
    return (v.view(np.int32) >> np.int32(16)).view(np.uint32)


def pcg2d(x: np.ndarray, y: np.ndarray) -> list[np.ndarray]:
    """Blender's hash_pcg2d_i on int32 arrays (uint32 results)."""
    x, y = (np.ascontiguousarray(a, dtype=np.int32).view(np.uint32) for a in (x, y))
    x = x * _M + _A
    y = y * _M + _A
    x = x + y * _M
    y = y + x * _M
    x = x ^ _sar16(x)
    y = y ^ _sar16(y)
    x = x + y * _M
    y = y + x * _M
    return [x, y]


def pcg3d(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> list[np.ndarray]:
    """Blender's hash_pcg3d_i."""
    x, y, z = (np.ascontiguousarray(a, dtype=np.int32).view(np.uint32) for a in (x, y, z))
    x, y, z = x * _M + _A, y * _M + _A, z * _M + _A
    x = x + y * z
    y = y + z * x
    z = z + x * y
    x, y, z = x ^ _sar16(x), y ^ _sar16(y), z ^ _sar16(z)
    x = x + y * z
    y = y + z * x
    z = z + x * y
    return [x, y, z]


def pcg4d(x: np.ndarray, y: np.ndarray, z: np.ndarray, w: np.ndarray) -> list[np.ndarray]:
    """Blender's hash_pcg4d_i."""
    x, y, z, w = (np.ascontiguousarray(a, dtype=np.int32).view(np.uint32)
                  for a in (x, y, z, w))
    x, y, z, w = x * _M + _A, y * _M + _A, z * _M + _A, w * _M + _A
    x = x + y * w
    y = y + z * x
    z = z + x * y
    w = w + y * z
    x, y, z, w = x ^ _sar16(x), y ^ _sar16(y), z ^ _sar16(z), w ^ _sar16(w)
    x = x + y * w
    y = y + z * x
    z = z + x * y
    w = w + y * z
    return [x, y, z, w]


def _u31(h: np.ndarray) -> np.ndarray:
    return (h & np.uint32(0x7FFFFFFF)).astype(np.float32) * _INV31


def _int_cells(cells: np.ndarray) -> list[np.ndarray]:
    return [cells[..., k].astype(np.int32) for k in range(cells.shape[-1])]


def cell_point_hash(cells: np.ndarray) -> np.ndarray:
    """The random point of each cell (..., dims) in [0, 1]^dims."""
    dims = cells.shape[-1]
    if dims == 1:
        return np.stack(hash_to_vecn([cells[..., 0]]), axis=-1)
    c = _int_cells(cells)
    h = {2: pcg2d, 3: pcg3d, 4: pcg4d}[dims](*c)
    return np.stack([_u31(x) for x in h], axis=-1)


def cell_color_hash(cells: np.ndarray) -> np.ndarray:
    """The colour of each cell (..., dims) -> (..., 3)."""
    dims = cells.shape[-1]
    if dims == 1:
        flat = cells.reshape(-1, 1)
        return hash_to_float3([flat[:, 0]]).reshape(cells.shape[:-1] + (3,))
    c = _int_cells(cells)
    if dims == 2:
        h = pcg3d(c[0], c[1], np.zeros_like(c[0]))
    elif dims == 3:
        h = pcg3d(*c)
    else:
        h = pcg4d(*c)[:3]
    return np.stack([_u31(x) for x in h], axis=-1)


def _points(cell: np.ndarray, offs: np.ndarray, rnd: np.ndarray) -> np.ndarray:
    """Feature points of the cells cell + offs (K, N, dims), relative to ``cell``."""
    cells = cell[None, :, :] + offs[:, None, :]
    return offs[:, None, :] + cell_point_hash(cells) * rnd[None, :, None]


def _color(cells: np.ndarray) -> np.ndarray:
    """Cell colours of cells (..., dims) -> (..., 3)."""
    return cell_color_hash(cells)


def _take(a: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """a[idx[j], j] for a of shape (K, N, ...)."""
    return a[idx, np.arange(a.shape[1])]


def _as4(p: np.ndarray) -> np.ndarray:
    """Cycles' float4 position of an octave: 1D goes to w, 2D/3D fill x, y(, z)."""
    n, d = p.shape
    out = np.zeros((n, 4), np.float32)
    if d == 1:
        out[:, 3] = p[:, 0]
    else:
        out[:, :d] = p
    return out


def voronoi_f1(coord, metric, exponent, rnd):
    """(distance, color, position4) of the nearest feature point."""
    cell = np.floor(coord)
    local = coord - cell
    offs = _OFF1[coord.shape[1]]
    pts = _points(cell, offs, rnd)
    dist = _distance(pts, local[None], metric, exponent)
    idx = np.argmin(dist, axis=0)  # first minimum: the loop's strict '<'
    best = _take(pts, idx)
    return (_take(dist, idx), _color(cell + offs[idx]), _as4(best + cell))


def voronoi_f2(coord, metric, exponent, rnd):
    """(distance, color, position4) of the second-nearest feature point."""
    cell = np.floor(coord)
    local = coord - cell
    offs = _OFF1[coord.shape[1]]
    pts = _points(cell, offs, rnd)
    dist = _distance(pts, local[None], metric, exponent)
    order = np.argsort(dist, axis=0, kind="stable")
    idx = order[1]
    return (_take(dist, idx), _color(cell + offs[idx]), _as4(_take(pts, idx) + cell))


def voronoi_smooth_f1(coord, metric, exponent, rnd, smoothness):
    """(distance, color, position4) of the smooth F1 blend over 5^d cells."""
    cell = np.floor(coord)
    local = coord - cell
    dims = coord.shape[1]
    offs = _OFF2[dims]
    pts = _points(cell, offs, rnd)
    dist = _distance(pts, local[None], metric, exponent)
    n = coord.shape[0]
    cols = _color(cell[None] + offs[:, None, :])
    sd = np.zeros(n, np.float32)
    sc = np.zeros((n, 3), np.float32)
    sp = np.zeros((n, dims), np.float32)
    with errstate():
        for k in range(offs.shape[0]):
            d = dist[k]
            if k == 0:
                h = np.ones(n, np.float32)
            else:
                h = smoothstep(F32(0), F32(1), F32(0.5) + F32(0.5) * (sd - d) / smoothness)
            corr = smoothness * h * (F32(1) - h)
            sd = fma32(h, d - sd, sd) - corr
            corr = corr / (F32(1) + F32(3) * smoothness)
            sc = fma32(h[:, None], cols[k] - sc, sc) - corr[:, None]
            sp = fma32(h[:, None], pts[k] - sp, sp) - corr[:, None]
    return sd, sc, _as4(cell + sp)


def voronoi_distance_to_edge(coord, rnd):
    """Distance to the nearest cell edge (Euclidean)."""
    dims = coord.shape[1]
    cell = np.floor(coord)
    local = coord - cell
    if dims == 1:
        c, lp = cell[:, 0], local[:, 0]
        mid = hash_float_to_float(c) * rnd
        left = F32(-1) + hash_float_to_float(c - F32(1)) * rnd
        right = F32(1) + hash_float_to_float(c + F32(1)) * rnd
        dl = np.abs((mid + left) / F32(2) - lp)
        dr = np.abs((mid + right) / F32(2) - lp)
        return np.fmin(dl, dr)
    offs = _OFF1[dims]
    vtp = _points(cell, offs, rnd) - local[None]
    sq = _dot(vtp, vtp)
    idx = np.argmin(sq, axis=0)
    vc = _take(vtp, idx)
    perp = vtp - vc[None]
    pp = _dot(perp, perp)
    with errstate():
        nrm = perp / np.sqrt(pp)[..., None]
        de = _dot((vc[None] + vtp) / F32(2), nrm)
    de = np.where(pp > F32(0.0001), de, F32(FLT_MAX))
    return np.min(de, axis=0)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    s = a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]
    for k in range(2, a.shape[-1]):
        s = s + a[..., k] * b[..., k]
    return s


def voronoi_n_sphere_radius(coord, rnd):
    """Half the distance from the nearest feature point to its nearest neighbour."""
    dims = coord.shape[1]
    cell = np.floor(coord)
    local = coord - cell
    offs = _OFF1[dims]
    pts = _points(cell, offs, rnd)
    dist = _euclid(pts, local[None])
    idx = np.argmin(dist, axis=0)
    closest = _take(pts, idx)
    closest_off = offs[idx]
    others = offs[np.any(offs != 0, axis=1)]
    cells = cell[None] + others[:, None, :] + closest_off[None]
    h = cell_point_hash(cells)
    pp = (others[:, None, :] + closest_off[None]) + h * rnd[None, :, None]
    d2 = _euclid(closest[None], pp)
    j = np.argmin(d2, axis=0)
    return _euclid(_take(pp, j), closest) / F32(2)


def _lerp(a, b, t):
    return fma32(t, b - a, a)


def fractal_voronoi_x_fx(coord, feature, metric, prm):
    """Cycles' fractal_voronoi_x_fx over per-element parameters."""
    detail, rough, lac, smooth, expo, rnd, maxd = (prm[k] for k in (
        "detail", "roughness", "lacunarity", "smoothness", "exponent", "randomness",
        "max_distance"))
    n = coord.shape[0]
    amp = np.ones(n, np.float32)
    max_amp = np.zeros(n, np.float32)
    scale = np.ones(n, np.float32)
    o_d = np.zeros(n, np.float32)
    o_c = np.zeros((n, 3), np.float32)
    o_p = np.zeros((n, 4), np.float32)
    zero = (detail == 0) | (rough == 0)
    top = np.ceil(detail)
    done = np.zeros(n, bool)
    rem = detail - np.floor(detail)
    with errstate():
        for i in range(int(np.max(top)) + 1 if n else 1):
            act = (F32(i) <= top) & ~done
            if not np.any(act):
                break
            c = coord * scale[:, None]
            if feature == VORONOI_FEATURES["F2"]:
                d, col, pos = voronoi_f2(c, metric, expo, rnd)
            elif feature == VORONOI_FEATURES["SMOOTH_F1"]:
                d, col, pos = voronoi_f1(c, metric, expo, rnd)
                if np.any(smooth != 0):
                    sd, scol, spos = voronoi_smooth_f1(c, metric, expo, rnd,
                                                       np.where(smooth != 0, smooth, F32(1)))
                    s = smooth != 0
                    d, col, pos = (np.where(s, sd, d), np.where(s[:, None], scol, col),
                                   np.where(s[:, None], spos, pos))
            else:
                d, col, pos = voronoi_f1(c, metric, expo, rnd)
            zi = act & zero
            o_d = np.where(zi, d, o_d)
            o_c = np.where(zi[:, None], col, o_c)
            o_p = np.where(zi[:, None], pos, o_p)
            max_amp = np.where(zi, F32(1), max_amp)
            nor = act & ~zero & (F32(i) <= detail)
            ps = pos / scale[:, None]
            max_amp = np.where(nor, max_amp + amp, max_amp)
            o_d = np.where(nor, fma32(d, amp, o_d), o_d)
            o_c = np.where(nor[:, None], fma32(col, amp[:, None], o_c), o_c)
            o_p = np.where(nor[:, None], _lerp(o_p, ps, amp[:, None]), o_p)
            last = act & ~zero & (F32(i) > detail) & (rem != 0)
            r1 = rem[:, None]
            max_amp = np.where(last, _lerp(max_amp, max_amp + amp, rem), max_amp)
            o_d = np.where(last, _lerp(o_d, fma32(d, amp, o_d), rem), o_d)
            o_c = np.where(last[:, None], _lerp(o_c, fma32(col, amp[:, None], o_c), r1), o_c)
            o_p = np.where(last[:, None], _lerp(o_p, _lerp(o_p, ps, amp[:, None]), r1), o_p)
            scale = np.where(nor, scale * lac, scale)
            amp = np.where(nor, amp * rough, amp)
            done |= zi
        if prm["normalize"]:
            o_d = o_d / (max_amp * maxd)
            o_c = o_c / max_amp[:, None]
    o_p = safe_divide(o_p, prm["scale"][:, None])
    return o_d, o_c, o_p


def fractal_voronoi_distance_to_edge(coord, prm):
    """Cycles' fractal_voronoi_distance_to_edge."""
    detail, rough, lac, rnd, maxd = (prm[k] for k in (
        "detail", "roughness", "lacunarity", "randomness", "max_distance"))
    n = coord.shape[0]
    amp = np.ones(n, np.float32)
    max_amp = maxd.copy()
    scale = np.ones(n, np.float32)
    dist = np.full(n, 8.0, np.float32)
    zero = (detail == 0) | (rough == 0)
    top = np.ceil(detail)
    done = np.zeros(n, bool)
    rem = detail - np.floor(detail)
    with errstate():
        for i in range(int(np.max(top)) + 1 if n else 1):
            act = (F32(i) <= top) & ~done
            if not np.any(act):
                break
            od = voronoi_distance_to_edge(coord * scale[:, None], rnd)
            zi = act & zero
            dist = np.where(zi, od, dist)
            nor = act & ~zero & (F32(i) <= detail)
            max_amp = np.where(nor, _lerp(max_amp, maxd / scale, amp), max_amp)
            dist = np.where(nor, _lerp(dist, np.fmin(dist, od / scale), amp), dist)
            last = act & ~zero & (F32(i) > detail) & (rem != 0)
            la = _lerp(max_amp, maxd / scale, amp)
            max_amp = np.where(last, _lerp(max_amp, la, rem), max_amp)
            ld = _lerp(dist, np.fmin(dist, od / scale), amp)
            dist = np.where(last, _lerp(dist, np.fmin(dist, ld), rem), dist)
            scale = np.where(nor, scale * lac, scale)
            amp = np.where(nor, amp * rough, amp)
            done |= zi
        if prm["normalize"]:
            dist = dist / max_amp
    return dist


def tex_voronoi_np(vector, w, scale, detail, roughness, lacunarity, smoothness, exponent,
                   randomness, dimensions, feature, distance, normalize):
    """numpy definition of ``tex_voronoi`` (svm_node_tex_voronoi)."""
    v = vec(vector)
    sc = [scal(x) for x in (w, scale, detail, roughness, lacunarity, smoothness, exponent,
                            randomness)]
    n = batch_size(v, *sc)
    v = np.broadcast_to(v, (n, 3))
    w, s, det, rough, lac, smooth, expo, rnd = (np.broadcast_to(x, (n,)).copy() for x in sc)
    dims = const_int(dimensions, "dimensions")
    feat = const_int(feature, "feature")
    met = const_int(distance, "distance")
    prm = {
        "scale": s, "detail": np.clip(det, F32(0), F32(15)),
        "roughness": np.clip(rough, F32(0), F32(1)), "lacunarity": lac,
        "smoothness": np.clip(smooth / F32(2), F32(0), F32(0.5)), "exponent": expo,
        "randomness": np.clip(rnd, F32(0), F32(1)), "normalize": bool(const_int(normalize)),
    }
    v = v * s[:, None]
    w = w * s
    coord = {1: w[:, None], 2: v[:, :2], 3: v, 4: np.concatenate([v, w[:, None]], 1)}[dims]
    coord = np.ascontiguousarray(coord, dtype=np.float32)
    z1, z3 = np.zeros(n, np.float32), np.zeros((n, 3), np.float32)
    half = F32(0.5) + F32(0.5) * prm["randomness"]
    with errstate():
        if feat == VORONOI_FEATURES["DISTANCE_TO_EDGE"]:
            prm["max_distance"] = half
            d = fractal_voronoi_distance_to_edge(coord, prm)
            return out_scal(d, n), z3, z3, z1, z1
        if feat == VORONOI_FEATURES["N_SPHERE_RADIUS"]:
            r = voronoi_n_sphere_radius(coord, prm["randomness"])
            return z1, z3, z3, z1, out_scal(r, n)
        corner = np.repeat(half[:, None], dims, axis=1)
        maxd = _distance(np.zeros_like(corner), corner, met, prm["exponent"])
        if feat == VORONOI_FEATURES["F2"]:
            maxd = maxd * F32(2)
        prm["max_distance"] = maxd
        d, col, pos = fractal_voronoi_x_fx(coord, feat, met, prm)
    position = {1: z3, 2: stack3(pos[:, 0], pos[:, 1], z1), 3: pos[:, :3], 4: pos[:, :3]}[dims]
    w_out = pos[:, 3] if dims in (1, 4) else z1
    return out_scal(d, n), out_vec(col, n), out_vec(position, n), out_scal(w_out, n), z1


# ---------------------------------------------------------------------------- GLSL
# Written once over vec4 with the dimension count as a parameter (see textures_noise for
# why); components beyond `dims` stay 0 and are never hashed.
_GLSL = """
ivec2 ls_pcg2d(ivec2 v) {
  v = v * 1664525 + 1013904223;
  v.x += v.y * 1664525;
  v.y += v.x * 1664525;
  v = v ^ (v >> 16);
  v.x += v.y * 1664525;
  v.y += v.x * 1664525;
  return v;
}
ivec3 ls_pcg3d(ivec3 v) {
  v = v * 1664525 + 1013904223;
  v.x += v.y * v.z; v.y += v.z * v.x; v.z += v.x * v.y;
  v = v ^ (v >> 16);
  v.x += v.y * v.z; v.y += v.z * v.x; v.z += v.x * v.y;
  return v;
}
ivec4 ls_pcg4d(ivec4 v) {
  v = v * 1664525 + 1013904223;
  v.x += v.y * v.w; v.y += v.z * v.x; v.z += v.x * v.y; v.w += v.y * v.z;
  v = v ^ (v >> 16);
  v.x += v.y * v.w; v.y += v.z * v.x; v.z += v.x * v.y; v.w += v.y * v.z;
  return v;
}
vec4 ls_u31(ivec4 h) { return vec4(h & 0x7fffffff) * (1.0 / 2147483648.0); }
vec4 ls_vhash(vec4 c, int dims) {
  if (dims == 1) return vec4(ls_hash_fn(c.x), 0.0, 0.0, 0.0);
  ivec4 i = ivec4(c);
  if (dims == 2) return vec4(ls_u31(ivec4(ls_pcg2d(i.xy), 0, 0)).xy, 0.0, 0.0);
  if (dims == 3) return vec4(ls_u31(ivec4(ls_pcg3d(i.xyz), 0)).xyz, 0.0);
  return ls_u31(ls_pcg4d(i));
}
vec3 ls_vcolor(vec4 c, int dims) {
  if (dims == 1) return ls_hash_f3(c.x);
  ivec4 i = ivec4(c);
  if (dims == 2) return ls_u31(ivec4(ls_pcg3d(ivec3(i.xy, 0)), 0)).xyz;
  if (dims == 3) return ls_u31(ivec4(ls_pcg3d(i.xyz), 0)).xyz;
  return ls_u31(ls_pcg4d(i)).xyz;
}
float ls_vpow(float x, float e) { return (x == 0.0) ? 0.0 : pow(x, e); }
float ls_vdist(vec4 a, vec4 b, int dims, int metric, float e) {
  vec4 d = a - b;
  if (dims == 1) return abs(d.x);
  if (metric == 0) {
    float s = d.x * d.x + d.y * d.y;
    for (int k = 2; k < dims; k++) s += d[k] * d[k];
    return sqrt(s);
  }
  vec4 ad = abs(d);
  if (metric == 1) {
    float s = ad.x + ad.y;
    for (int k = 2; k < dims; k++) s += ad[k];
    return s;
  }
  if (metric == 2) {
    float s = max(ad.x, ad.y);
    for (int k = 2; k < dims; k++) s = max(s, ad[k]);
    return s;
  }
  float s = ls_vpow(ad.x, e) + ls_vpow(ad.y, e);
  for (int k = 2; k < dims; k++) s += ls_vpow(ad[k], e);
  return ls_vpow(s, 1.0 / e);
}
float ls_vdot(vec4 a, vec4 b, int dims) {
  float s = a.x * b.x + a.y * b.y;
  for (int k = 2; k < dims; k++) s += a[k] * b[k];
  return s;
}
/* Cell offset number k of (2 r + 1)^dims, x fastest, as in Cycles' nested loops. */
vec4 ls_voff(int k, int dims, int r) {
  int side = 2 * r + 1;
  vec4 o = vec4(0.0);
  for (int a = 0; a < dims; a++) { o[a] = float(k % side - r); k /= side; }
  return o;
}
int ls_vcount(int dims, int r) {
  int side = 2 * r + 1, n = 1;
  for (int a = 0; a < dims; a++) n *= side;
  return n;
}
vec4 ls_as4(vec4 p, int dims) { return (dims == 1) ? vec4(0.0, 0.0, 0.0, p.x) : p; }
/* F1 (second == false) or F2 (second == true): distance, colour, float4 position. */
void ls_voronoi_fn(vec4 coord, int dims, int metric, float e, float rnd, bool second,
                   out float dist, out vec3 color, out vec4 pos) {
  vec4 cell = floor(coord);
  vec4 local = coord - cell;
  float d1 = LS_FLT_MAX, d2 = LS_FLT_MAX;
  vec4 o1 = vec4(0.0), o2 = vec4(0.0), p1 = vec4(0.0), p2 = vec4(0.0);
  int n = ls_vcount(dims, 1);
  for (int k = 0; k < n; k++) {
    vec4 off = ls_voff(k, dims, 1);
    vec4 pp = off + ls_vhash(cell + off, dims) * rnd;
    float d = ls_vdist(pp, local, dims, metric, e);
    if (d < d1) { d2 = d1; o2 = o1; p2 = p1; d1 = d; o1 = off; p1 = pp; }
    else if (d < d2) { d2 = d; o2 = off; p2 = pp; }
  }
  if (second) { d1 = d2; o1 = o2; p1 = p2; }
  dist = d1;
  color = ls_vcolor(cell + o1, dims);
  pos = ls_as4(p1 + cell, dims);
}
void ls_voronoi_smooth_f1(vec4 coord, int dims, int metric, float e, float rnd, float sm,
                          out float dist, out vec3 color, out vec4 pos) {
  vec4 cell = floor(coord);
  vec4 local = coord - cell;
  float sd = 0.0, h = -1.0;
  vec3 sc = vec3(0.0);
  vec4 sp = vec4(0.0);
  int n = ls_vcount(dims, 2);
  for (int k = 0; k < n; k++) {
    vec4 off = ls_voff(k, dims, 2);
    vec4 pp = off + ls_vhash(cell + off, dims) * rnd;
    float d = ls_vdist(pp, local, dims, metric, e);
    h = (h == -1.0) ? 1.0 : ls_smoothstep(0.0, 1.0, 0.5 + 0.5 * (sd - d) / sm);
    float corr = sm * h * (1.0 - h);
    sd = fma(h, d - sd, sd) - corr;
    corr /= 1.0 + 3.0 * sm;
    vec3 cc = ls_vcolor(cell + off, dims);
    sc = fma(vec3(h), cc - sc, sc) - corr;
    sp = fma(vec4(h), pp - sp, sp) - corr;
  }
  dist = sd;
  color = sc;
  /* Components beyond dims carry -corr sums: never output. */
  pos = ls_as4(cell + sp, dims);
}
float ls_voronoi_edge(vec4 coord, int dims, float rnd) {
  vec4 cell = floor(coord);
  vec4 local = coord - cell;
  if (dims == 1) {
    float c = cell.x, lp = local.x;
    float mid = ls_hash_f(c) * rnd;
    float left = -1.0 + ls_hash_f(c - 1.0) * rnd;
    float right = 1.0 + ls_hash_f(c + 1.0) * rnd;
    return min(abs((mid + left) / 2.0 - lp), abs((mid + right) / 2.0 - lp));
  }
  int n = ls_vcount(dims, 1);
  vec4 vc = vec4(0.0);
  float md = LS_FLT_MAX;
  for (int k = 0; k < n; k++) {
    vec4 off = ls_voff(k, dims, 1);
    vec4 v = off + ls_vhash(cell + off, dims) * rnd - local;
    float d = ls_vdot(v, v, dims);
    if (d < md) { md = d; vc = v; }
  }
  md = LS_FLT_MAX;
  for (int k = 0; k < n; k++) {
    vec4 off = ls_voff(k, dims, 1);
    vec4 v = off + ls_vhash(cell + off, dims) * rnd - local;
    vec4 perp = v - vc;
    float pp = ls_vdot(perp, perp, dims);
    if (pp > 0.0001) md = min(md, ls_vdot((vc + v) / 2.0, perp / sqrt(pp), dims));
  }
  return md;
}
float ls_voronoi_radius(vec4 coord, int dims, float rnd) {
  vec4 cell = floor(coord);
  vec4 local = coord - cell;
  int n = ls_vcount(dims, 1);
  vec4 cp = vec4(0.0), co = vec4(0.0);
  float md = LS_FLT_MAX;
  for (int k = 0; k < n; k++) {
    vec4 off = ls_voff(k, dims, 1);
    vec4 pp = off + ls_vhash(cell + off, dims) * rnd;
    float d = ls_vdist(pp, local, dims, 0, 1.0);
    if (d < md) { md = d; cp = pp; co = off; }
  }
  md = LS_FLT_MAX;
  vec4 cc = vec4(0.0);
  for (int k = 0; k < n; k++) {
    vec4 off = ls_voff(k, dims, 1);
    if (off == vec4(0.0)) continue;
    off += co;
    vec4 pp = off + ls_vhash(cell + off, dims) * rnd;
    float d = ls_vdist(cp, pp, dims, 0, 1.0);
    if (d < md) { md = d; cc = pp; }
  }
  return ls_vdist(cc, cp, dims, 0, 1.0) / 2.0;
}
void tex_voronoi(in vec3 vector, in float w, in float scale, in float detail,
                 in float roughness, in float lacunarity, in float smoothness,
                 in float exponent, in float randomness, in int dimensions, in int feature,
                 in int metric, in int normalize, out float distance, out vec3 color,
                 out vec3 position, out float w_out, out float radius) {
  int dims = dimensions;
  detail = clamp(detail, 0.0, 15.0);
  roughness = clamp(roughness, 0.0, 1.0);
  randomness = clamp(randomness, 0.0, 1.0);
  float sm = clamp(smoothness / 2.0, 0.0, 0.5);
  vector *= scale;
  w *= scale;
  vec4 coord = (dims == 1) ? vec4(w, 0.0, 0.0, 0.0) : (dims == 2) ? vec4(vector.xy, 0.0, 0.0)
             : (dims == 3) ? vec4(vector, 0.0) : vec4(vector, w);
  distance = 0.0; color = vec3(0.0); position = vec3(0.0); w_out = 0.0; radius = 0.0;
  float half_ = 0.5 + 0.5 * randomness;
  if (feature == 4) { radius = ls_voronoi_radius(coord, dims, randomness); return; }
  bool zero_input = detail == 0.0 || roughness == 0.0;
  float amp = 1.0, oscale = 1.0;
  int top = int(ceil(detail));
  float rem = detail - floor(detail);
  if (feature == 3) {
    float maxd = half_;
    float max_amp = maxd, dist = 8.0;
    for (int i = 0; i <= top; i++) {
      float od = ls_voronoi_edge(coord * oscale, dims, randomness);
      if (zero_input) { dist = od; break; }
      if (float(i) <= detail) {
        max_amp = fma(amp, maxd / oscale - max_amp, max_amp);
        dist = fma(amp, min(dist, od / oscale) - dist, dist);
        oscale *= lacunarity;
        amp *= roughness;
      } else if (rem != 0.0) {
        float la = fma(amp, maxd / oscale - max_amp, max_amp);
        max_amp = fma(rem, la - max_amp, max_amp);
        float ld = fma(amp, min(dist, od / oscale) - dist, dist);
        dist = fma(rem, min(dist, ld) - dist, dist);
      }
    }
    distance = (normalize != 0) ? dist / max_amp : dist;
    return;
  }
  vec4 corner = vec4(half_, (dims > 1) ? half_ : 0.0, (dims > 2) ? half_ : 0.0,
                     (dims > 3) ? half_ : 0.0);
  float maxd = ls_vdist(vec4(0.0), corner, dims, metric, exponent);
  if (feature == 1) maxd *= 2.0;
  float max_amp = 0.0, od = 0.0;
  vec3 oc = vec3(0.0);
  vec4 op = vec4(0.0);
  for (int i = 0; i <= top; i++) {
    float d; vec3 c; vec4 p;
    vec4 q = coord * oscale;
    if (feature == 2 && sm != 0.0)
      ls_voronoi_smooth_f1(q, dims, metric, exponent, randomness, sm, d, c, p);
    else ls_voronoi_fn(q, dims, metric, exponent, randomness, feature == 1, d, c, p);
    if (zero_input) { max_amp = 1.0; od = d; oc = c; op = p; break; }
    if (float(i) <= detail) {
      max_amp += amp;
      od = fma(d, amp, od);
      oc = fma(c, vec3(amp), oc);
      op = fma(vec4(amp), p / oscale - op, op);
      oscale *= lacunarity;
      amp *= roughness;
    } else if (rem != 0.0) {
      max_amp = fma(rem, (max_amp + amp) - max_amp, max_amp);
      od = fma(rem, fma(d, amp, od) - od, od);
      oc = fma(vec3(rem), fma(c, vec3(amp), oc) - oc, oc);
      op = fma(vec4(rem), fma(vec4(amp), p / oscale - op, op) - op, op);
    }
  }
  if (normalize != 0) { od /= max_amp * maxd; oc /= max_amp; }
  op = ls_safe_divide(op, scale);
  distance = od;
  color = oc;
  if (dims == 2) position = vec3(op.xy, 0.0);
  else if (dims >= 3) position = op.xyz;
  if (dims == 1 || dims == 4) w_out = op.w;
}
"""

register(LibFunc(
    name="tex_voronoi",
    params=(("vector", "vec3"), ("w", "float"), ("scale", "float"), ("detail", "float"),
            ("roughness", "float"), ("lacunarity", "float"), ("smoothness", "float"),
            ("exponent", "float"), ("randomness", "float"), ("dimensions", "int"),
            ("feature", "int"), ("distance", "int"), ("normalize", "int")),
    outputs=(("distance", "float"), ("color", "color"), ("position", "vec3"), ("w", "float"),
             ("radius", "float")),
    numpy=tex_voronoi_np,
    glsl=_GLSL,
    glsl_deps=("tex_white_noise", "math"),
    doc="ShaderNodeTexVoronoi: dimensions 1..4, feature = VORONOI_FEATURES[node.feature], "
        "distance = VORONOI_METRICS[node.distance], normalize = node.normalize.",
    settings=(("dimensions", (1, 2, 3, 4)), ("feature", tuple(VORONOI_FEATURES.values())),
              ("distance", tuple(VORONOI_METRICS.values())), ("normalize", (0, 1))),
    ranges=(("vector", -2.0, 2.0), ("w", -2.0, 2.0), ("scale", 0.5, 4.0), ("detail", 0.0, 1.5),
            ("roughness", 0.0, 1.0), ("lacunarity", 1.0, 3.0), ("smoothness", 0.0, 1.0),
            ("exponent", 0.25, 4.0), ("randomness", 0.0, 1.0)),
))

__all__ = ["VORONOI_FEATURES", "VORONOI_METRICS", "tex_voronoi_np"]
