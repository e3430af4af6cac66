"""RGB Curves, Vector Curves and Float Curve nodes: Blender's CurveMapping evaluation and
Cycles' 257-entry table lookup.

Two tables are involved, as in Blender + Cycles:

1. Blender's own curve table (BKE curvemap_make_table): Bezier segments between the
   points with AUTO / AUTO_CLAMPED / VECTOR handles (calchandle_curvemap, end handles
   corrected towards their neighbour, segments corrected against loops), each sampled at
   CM_RESOL = 32 points by forward differencing, resampled to CM_TABLE + 1 = 257 equally
   spaced values over [min(clip_min_x, first x), max(clip_max_x, last x)]; evaluation is
   linear interpolation in that table and, outside it, horizontal or extrapolated
   extension along the end handles.  :func:`curvemap_evaluate` implements it.
2. Cycles' sync samples that evaluation at 257 points over [min x, max x] of the curves'
   points and the kernel (svm_node_curves / svm_node_curve) interpolates that table
   linearly, extrapolating linearly when the mapping's extend mode is EXTRAPOLATED.

Factories (each returns and registers a LibFunc with the table baked in):

* ``rgb_curves(mapping) -> rgb_curves_<digest>(fac, color) -> (color)`` for
  ShaderNodeRGBCurve (curves R, G, B applied after the combined curve C);
* ``vector_curves(mapping) -> vector_curves_<digest>(fac, vector) -> (vector)`` for
  ShaderNodeVectorCurve (curves X, Y, Z);
* ``float_curve(mapping) -> float_curve_<digest>(factor, value) -> (value)`` for
  ShaderNodeFloatCurve.

``mapping`` is a :class:`CurveMappingData`: the frontend copies, for each curve, the
points' ``location`` and ``handle_type`` ('AUTO', 'AUTO_CLAMPED', 'VECTOR'), and the
mapping's ``clip_min_x``, ``clip_max_x`` and ``extend`` ('HORIZONTAL', 'EXTRAPOLATED').
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import LIBRARY, LibFunc, register
from ._util import F32, batch_size, f32, out_scal, out_vec, scal, vec
from .ramp import GLSL_LOOKUP, RAMP_TABLE_SIZE, glsl_table, table_digest, table_lookup

CM_RESOL = 32
CM_TABLE = 256
HANDLE_TYPES = ("AUTO", "AUTO_CLAMPED", "VECTOR")


@dataclass(frozen=True)
class CurveData:
    """One CurveMap: points (x, y) in order and their handle types."""

    points: tuple[tuple[float, float], ...]
    handles: tuple[str, ...]


@dataclass(frozen=True)
class CurveMappingData:
    """A CurveMapping as the frontend exports it."""

    curves: tuple[CurveData, ...]
    clip_min_x: float = 0.0
    clip_max_x: float = 1.0
    extend: str = "EXTRAPOLATED"


@dataclass
class CurveTable:
    """Blender's per-curve table: 257 y values over [mintable, maxtable], end slopes."""

    mintable: float
    maxtable: float
    x: np.ndarray
    y: np.ndarray
    ext_in: tuple[float, float]
    ext_out: tuple[float, float]
    extrapolate: bool


# ---------------------------------------------------------------------------- handles
def _len2(v) -> np.float32:
    return F32(np.sqrt(F32(v[0] * v[0] + v[1] * v[1])))


def _calchandle(bez: list[np.ndarray], h: str, prev, nxt) -> None:
    """Blender's calchandle_curvemap on one BezTriple [h1, point, h2] (2D, float32)."""
    p2 = bez[1]
    if prev is None:
        p3 = nxt[1]
        p1 = F32(2) * p2 - p3
    else:
        p1 = prev[1]
    if nxt is None:
        p1 = prev[1]
        p3 = F32(2) * p2 - p1
    else:
        p3 = nxt[1]
    dvec_a = (p2 - p1).astype(np.float32)
    dvec_b = (p3 - p2).astype(np.float32)
    len_a = _len2(dvec_a)
    len_b = _len2(dvec_b)
    if len_a == 0:
        len_a = F32(1)
    if len_b == 0:
        len_b = F32(1)
    if h in ("AUTO", "AUTO_CLAMPED"):
        tvec = (dvec_b / len_b + dvec_a / len_a).astype(np.float32)
        ln = F32(_len2(tvec) * F32(2.5614))
        if ln != 0:
            la = F32(len_a / ln)
            bez[0] = (p2 - tvec * la).astype(np.float32)
            if h == "AUTO_CLAMPED" and prev is not None and nxt is not None:
                yd1 = prev[1][1] - p2[1]
                yd2 = nxt[1][1] - p2[1]
                if (yd1 <= 0 and yd2 <= 0) or (yd1 >= 0 and yd2 >= 0):
                    bez[0][1] = p2[1]
                elif yd1 <= 0:
                    if prev[1][1] > bez[0][1]:
                        bez[0][1] = prev[1][1]
                elif prev[1][1] < bez[0][1]:
                    bez[0][1] = prev[1][1]
            lb = F32(len_b / ln)
            bez[2] = (p2 + tvec * lb).astype(np.float32)
            if h == "AUTO_CLAMPED" and prev is not None and nxt is not None:
                yd1 = prev[1][1] - p2[1]
                yd2 = nxt[1][1] - p2[1]
                if (yd1 <= 0 and yd2 <= 0) or (yd1 >= 0 and yd2 >= 0):
                    bez[2][1] = p2[1]
                elif yd1 <= 0:
                    if nxt[1][1] < bez[2][1]:
                        bez[2][1] = nxt[1][1]
                elif nxt[1][1] > bez[2][1]:
                    bez[2][1] = nxt[1][1]
    if h == "VECTOR":
        bez[0] = (p2 - dvec_a * F32(1.0 / 3.0)).astype(np.float32)
        bez[2] = (p2 + dvec_b * F32(1.0 / 3.0)).astype(np.float32)


def _correct_bezpart(v1, v2, v3, v4) -> None:
    """BKE_fcurve_correct_bezpart: keep handles from overshooting the next key in x."""
    h1 = v1 - v2
    h2 = v4 - v3
    length = v4[0] - v1[0]
    len1 = abs(h1[0])
    len2 = abs(h2[0])
    if len1 + len2 == 0:
        return
    if len1 + len2 > length:
        fac = F32(length / (len1 + len2))
        v2[:] = v1 - fac * h1
        v3[:] = v4 - fac * h2


def _forward_diff(q0, q1, q2, q3, it: int) -> np.ndarray:
    """BKE_curve_forward_diff_bezier: it + 1 samples of one coordinate, in float32."""
    q0, q1, q2, q3 = F32(q0), F32(q1), F32(q2), F32(q3)
    f = F32(it)
    rt0 = q0
    rt1 = F32(3) * (q1 - q0) / f
    f = f * f
    rt2 = F32(3) * (q0 - F32(2) * q1 + q2) / f
    f = f * F32(it)
    rt3 = (q3 - q0 + F32(3) * (q1 - q2)) / f
    a0 = rt0
    a1 = rt1 + rt2 + rt3
    a2 = F32(2) * rt2 + F32(6) * rt3
    a3 = F32(6) * rt3
    out = np.empty(it + 1, np.float32)
    for k in range(it + 1):
        out[k] = a0
        a0 = F32(a0 + a1)
        a1 = F32(a1 + a2)
        a2 = F32(a2 + a3)
    return out


def curvemap_table(curve: CurveData, clip_min_x: float = 0.0, clip_max_x: float = 1.0,
                   extend: str = "EXTRAPOLATED") -> CurveTable:
    """Blender's curvemap_make_table for one curve."""
    pts = [np.array(p, dtype=np.float32) for p in curve.points]
    tot = len(pts)
    mintable = F32(min([F32(clip_min_x)] + [p[0] for p in pts]))
    maxtable = F32(max([F32(clip_max_x)] + [p[0] for p in pts]))
    bezt = [[p.copy(), p.copy(), p.copy()] for p in pts]
    for a in range(tot):
        _calchandle(bezt[a], curve.handles[a], bezt[a - 1] if a > 0 else None,
                    bezt[a + 1] if a < tot - 1 else None)
    # First and last handles point at the closest handle instead of the next point.
    if tot > 2:
        if curve.handles[0] == "AUTO":
            hlen = _len2(bezt[0][1] - bezt[0][2])
            v = bezt[1][0].copy()
            if v[0] < bezt[0][1][0]:
                v[0] = bezt[0][1][0]
            v = (v - bezt[0][1]).astype(np.float32)
            nlen = _len2(v)
            if nlen > np.finfo(np.float32).eps:
                v = (v * F32(hlen / nlen)).astype(np.float32)
                bezt[0][2] = (v + bezt[0][1]).astype(np.float32)
                bezt[0][0] = (bezt[0][1] - v).astype(np.float32)
        a = tot - 1
        if curve.handles[a] == "AUTO":
            hlen = _len2(bezt[a][1] - bezt[a][0])
            v = bezt[a - 1][2].copy()
            if v[0] > bezt[a][1][0]:
                v[0] = bezt[a][1][0]
            v = (v - bezt[a][1]).astype(np.float32)
            nlen = _len2(v)
            if nlen > np.finfo(np.float32).eps:
                v = (v * F32(hlen / nlen)).astype(np.float32)
                bezt[a][0] = (v + bezt[a][1]).astype(np.float32)
                bezt[a][2] = (bezt[a][1] - v).astype(np.float32)
    allx, ally = [], []
    for a in range(tot - 1):
        _correct_bezpart(bezt[a][1], bezt[a][2], bezt[a + 1][0], bezt[a + 1][1])
        allx.append(_forward_diff(bezt[a][1][0], bezt[a][2][0], bezt[a + 1][0][0],
                                  bezt[a + 1][1][0], CM_RESOL - 1))
        ally.append(_forward_diff(bezt[a][1][1], bezt[a][2][1], bezt[a + 1][0][1],
                                  bezt[a + 1][1][1], CM_RESOL - 1))
    px = np.concatenate(allx) if allx else np.array([pts[0][0]], np.float32)
    py = np.concatenate(ally) if ally else np.array([pts[0][1]], np.float32)

    def unit(v) -> tuple[float, float]:
        ln = _len2(v)
        if ln > np.finfo(np.float32).eps:
            v = (v * F32(F32(1) / ln)).astype(np.float32)
        return float(v[0]), float(v[1])

    ext_in = unit((bezt[0][0] - bezt[0][1]).astype(np.float32))
    ext_out = unit((bezt[tot - 1][1] - bezt[tot - 1][2]).astype(np.float32))
    extrap = extend == "EXTRAPOLATED"
    rng = F32(F32(1.0 / CM_TABLE) * (maxtable - mintable))
    first = (px[0], py[0])
    last = (px[-1], py[-1])
    tx = np.empty(CM_TABLE + 1, np.float32)
    ty = np.empty(CM_TABLE + 1, np.float32)
    j = 0
    lastj = px.size - 1
    for a in range(CM_TABLE + 1):
        cur = F32(mintable + rng * F32(a))
        tx[a] = cur
        while cur >= px[j] and j != lastj:
            j += 1
        if j == 0 or (j == lastj and cur >= px[j]):
            if abs(cur - px[j]) <= F32(1e-6):
                ty[a] = py[j]
            else:
                ty[a] = _calc_extend(extrap, ext_in, ext_out, cur, first, last)
        else:
            fac1 = F32(px[j] - px[j - 1])
            fac2 = F32(px[j] - cur)
            fac1 = F32(fac2 / fac1) if fac1 > np.finfo(np.float32).eps else F32(0)
            ty[a] = F32(fac1 * py[j - 1] + (F32(1) - fac1) * py[j])
    return CurveTable(float(mintable), float(maxtable), tx, ty, ext_in, ext_out, extrap)


def _calc_extend(extrapolate: bool, ext_in, ext_out, x, first, last) -> np.float32:
    """Blender's curvemap_calc_extend (scalar)."""
    x = F32(x)
    if x <= first[0]:
        if not extrapolate:
            return F32(first[1])
        if ext_in[0] == 0:
            return F32(first[1] + F32(ext_in[1]) * F32(10000))
        return F32(first[1] + F32(ext_in[1]) * (x - first[0]) / F32(ext_in[0]))
    if x >= last[0]:
        if not extrapolate:
            return F32(last[1])
        if ext_out[0] == 0:
            return F32(last[1] - F32(ext_out[1]) * F32(10000))
        return F32(last[1] + F32(ext_out[1]) * (x - last[0]) / F32(ext_out[0]))
    return F32(0)


def curvemap_evaluate(table: CurveTable, x) -> np.ndarray:
    """Blender's BKE_curvemap_evaluateF (what CurveMapping.evaluate returns), (M,)."""
    x = f32(x).reshape(-1)
    rng = F32(F32(1.0 / CM_TABLE) * (F32(table.maxtable) - F32(table.mintable)))
    inv = F32(F32(1) / rng)
    with np.errstate(all="ignore"):
        fi = (x - F32(table.mintable)) * inv
    i = np.clip(np.where(np.isfinite(fi), fi, 0).astype(np.int64), 0, CM_TABLE - 1)
    frac = fi - i.astype(np.float32)
    inner = (F32(1) - frac) * table.y[i] + frac * table.y[np.minimum(i + 1, CM_TABLE)]
    inner = np.where(fi >= CM_TABLE, table.y[CM_TABLE], inner)
    first = (table.x[0], table.y[0])
    last = (table.x[CM_TABLE], table.y[CM_TABLE])
    outside = (fi < 0) | (fi > CM_TABLE)
    if np.any(outside):
        ext = np.array([_calc_extend(table.extrapolate, table.ext_in, table.ext_out, v, first,
                                     last) for v in x[outside]], np.float32)
        inner = inner.copy()
        inner[outside] = ext
    return f32(inner)


# ---------------------------------------------------------------------------- Cycles tables
def _range(curves: tuple[CurveData, ...]) -> tuple[np.float32, np.float32]:
    """Cycles' curvemapping_minmax: min of first x, max of last x over the curves."""
    lo = min(F32(c.points[0][0]) for c in curves)
    hi = max(F32(c.points[-1][0]) for c in curves)
    return F32(lo), F32(hi)


def _samples(lo, hi, size: int = RAMP_TABLE_SIZE) -> np.ndarray:
    rng = F32(hi - lo)
    i = np.arange(size, dtype=np.float32)
    return (lo + i / F32(size - 1) * rng).astype(np.float32)


def cycles_curve_tables(mapping: CurveMappingData, kind: str) -> tuple[np.ndarray, float, float]:
    """The (257, 3) or (257, 1) table Cycles builds, and its [min_x, max_x].

    ``kind``: 'rgb' (R, G, B after C), 'vector' (X, Y, Z) or 'float' (one curve)."""
    tabs = [curvemap_table(c, mapping.clip_min_x, mapping.clip_max_x, mapping.extend)
            for c in mapping.curves]
    if kind == "rgb":
        lo, hi = _range(mapping.curves[:4])
        t = _samples(lo, hi)
        ti = curvemap_evaluate(tabs[3], t)
        data = np.stack([curvemap_evaluate(tabs[k], ti) for k in range(3)], axis=-1)
    elif kind == "vector":
        lo, hi = _range(mapping.curves[:3])
        t = _samples(lo, hi)
        data = np.stack([curvemap_evaluate(tabs[k], t) for k in range(3)], axis=-1)
    else:
        lo, hi = _range(mapping.curves[:1])
        t = _samples(lo, hi)
        data = curvemap_evaluate(tabs[0], t)[:, None]
    return f32(data), float(lo), float(hi)


def curves_lookup(table: np.ndarray, lo: float, hi: float, x: np.ndarray,
                  extrapolate: bool) -> np.ndarray:
    """svm_node_curves per component: x (N, k) -> (N, k)."""
    x = f32(x)
    with np.errstate(all="ignore"):
        rel = (x - F32(lo)) / F32(F32(hi) - F32(lo))
    out = np.empty_like(x)
    for k in range(x.shape[1]):
        out[:, k] = table_lookup(table, rel[:, k], True, extrapolate)[:, k]
    return out


def _make(kind: str, mapping: CurveMappingData) -> LibFunc:
    table, lo, hi = cycles_curve_tables(mapping, kind)
    extrap = mapping.extend == "EXTRAPOLATED"
    name = f"{kind}_curve{'s' if kind != 'float' else ''}_{table_digest(table, lo, hi, extrap)}"
    if name in LIBRARY:
        return LIBRARY[name]
    tname = f"LS_T_{name}"
    lookup = GLSL_LOOKUP.replace("TABLE", tname).replace("SIZE", str(table.shape[0]))
    rng = F32(F32(hi) - F32(lo))
    from ._util import glsl_float
    lo_s, rng_s, ex_s = glsl_float(lo), glsl_float(rng), str(extrap).lower()
    if kind == "float":
        def numpy_fn(factor, value):
            f, v = scal(factor), scal(value)
            n = batch_size(f, v)
            v = np.broadcast_to(v, (n,))
            m = curves_lookup(table, lo, hi, v[:, None], extrap)[:, 0]
            return (out_scal((F32(1) - f) * v + f * m, n),)

        params = (("factor", "float"), ("value", "float"))
        outputs = (("value", "float"),)
        body = f"""
void {name}(in float factor, in float value, out float result) {{
  float rel = (value - {lo_s}) / {rng_s};
  float m = {tname}_lookup(rel, true, {ex_s}).x;
  result = (1.0 - factor) * value + factor * m;
}}
"""
    else:
        def numpy_fn(fac, color):
            f, c = scal(fac), vec(color)
            n = batch_size(f, c)
            c = np.broadcast_to(c, (n, 3))
            m = curves_lookup(table, lo, hi, c, extrap)
            return (out_vec((F32(1) - f)[:, None] * c + f[:, None] * m, n),)

        t = "color" if kind == "rgb" else "vec3"
        params = (("fac", "float"), ("color" if kind == "rgb" else "vector", t))
        outputs = (("color" if kind == "rgb" else "vector", t),)
        body = f"""
void {name}(in float fac, in vec3 c, out vec3 result) {{
  vec3 rel = (c - {lo_s}) / {rng_s};
  vec3 m = vec3({tname}_lookup(rel.x, true, {ex_s}).x, {tname}_lookup(rel.y, true, {ex_s}).y,
                {tname}_lookup(rel.z, true, {ex_s}).z);
  result = (1.0 - fac) * c + fac * m;
}}
"""
    return register(LibFunc(
        name=name, params=params, outputs=outputs, numpy=numpy_fn,
        glsl=glsl_table(tname, table) + lookup + body,
        doc=f"{kind} curve mapping baked into Cycles' lookup table over [{lo}, {hi}].",
        ranges=tuple((p, -0.2, 1.2) for p, _ in params)))


def rgb_curves(mapping: CurveMappingData) -> LibFunc:
    """LibFunc for ShaderNodeRGBCurve: ``(fac, color) -> (color)``."""
    return _make("rgb", mapping)


def vector_curves(mapping: CurveMappingData) -> LibFunc:
    """LibFunc for ShaderNodeVectorCurve: ``(fac, vector) -> (vector)``."""
    return _make("vector", mapping)


def float_curve(mapping: CurveMappingData) -> LibFunc:
    """LibFunc for ShaderNodeFloatCurve: ``(factor, value) -> (value)``."""
    return _make("float", mapping)
