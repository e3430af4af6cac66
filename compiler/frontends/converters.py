"""Blender converter, colour, vector and input nodes lowered to IR.

Math, Vector Math, Clamp, Map Range, Mix, MixRGB and the colour nodes call the node
library's LibFuncs (``nodelib.math``, ``vector_math``, ``mix``, ``color``); Separate/Combine
XYZ, the legacy Separate/Combine RGB/HSV, Value, RGB, Normal, Vector Rotate and Light Path
are plain IR.  Color Ramp and the curve nodes are tables evaluated here, in Python, the
way Cycles bakes them (256 entries; Color Ramp with Blender's ``BKE_colorband_evaluate``
rules for every interpolation and colour mode), then looked up in IR as a piecewise-linear
(or, for CONSTANT ramps, piecewise-constant) function with the same knots as Cycles'
``rgb_ramp_lookup``.  Curve mappings (RGB/Vector/Float Curves) are evaluated with a port
of Blender's curve maps (:class:`CurveMap`: auto/vector/auto-clamped handles, the Bezier
table, extrapolation), sampled into Cycles' 256-entry table.
"""

from __future__ import annotations

import colorsys
import math
from typing import Any, Mapping, Sequence

import numpy as np

from .. import ir
from ..ir import COLOR, FLOAT, VEC3, VEC4
from ..ir import Node as IRNode
from ..scene import Node
from .blender_nodes import Lowerer, Scope, Val, const_of, register_node

try:  # enum tables of the node library (documented in each LibFunc module)
    from ..nodelib.math import CLAMP_TYPES, MAP_RANGE_TYPES, MATH_OPS
except ImportError:  # pragma: no cover - the nodelib is part of the package
    MATH_OPS, CLAMP_TYPES, MAP_RANGE_TYPES = {}, {}, {}
try:
    from ..nodelib.vector_math import VECTOR_MATH_OPS
except ImportError:  # pragma: no cover
    VECTOR_MATH_OPS = {}
try:
    from ..nodelib.mix import BLEND_TYPES
except ImportError:  # pragma: no cover
    BLEND_TYPES = {}
try:
    from ..nodelib.mapping import MAPPING_TYPES
except ImportError:  # pragma: no cover
    MAPPING_TYPES = {}
try:
    from ..nodelib.color import COLOR_MODES
except ImportError:  # pragma: no cover
    COLOR_MODES = {"RGB": 0, "HSV": 1, "HSL": 2}

RAMP_TABLE_SIZE = 256  # Cycles' RAMP_TABLE_SIZE

# --------------------------------------------------------------------------- inputs


@register_node("ShaderNodeValue")
def _value(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    out = node.outputs[0]
    return {out.identifier: lw.default_val(scope, node, out)}


@register_node("ShaderNodeRGB")
def _rgb(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    out = node.outputs[0]
    return {out.identifier: lw.default_val(scope, node, out)}


# --------------------------------------------------------------------------- math


def _code(lw: Lowerer, scope: Scope, node: Node, table: Mapping[str, int], key: str,
          default: str) -> int | None:
    name = node.settings.get(key, default)
    if name not in table:
        lw.diag(scope, node, f"{key} '{name}' is not supported: outputs are their defaults")
        return None
    return table[name]


@register_node("ShaderNodeMath")
def _math(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    op = _code(lw, scope, node, MATH_OPS, "operation", "ADD")
    if op is None:
        return lw.unsupported(scope, node, "Math operation")
    a, b, c = (lw.f(scope, node, k) for k in ("Value", "Value_001", "Value_002"))
    res = lw.lib(scope, node, "math", a, b, c, op, int(bool(node.settings.get("use_clamp"))))
    if res is None:
        return lw.unsupported(scope, node)
    return {"Value": Val(res[0], "VALUE")}


@register_node("ShaderNodeVectorMath")
def _vector_math(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    op = _code(lw, scope, node, VECTOR_MATH_OPS, "operation", "ADD")
    if op is None:
        return lw.unsupported(scope, node, "Vector Math operation")
    a, b, c = (lw.v(scope, node, k) for k in ("Vector", "Vector_001", "Vector_002"))
    res = lw.lib(scope, node, "vector_math", a, b, c, lw.f(scope, node, "Scale"), op)
    if res is None:
        return lw.unsupported(scope, node)
    return {"Vector": Val(res[0], "VECTOR"), "Value": Val(res[1], "VALUE")}


@register_node("ShaderNodeClamp")
def _clamp(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    kind = _code(lw, scope, node, CLAMP_TYPES, "clamp_type", "MINMAX")
    res = None if kind is None else lw.lib(
        scope, node, "clamp_float", lw.f(scope, node, "Value"), lw.f(scope, node, "Min"),
        lw.f(scope, node, "Max"), kind)
    if res is None:
        return lw.unsupported(scope, node)
    return {"Result": Val(res[0], "VALUE")}


@register_node("ShaderNodeMapRange")
def _map_range(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    kind = _code(lw, scope, node, MAP_RANGE_TYPES, "interpolation_type", "LINEAR")
    use_clamp = int(bool(node.settings.get("clamp", True)))
    if kind is None:
        return lw.unsupported(scope, node)
    if node.settings.get("data_type", "FLOAT") == "FLOAT_VECTOR":
        keys = ("Vector", "From_Min_FLOAT3", "From_Max_FLOAT3", "To_Min_FLOAT3",
                "To_Max_FLOAT3", "Steps_FLOAT3")
        res = lw.lib(scope, node, "map_range_vector", *(lw.v(scope, node, k) for k in keys),
                     kind, use_clamp)
        if res is None:
            return lw.unsupported(scope, node)
        return {"Vector": Val(res[0], "VECTOR"), "Result": Val(ir.const(0.0), "VALUE")}
    keys = ("Value", "From Min", "From Max", "To Min", "To Max", "Steps")
    res = lw.lib(scope, node, "map_range", *(lw.f(scope, node, k) for k in keys), kind,
                 use_clamp)
    if res is None:
        return lw.unsupported(scope, node)
    return {"Result": Val(res[0], "VALUE"),
            "Vector": Val(ir.const((0.0, 0.0, 0.0), VEC3), "VECTOR")}


# --------------------------------------------------------------------------- mix


@register_node("ShaderNodeMix")
def _mix(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    data_type = node.settings.get("data_type", "FLOAT")
    clamp_factor = int(bool(node.settings.get("clamp_factor", True)))
    if data_type == "FLOAT":
        res = lw.lib(scope, node, "mix_float", lw.f(scope, node, "Factor_Float"),
                     lw.f(scope, node, "A_Float"), lw.f(scope, node, "B_Float"), clamp_factor)
        return {"Result_Float": Val(res[0], "VALUE")} if res else lw.unsupported(scope, node)
    if data_type == "VECTOR":
        if node.settings.get("factor_mode", "UNIFORM") == "NON_UNIFORM":
            res = lw.lib(scope, node, "mix_vector_non_uniform",
                         lw.v(scope, node, "Factor_Vector"), lw.v(scope, node, "A_Vector"),
                         lw.v(scope, node, "B_Vector"), clamp_factor)
        else:
            res = lw.lib(scope, node, "mix_vector", lw.f(scope, node, "Factor_Float"),
                         lw.v(scope, node, "A_Vector"), lw.v(scope, node, "B_Vector"),
                         clamp_factor)
        return {"Result_Vector": Val(res[0], "VECTOR")} if res else lw.unsupported(scope, node)
    if data_type == "RGBA":
        blend = _code(lw, scope, node, BLEND_TYPES, "blend_type", "MIX")
        if blend is None:
            return lw.unsupported(scope, node)
        res = lw.lib(scope, node, "mix_color", lw.f(scope, node, "Factor_Float"),
                     lw.c(scope, node, "A_Color"), lw.c(scope, node, "B_Color"), blend,
                     clamp_factor, int(bool(node.settings.get("clamp_result", False))))
        return {"Result_Color": Val(res[0], "RGBA")} if res else lw.unsupported(scope, node)
    return lw.unsupported(scope, node, f"Mix data type {data_type}")


@register_node("ShaderNodeMixRGB")
def _mix_rgb(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    blend = _code(lw, scope, node, BLEND_TYPES, "blend_type", "MIX")
    if blend is None:
        return lw.unsupported(scope, node)
    res = lw.lib(scope, node, "mix_color", lw.f(scope, node, "Fac"),
                 lw.c(scope, node, "Color1"), lw.c(scope, node, "Color2"), blend, 1,
                 int(bool(node.settings.get("use_clamp", False))))
    return {"Color": Val(res[0], "RGBA")} if res else lw.unsupported(scope, node)


# --------------------------------------------------------------------------- colour


@register_node("ShaderNodeInvert")
def _invert(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    res = lw.lib(scope, node, "invert", lw.f(scope, node, "Fac"), lw.c(scope, node, "Color"))
    return {"Color": Val(res[0], "RGBA")} if res else lw.unsupported(scope, node)


@register_node("ShaderNodeGamma")
def _gamma(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    res = lw.lib(scope, node, "gamma", lw.c(scope, node, "Color"), lw.f(scope, node, "Gamma"))
    return {"Color": Val(res[0], "RGBA")} if res else lw.unsupported(scope, node)


@register_node("ShaderNodeBrightContrast")
def _bright_contrast(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    res = lw.lib(scope, node, "bright_contrast", lw.c(scope, node, "Color"),
                 lw.f(scope, node, "Bright"), lw.f(scope, node, "Contrast"))
    return {"Color": Val(res[0], "RGBA")} if res else lw.unsupported(scope, node)


@register_node("ShaderNodeHueSaturation")
def _hue_sat(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    res = lw.lib(scope, node, "hue_saturation", *(lw.f(scope, node, k) for k in
                                                  ("Hue", "Saturation", "Value", "Fac")),
                 lw.c(scope, node, "Color"))
    return {"Color": Val(res[0], "RGBA")} if res else lw.unsupported(scope, node)


@register_node("ShaderNodeRGBToBW")
def _rgb_to_bw(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    # Cycles: linear_rgb_to_gray, the same weights as the colour -> float conversion.
    from .blender_nodes import REC709_LUMINANCE

    col = lw.c(scope, node, "Color")
    return {"Val": Val(ir.dot(col, ir.const(REC709_LUMINANCE, COLOR)), "VALUE")}


@register_node("ShaderNodeSeparateColor")
def _separate_color(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    mode = node.settings.get("mode", "RGB")
    col = lw.c(scope, node, "Color")
    if mode == "RGB":
        parts = tuple(ir.component(col, i) for i in range(3))
    else:
        res = lw.lib(scope, node, "separate_color", col, COLOR_MODES.get(mode, 0))
        if res is None:
            return lw.unsupported(scope, node)
        parts = res
    return {k: Val(p, "VALUE") for k, p in zip(("Red", "Green", "Blue"), parts)}


@register_node("ShaderNodeCombineColor")
def _combine_color(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    mode = node.settings.get("mode", "RGB")
    r, g, b = (lw.f(scope, node, k) for k in ("Red", "Green", "Blue"))
    if mode == "RGB":
        return {"Color": Val(ir.color(r, g, b), "RGBA")}
    res = lw.lib(scope, node, "combine_color", r, g, b, COLOR_MODES.get(mode, 0))
    return {"Color": Val(res[0], "RGBA")} if res else lw.unsupported(scope, node)


@register_node("ShaderNodeSeparateRGB")
def _separate_rgb(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    col = lw.c(scope, node, "Image")
    return {k: Val(ir.component(col, i), "VALUE") for i, k in enumerate(("R", "G", "B"))}


@register_node("ShaderNodeCombineRGB")
def _combine_rgb(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    r, g, b = (lw.f(scope, node, k) for k in ("R", "G", "B"))
    return {"Image": Val(ir.color(r, g, b), "RGBA")}


@register_node("ShaderNodeSeparateHSV")
def _separate_hsv(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    res = lw.lib(scope, node, "separate_color", lw.c(scope, node, "Color"),
                 COLOR_MODES.get("HSV", 1))
    if res is None:
        return lw.unsupported(scope, node)
    return {k: Val(p, "VALUE") for k, p in zip(("H", "S", "V"), res)}


@register_node("ShaderNodeCombineHSV")
def _combine_hsv(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    res = lw.lib(scope, node, "combine_color", *(lw.f(scope, node, k) for k in "HSV"),
                 COLOR_MODES.get("HSV", 1))
    return {"Color": Val(res[0], "RGBA")} if res else lw.unsupported(scope, node)


# --------------------------------------------------------------------------- vectors


@register_node("ShaderNodeSeparateXYZ")
def _separate_xyz(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    v = lw.v(scope, node, "Vector")
    return {k: Val(ir.component(v, i), "VALUE") for i, k in enumerate(("X", "Y", "Z"))}


@register_node("ShaderNodeCombineXYZ")
def _combine_xyz(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    x, y, z = (lw.f(scope, node, k) for k in ("X", "Y", "Z"))
    return {"Vector": Val(ir.vec3(x, y, z), "VECTOR")}


def safe_normalize(v: IRNode) -> IRNode:
    """Cycles' safe_normalize: v / |v|, v unchanged when |v| == 0."""
    n = ir.length(v)
    return ir.select(ir.gt(n, 0.0), v / n, v)


def safe_divide_vec(a: IRNode, b: IRNode) -> IRNode:
    """Componentwise a / b, 0 where b == 0 (Cycles' safe_divide of float3)."""
    parts = []
    for i in range(3):
        ai, bi = ir.component(a, i), ir.component(b, i)
        parts.append(ir.select(ir.ne(bi, 0.0), ai / bi, ir.const(0.0)))
    return ir.vec3(*parts)


def euler_rows(rot: IRNode) -> tuple[IRNode, IRNode, IRNode]:
    """Rows of Cycles' ``euler_to_transform`` (R = Rz * Ry * Rx) for an Euler vector."""
    x, y, z = (ir.component(rot, i) for i in range(3))
    cx, cy, cz = ir.cos(x), ir.cos(y), ir.cos(z)
    sx, sy, sz = ir.sin(x), ir.sin(y), ir.sin(z)
    r0 = ir.vec3(cy * cz, sy * sx * cz - cx * sz, sy * cx * cz + sx * sz)
    r1 = ir.vec3(cy * sz, sy * sx * sz + cx * cz, sy * cx * sz - sx * cz)
    r2 = ir.vec3(-sy, cy * sx, cy * cx)
    return r0, r1, r2


def rotate(rows: Sequence[IRNode], v: IRNode, transposed: bool = False) -> IRNode:
    """``R @ v`` (or ``R^T @ v``) for a matrix given by its rows."""
    if not transposed:
        return ir.vec3(*(ir.dot(r, v) for r in rows))
    return rows[0] * ir.component(v, 0) + rows[1] * ir.component(v, 1) \
        + rows[2] * ir.component(v, 2)


def axis_angle_rows(axis: IRNode, angle: IRNode) -> tuple[IRNode, IRNode, IRNode]:
    """Rows of the rotation by ``angle`` around unit ``axis`` (Rodrigues)."""
    c, s = ir.cos(angle), ir.sin(angle)
    t = 1.0 - c
    x, y, z = (ir.component(axis, i) for i in range(3))
    return (ir.vec3(t * x * x + c, t * x * y - s * z, t * x * z + s * y),
            ir.vec3(t * x * y + s * z, t * y * y + c, t * y * z - s * x),
            ir.vec3(t * x * z - s * y, t * y * z + s * x, t * z * z + c))


@register_node("ShaderNodeMapping")
def _mapping(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    kind = node.settings.get("vector_type", "POINT")
    vec = lw.v(scope, node, "Vector")
    loc = lw.v(scope, node, "Location") if lw.has_input(node, "Location") \
        else ir.const((0.0, 0.0, 0.0), VEC3)  # VECTOR/NORMAL types hide Location
    rot = lw.v(scope, node, "Rotation")
    scale = lw.v(scope, node, "Scale")
    if kind in MAPPING_TYPES:
        res = lw.try_lib("mapping", vec, loc, rot, scale, MAPPING_TYPES[kind])
        if res is not None:
            return {"Vector": Val(res[0], "VECTOR")}
    # Fallback without the node library: the same svm_mapping in IR.
    rows = euler_rows(rot)
    if kind == "POINT":
        out = rotate(rows, vec * scale) + loc
    elif kind == "TEXTURE":
        out = safe_divide_vec(rotate(rows, vec - loc, transposed=True), scale)
    elif kind == "VECTOR":
        out = rotate(rows, vec * scale)
    else:  # NORMAL
        out = safe_normalize(rotate(rows, safe_divide_vec(vec, scale)))
    return {"Vector": Val(out, "VECTOR")}


@register_node("ShaderNodeVectorRotate")
def _vector_rotate(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    kind = node.settings.get("rotation_type", "AXIS_ANGLE")
    invert = bool(node.settings.get("invert", False))
    vec = lw.v(scope, node, "Vector")
    center = lw.v(scope, node, "Center")
    if kind == "EULER_XYZ":
        rows = euler_rows(lw.v(scope, node, "Rotation"))
        out = rotate(rows, vec - center, transposed=invert) + center
        return {"Vector": Val(out, "VECTOR")}
    angle = lw.f(scope, node, "Angle")
    angle = -angle if invert else angle
    if kind == "AXIS_ANGLE":
        axis = safe_normalize(lw.v(scope, node, "Axis"))
        rows = axis_angle_rows(axis, angle)
        out = rotate(rows, vec - center) + center
        # Cycles: a zero axis leaves the vector unchanged.
        out = ir.select(ir.gt(ir.length(axis), 0.0), out, vec)
    else:
        axis = ir.const({"X_AXIS": (1.0, 0.0, 0.0), "Y_AXIS": (0.0, 1.0, 0.0),
                         "Z_AXIS": (0.0, 0.0, 1.0)}.get(kind, (0.0, 0.0, 1.0)), VEC3)
        out = rotate(axis_angle_rows(axis, angle), vec - center) + center
    return {"Vector": Val(out, "VECTOR")}


@register_node("ShaderNodeNormal")
def _normal(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    # The output socket's default is the node's direction; Dot = dot(direction, input).
    direction = ir.normalize(const_of("VECTOR", node.outputs[0].default))
    n = lw.v(scope, node, "Normal")
    return {"Normal": Val(direction, "VECTOR"), "Dot": Val(ir.dot(direction, n), "VALUE")}


@register_node("ShaderNodeLightPath")
def _light_path(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    # Shading is for camera rays (direct lighting of what the camera sees).
    lw.diag(scope, node, "Light Path: evaluated as for a camera ray (Is Camera Ray = 1, "
                         "other flags and depths 0, Ray Length = distance to the camera)",
            "info")
    outs = {o.identifier: Val(ir.const(0.0), "VALUE") for o in node.outputs}
    outs["Is Camera Ray"] = Val(ir.const(1.0), "VALUE")
    if lw.mode == "material":
        cam = ir.const(tuple(float(x) for x in lw.snapshot.camera.matrix_world[:3, 3]), VEC3)
        outs["Ray Length"] = Val(ir.distance(ir.geom("P"), cam), "VALUE")
    return outs


# --------------------------------------------------------------------------- color ramp


def _key_weights(t: float, kind: str) -> tuple[float, float, float, float]:
    """Blender's key_curve_position_weights for CARDINAL and B_SPLINE."""
    t2, t3 = t * t, t * t * t
    if kind == "CARDINAL":
        fc = 0.71
        return (-fc * t3 + 2.0 * fc * t2 - fc * t,
                (2.0 - fc) * t3 + (fc - 3.0) * t2 + 1.0,
                (fc - 2.0) * t3 + (3.0 - 2.0 * fc) * t2 + fc * t,
                fc * t3 - fc * t2)
    return (-0.16666666 * t3 + 0.5 * t2 - 0.5 * t + 0.16666666,
            0.5 * t3 - t2 + 0.66666666,
            -0.5 * t3 + 0.5 * t2 + 0.5 * t + 0.16666666,
            0.16666666 * t3)


def _hue_interp(mode: str, mfac: float, fac: float, h1: float, h2: float) -> float:
    """Blender's colorband_hue_interp."""
    def hmod(h: float) -> float:
        return h if h < 1.0 else h - 1.0

    h1, h2 = hmod(h1), hmod(h2)
    m = 0
    if mode == "NEAR":
        if h1 < h2 and h2 - h1 > 0.5:
            m = 1
        elif h1 > h2 and h2 - h1 < -0.5:
            m = 2
    elif mode == "FAR":
        if h1 == h2:
            m = 1
        elif h1 < h2 and h2 - h1 < 0.5:
            m = 1
        elif h1 > h2 and h2 - h1 > -0.5:
            m = 2
    elif mode == "CCW":
        m = 2 if h1 > h2 else 0
    elif mode == "CW":
        m = 1 if h1 < h2 else 0
    if m == 0:
        return mfac * h1 + fac * h2
    if m == 1:
        return hmod(mfac * (h1 + 1.0) + fac * h2)
    return hmod(mfac * h1 + fac * (h2 + 1.0))


def _hsl(r: float, g: float, b: float) -> tuple[float, float, float]:
    h, light, s = colorsys.rgb_to_hls(r, g, b)
    return h, s, light


def colorband_evaluate(ramp: Mapping[str, Any], x: float) -> tuple[float, ...]:
    """Blender's ``BKE_colorband_evaluate`` (RGBA at ``x``) for an exported ColorRamp."""
    # Blender compares in float32: an x equal to a stop's position must compare equal.
    x = float(np.float32(x))
    elements = sorted(([float(np.float32(v)) for v in e] for e in ramp.get("elements", [])),
                      key=lambda e: e[0])
    if not elements:
        return (0.0, 0.0, 0.0, 1.0)
    mode = ramp.get("color_mode", "RGB")
    ipo = ramp.get("interpolation", "LINEAR") if mode == "RGB" else "LINEAR"
    tot = len(elements)
    if tot == 1:
        return tuple(elements[0][1:5])
    if x <= elements[0][0] and ipo in ("LINEAR", "EASE", "CONSTANT"):
        return tuple(elements[0][1:5])
    a = 0
    while a < tot and not elements[a][0] > x:
        a += 1
    # cbd1: first element with pos > x (the right one), cbd2: the one before it.
    if a == tot:
        cbd2 = elements[tot - 1]
        cbd1 = [1.0] + cbd2[1:]
    elif a == 0:
        cbd1 = elements[0]
        cbd2 = [0.0] + cbd1[1:]
    else:
        cbd1, cbd2 = elements[a], elements[a - 1]
    if a == tot and ipo in ("LINEAR", "EASE", "CONSTANT"):
        return tuple(cbd2[1:5])
    if ipo == "CONSTANT":
        return tuple(cbd2[1:5])
    if cbd2[0] != cbd1[0]:
        fac = (x - cbd1[0]) / (cbd2[0] - cbd1[0])
    else:
        fac = 0.0 if a != tot else 1.0
    if ipo in ("B_SPLINE", "CARDINAL"):
        cbd0 = cbd1 if a >= tot - 1 else elements[a + 1]
        cbd3 = cbd2 if a < 2 else elements[a - 2]
        fac = min(max(fac, 0.0), 1.0)
        t = _key_weights(fac, ipo)
        out = [t[3] * cbd3[i] + t[2] * cbd2[i] + t[1] * cbd1[i] + t[0] * cbd0[i]
               for i in range(1, 5)]
        return tuple(min(max(v, 0.0), 1.0) for v in out)
    if ipo == "EASE":
        f2 = fac * fac
        fac = 3.0 * f2 - 2.0 * f2 * fac
    mfac = 1.0 - fac
    if mode in ("HSV", "HSL"):
        conv = colorsys.rgb_to_hsv if mode == "HSV" else _hsl
        c1, c2 = conv(*cbd1[1:4]), conv(*cbd2[1:4])
        h = _hue_interp(ramp.get("hue_interpolation", "NEAR"), mfac, fac, c1[0], c2[0])
        s = mfac * c1[1] + fac * c2[1]
        v = mfac * c1[2] + fac * c2[2]
        if mode == "HSV":
            rgb = colorsys.hsv_to_rgb(h, s, v)
        else:
            rgb = colorsys.hls_to_rgb(h, v, s)
        return (*rgb, mfac * cbd1[4] + fac * cbd2[4])
    return tuple(mfac * cbd1[i] + fac * cbd2[i] for i in range(1, 5))


def ramp_table(ramp: Mapping[str, Any], size: int = RAMP_TABLE_SIZE) -> np.ndarray:
    """The (size, 4) table Cycles bakes for a Color Ramp (``colorband_table_RGBA``)."""
    return np.array([colorband_evaluate(ramp, i / (size - 1)) for i in range(size)],
                    dtype=np.float32)


def _simplify_knots(table: np.ndarray, tol: float) -> list[int]:
    """Knot indices of a piecewise-linear approximation of ``table`` within ``tol``."""
    n = len(table)
    keep = [0, n - 1]
    stack = [(0, n - 1)]
    while stack:
        i, j = stack.pop()
        if j - i < 2:
            continue
        t = (np.arange(i + 1, j) - i) / (j - i)
        line = table[i][None, :] * (1.0 - t[:, None]) + table[j][None, :] * t[:, None]
        err = np.abs(table[i + 1:j] - line).max(axis=1)
        k = int(np.argmax(err))
        if err[k] > tol:
            m = i + 1 + k
            keep.append(m)
            stack.extend([(i, m), (m, j)])
    return sorted(set(keep))


def table_lookup(table: np.ndarray, x: IRNode, interpolate: bool, extrapolate: bool = False,
                 tol: float = 2e-5) -> IRNode:
    """Cycles' ``rgb_ramp_lookup`` of a (size, 4) table at float ``x`` in [0, 1], as IR.

    Linear tables become a sum of hinge functions over the knots where the slope
    changes (slopes that change by less than ``tol`` across a stretch are merged), so a
    linear ramp with k stops costs O(k) ops.  ``extrapolate`` extends the end segments
    linearly outside [0, 1] (curve nodes); otherwise ``x`` is clamped.
    """
    size = len(table)
    tab = np.asarray(table, dtype=np.float64)
    xs = ir.clamp(x, 0.0, 1.0) * float(size - 1) if not extrapolate else x * float(size - 1)
    if not interpolate:
        xs_c = ir.clamp(x, 0.0, 1.0) * float(size - 1)
        total: IRNode = ir.const(tuple(tab[0]), VEC4)
        for k in range(1, size):
            jump = tab[k] - tab[k - 1]
            if np.abs(jump).max() > 0.0:
                total = total + ir.const(tuple(jump), VEC4) * ir.step(float(k), xs_c)
        return total
    knots = _simplify_knots(tab, tol)
    # f(x) = f(k0) + s0 (x - k0) + sum_j (s_j - s_{j-1}) max(x - k_j, 0) over inner knots.
    slopes = [(tab[b] - tab[a]) / (b - a) for a, b in zip(knots[:-1], knots[1:])]
    total = ir.const(tuple(tab[0]), VEC4) + ir.const(tuple(slopes[0]), VEC4) * xs
    for j in range(1, len(slopes)):
        ds = slopes[j] - slopes[j - 1]
        if np.abs(ds).max() > 0.0:
            total = total + ir.const(tuple(ds), VEC4) * ir.maximum(xs - float(knots[j]), 0.0)
    return total


def _rgb_of(v4: IRNode) -> IRNode:
    return ir.cast(ir.swizzle(v4, "xyz"), COLOR)


@register_node("ShaderNodeValToRGB")
def _color_ramp(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    ramp = node.settings.get("color_ramp")
    if not isinstance(ramp, Mapping):
        return lw.unsupported(scope, node, "Color Ramp without ramp data")
    table = ramp_table(ramp)
    fac = lw.f(scope, node, "Fac")
    look = table_lookup(table, fac, interpolate=ramp.get("interpolation") != "CONSTANT")
    return {"Color": Val(_rgb_of(look), "RGBA"), "Alpha": Val(ir.component(look, 3), "VALUE")}


# --------------------------------------------------------------------------- curves


_CM_RESOL = 32  # Blender's CM_RESOL: Bezier points per segment
_CM_TABLE = 256  # Blender's CM_TABLE


def _calc_handle(p: list[list[float]], h: str, prev: list | None, nxt: list | None) -> None:
    """Blender's calchandle_curvemap for one point ``p = [h1, key, h2]`` (2D each)."""
    key = p[1]
    if prev is None:
        p3 = nxt[1]  # type: ignore[index]
        p1 = [2.0 * key[0] - p3[0], 2.0 * key[1] - p3[1]]
    else:
        p1 = prev[1]
    if nxt is None:
        p1 = prev[1]  # type: ignore[index]
        p3 = [2.0 * key[0] - p1[0], 2.0 * key[1] - p1[1]]
    else:
        p3 = nxt[1]
    da = [key[0] - p1[0], key[1] - p1[1]]
    db = [p3[0] - key[0], p3[1] - key[1]]
    la = math.hypot(*da) or 1.0
    lb = math.hypot(*db) or 1.0
    if h in ("AUTO", "AUTO_CLAMPED"):
        t = [db[0] / lb + da[0] / la, db[1] / lb + da[1] / la]
        ln = math.hypot(*t) * 2.5614
        if ln != 0.0:
            a_ = la / ln
            p[0] = [key[0] - t[0] * a_, key[1] - t[1] * a_]
            b_ = lb / ln
            p[2] = [key[0] + t[0] * b_, key[1] + t[1] * b_]
            if h == "AUTO_CLAMPED" and prev is not None and nxt is not None:
                # keep horizontal at extrema; never beyond the neighbours' heights
                y1, y2 = prev[1][1] - key[1], nxt[1][1] - key[1]
                if (y1 <= 0 and y2 <= 0) or (y1 >= 0 and y2 >= 0):
                    p[0][1] = key[1]
                    p[2][1] = key[1]
                else:
                    lo1, hi1 = (prev[1][1], None) if y1 <= 0 else (None, prev[1][1])
                    lo2, hi2 = (nxt[1][1], None) if y2 <= 0 else (None, nxt[1][1])
                    p[0][1] = _bound(p[0][1], lo1, hi1)
                    p[2][1] = _bound(p[2][1], lo2, hi2)
    if h == "VECTOR":
        p[0] = [key[0] - da[0] / 3.0, key[1] - da[1] / 3.0]
        p[2] = [key[0] + db[0] / 3.0, key[1] + db[1] / 3.0]


def _bound(v: float, lo: float | None, hi: float | None) -> float:
    if lo is not None and v < lo:
        return lo
    if hi is not None and v > hi:
        return hi
    return v


def _bezier(q0: float, q1: float, q2: float, q3: float, n: int) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n)
    return ((1 - t) ** 3 * q0 + 3 * (1 - t) ** 2 * t * q1 + 3 * (1 - t) * t * t * q2
            + t ** 3 * q3)


class CurveMap:
    """Blender's evaluation of one CurveMap (``curvemap_make_table`` and
    ``BKE_curvemap_evaluateF``), from the exported points and clip range."""

    def __init__(self, points: Sequence[Sequence[Any]], clip_min_x: float = 0.0,
                 clip_max_x: float = 1.0, extrapolate: bool = False) -> None:
        pts = sorted(points, key=lambda p: p[0]) or [[0.0, 0.0, "AUTO"], [1.0, 1.0, "AUTO"]]
        self.extrapolate = extrapolate
        bz = [[[0.0, 0.0], [float(p[0]), float(p[1])], [0.0, 0.0]] for p in pts]
        kinds = [p[2] if len(p) > 2 else "AUTO" for p in pts]
        lo = min([clip_min_x] + [p[1][0] for p in bz])
        hi = max([clip_max_x] + [p[1][0] for p in bz])
        for i, p in enumerate(bz):
            _calc_handle(p, kinds[i], bz[i - 1] if i > 0 else None,
                         bz[i + 1] if i < len(bz) - 1 else None)
        n = len(bz)
        if n > 2:  # end handles point at the neighbour's handle (clipped), as Blender
            for a, nb, hi_side in ((0, 1, True), (n - 1, n - 2, False)):
                if kinds[a] != "AUTO":
                    continue
                key = bz[a][1]
                own = bz[a][2] if hi_side else bz[a][0]
                hlen = math.hypot(own[0] - key[0], own[1] - key[1])
                vec = list(bz[nb][0] if hi_side else bz[nb][2])
                vec[0] = max(vec[0], key[0]) if hi_side else min(vec[0], key[0])
                vec = [vec[0] - key[0], vec[1] - key[1]]
                nlen = math.hypot(*vec)
                if nlen > 1.1920929e-07:
                    vec = [vec[0] * hlen / nlen, vec[1] * hlen / nlen]
                    if hi_side:
                        bz[a][2] = [key[0] + vec[0], key[1] + vec[1]]
                        bz[a][0] = [key[0] - vec[0], key[1] - vec[1]]
                    else:
                        bz[a][0] = [key[0] + vec[0], key[1] + vec[1]]
                        bz[a][2] = [key[0] - vec[0], key[1] - vec[1]]
        xs, ys = [], []
        for a in range(n - 1):
            v1, v2, v3, v4 = bz[a][1], list(bz[a][2]), list(bz[a + 1][0]), bz[a + 1][1]
            # BKE_fcurve_correct_bezpart: shrink handles that overlap in x.
            h1 = [v1[0] - v2[0], v1[1] - v2[1]]
            h2 = [v4[0] - v3[0], v4[1] - v3[1]]
            span, l1, l2 = v4[0] - v1[0], abs(h1[0]), abs(h2[0])
            if l1 + l2 != 0.0 and l1 + l2 > span:
                fac = span / (l1 + l2)
                v2 = [v1[0] - fac * h1[0], v1[1] - fac * h1[1]]
                v3 = [v4[0] - fac * h2[0], v4[1] - fac * h2[1]]
            xs.append(_bezier(v1[0], v2[0], v3[0], v4[0], _CM_RESOL))
            ys.append(_bezier(v1[1], v2[1], v3[1], v4[1], _CM_RESOL))
        px = np.concatenate(xs) if xs else np.array([bz[0][1][0]])
        py = np.concatenate(ys) if ys else np.array([bz[0][1][1]])
        ein = np.array(bz[0][0]) - np.array(bz[0][1])
        eout = np.array(bz[-1][1]) - np.array(bz[-1][2])
        self.ext_in = ein / (np.linalg.norm(ein) or 1.0)
        self.ext_out = eout / (np.linalg.norm(eout) or 1.0)
        self.mintable = lo
        rng = (hi - lo) / _CM_TABLE
        self.range = 1.0 / rng if rng else 1.0
        tx = lo + rng * np.arange(_CM_TABLE + 1)
        ty = np.empty(_CM_TABLE + 1)
        j = 0
        last = len(px) - 1
        for a, cx in enumerate(tx):
            while j != last and cx >= px[j]:
                j += 1
            if j == 0 or (j == last and cx >= px[j]):
                if abs(cx - px[j]) <= 1e-6:
                    ty[a] = py[j]
                else:
                    ty[a] = self._extend(cx, (px[0], py[0]), (px[-1], py[-1]))
            else:
                f1 = px[j] - px[j - 1]
                f2 = px[j] - cx
                f1 = f2 / f1 if f1 > 1.1920929e-07 else 0.0
                ty[a] = f1 * py[j - 1] + (1.0 - f1) * py[j]
        self.tx, self.ty = tx, ty

    def _extend(self, x: float, first: tuple[float, float], last: tuple[float, float]) -> float:
        if x <= first[0]:
            if not self.extrapolate:
                return float(first[1])
            if self.ext_in[0] == 0.0:
                return float(first[1] + self.ext_in[1] * 10000.0)
            return float(first[1] + self.ext_in[1] * (x - first[0]) / self.ext_in[0])
        if not self.extrapolate:
            return float(last[1])
        if self.ext_out[0] == 0.0:
            return float(last[1] - self.ext_out[1] * 10000.0)
        return float(last[1] + self.ext_out[1] * (x - last[0]) / self.ext_out[0])

    def __call__(self, value: float) -> float:
        fi = (value - self.mintable) * self.range
        if fi < 0.0 or fi > _CM_TABLE:
            return self._extend(value, (self.tx[0], self.ty[0]),
                                (self.tx[_CM_TABLE], self.ty[_CM_TABLE]))
        i = int(fi)
        if i >= _CM_TABLE:
            return float(self.ty[_CM_TABLE])
        fi -= i
        return float((1.0 - fi) * self.ty[i] + fi * self.ty[i + 1])


def curve_tables(mapping: Mapping[str, Any], channels: int, combined: bool
                 ) -> tuple[np.ndarray, float, float]:
    """Cycles' curve table: (256, 4) over [min_x, max_x] of the curves' points.

    ``combined``: RGB Curves, where channel c is ``curve_c(curve_C(x))`` (Cycles'
    ``curvemapping_color_to_array``).
    """
    curves = list(mapping.get("curves", []))
    extrapolate = mapping.get("extend", "EXTRAPOLATED") == "EXTRAPOLATED"
    cmin, cmax = float(mapping.get("clip_min_x", 0.0)), float(mapping.get("clip_max_x", 1.0))
    maps = [CurveMap(c.get("points", []), cmin, cmax, extrapolate) for c in curves]
    used = curves[: (4 if combined else channels)]
    xs_all = [p[0] for c in used for p in c.get("points", [])]
    lo, hi = (min(xs_all), max(xs_all)) if xs_all else (0.0, 1.0)
    if hi <= lo:
        hi = lo + 1.0
    t = lo + np.arange(RAMP_TABLE_SIZE) / (RAMP_TABLE_SIZE - 1) * (hi - lo)
    table = np.zeros((RAMP_TABLE_SIZE, 4))
    for ch in range(min(channels, len(maps))):
        for k, x in enumerate(t):
            base = maps[3](float(x)) if combined and len(maps) > 3 else float(x)
            table[k, ch] = maps[ch](base)
    return table.astype(np.float32), float(lo), float(hi)


def _curve_node(lw: Lowerer, scope: Scope, node: Node, value: IRNode, fac: IRNode,
                combined: bool) -> IRNode | None:
    mapping = node.settings.get("mapping")
    if not isinstance(mapping, Mapping):
        lw.diag(scope, node, "curve node without mapping data: passes its input through")
        return None
    k = 1 if value.type == FLOAT else 3
    table, lo, hi = curve_tables(mapping, k, combined)
    extrapolate = mapping.get("extend", "EXTRAPOLATED") == "EXTRAPOLATED"
    rng = hi - lo
    chans = []
    for ch in range(k):
        x = (value if k == 1 else ir.component(value, ch)) - lo
        look = table_lookup(table, x * (1.0 / rng), interpolate=True, extrapolate=extrapolate)
        chans.append(ir.component(look, ch))
    mapped = chans[0] if k == 1 else ir.construct(value.type, *chans)
    return ir.mix(value, mapped, fac) if k == 1 else value * (1.0 - fac) + mapped * fac


@register_node("ShaderNodeRGBCurve")
def _rgb_curve(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    col = lw.c(scope, node, "Color")
    out = _curve_node(lw, scope, node, col, lw.f(scope, node, "Fac"), True)
    return {"Color": Val(out if out is not None else col, "RGBA")}


@register_node("ShaderNodeVectorCurve")
def _vector_curve(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    vec = lw.v(scope, node, "Vector")
    out = _curve_node(lw, scope, node, vec, lw.f(scope, node, "Fac"), False)
    return {"Vector": Val(out if out is not None else vec, "VECTOR")}


@register_node("ShaderNodeFloatCurve")
def _float_curve(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    val = lw.f(scope, node, "Value")
    out = _curve_node(lw, scope, node, val, lw.f(scope, node, "Factor"), False)
    return {"Value": Val(out if out is not None else val, "VALUE")}


# --------------------------------------------------------------------------- misc


@register_node("ShaderNodeBlackbody")
def _blackbody(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    # Cycles' fit (compiler/blackbody.py); constant temperatures fold like any library op.
    res = lw.lib(scope, node, "blackbody", lw.f(scope, node, "Temperature"))
    return {"Color": Val(res[0], "RGBA")} if res else lw.unsupported(scope, node)


__all__ = ["colorband_evaluate", "ramp_table", "table_lookup", "curve_tables",
           "euler_rows", "rotate", "safe_normalize", "safe_divide_vec"]
