"""Texture, coordinate and geometry nodes lowered to IR; image loading for ``tex2d``.

* Procedural textures call the node library (``tex_noise``, ``tex_white_noise``,
  ``tex_voronoi``, ``tex_magic``, ``tex_wave``, ``tex_brick`` when registered) through
  :func:`lib_texture`, which maps LibFunc parameters to the node's inputs by name (the
  nodelib convention: inputs in socket order, lower-case, then the settings) and enum
  settings through the LibFunc module's tables.  Checker and Gradient are plain IR
  (Cycles' ``svm_checker`` / ``svm_gradient``).  An unlinked Vector is Generated
  (UV for Image Texture), as Cycles' implicit links.
* Image Texture: ``tex2d`` on the image named in the snapshot (the ``image`` attribute is
  the snapshot image name; :func:`load_image` gives the array a backend must bind, in
  Cycles' storage convention), projections FLAT, SPHERE and TUBE (BOX falls back to
  FLAT), every interpolation and extension, and Cycles' post-lookup steps: alpha
  un-association (only when the Alpha output is used) and sRGB decoding of 8-bit sRGB
  images (Cycles keeps them sRGB-encoded and decodes after interpolation).  A missing
  image reads magenta (1, 0, 1), as Cycles' missing-texture colour.
* Environment Texture (equirectangular, mirror ball) for worlds.
* Coordinates: Texture Coordinate, UV Map, Geometry, Object Info, Attribute, Color
  Attribute, Tangent, Camera Data; object-space quantities (the Normal output, Tangent X/Y,
  Normal Map OBJECT space) use the object transform from the snapshot when every
  instance using the material shares one, else the first one (diagnostic).
* Normal Map (all spaces) and Bump.  Bump evaluates the Height sub-graph twice more with
  the geometry inputs offset along a tangent frame of the normal (1e-3 world units):
  ``P`` exactly, ``object``/``generated``/``camera`` through the constant transforms of
  the snapshot; UV and window coordinates cannot be offset (the IR has no screen or UV
  derivatives), so a Height driven by them is flat along those (diagnostic).  The result
  is Cycles' ``normalize(N - distance * surface_gradient)``, mixed by Strength.
"""

from __future__ import annotations

import atexit
import math
import os
import tempfile
from functools import lru_cache
from typing import Any, Mapping

import numpy as np

from .. import ir, nodelib
from ..ir import COLOR, FLOAT, VEC3
from ..ir import Node as IRNode
from ..scene import Image, Node, SceneSnapshot
from .blender_nodes import LIGHT, MATERIAL, WORLD, Lowerer, Scope, Val, register_node
from .converters import safe_normalize

MISSING_COLOR = (1.0, 0.0, 1.0)
#: World-space step of Bump's finite differences.
BUMP_EPSILON = 1e-3

# --------------------------------------------------------------------------- object frames


def object_frames(snapshot: SceneSnapshot, material: str) -> list[tuple[np.ndarray, Any]]:
    """(matrix_world, mesh) of every instance that uses ``material``."""
    out = []
    for inst in snapshot.instances:
        if material in inst.materials:
            out.append((np.asarray(inst.matrix_world, dtype=np.float64),
                        snapshot.meshes.get(inst.mesh)))
    return out


def _frame(lw: Lowerer, scope: Scope, node: Node, what: str) -> tuple[np.ndarray, Any] | None:
    """The one object frame of this material (diagnostic when several differ or none)."""
    frames = object_frames(lw.snapshot, lw.owner) if lw.mode == MATERIAL else []
    if not frames:
        lw.diag(scope, node, f"{what}: no object uses this material; the identity object "
                             "transform is assumed", "info")
        return None
    m0 = frames[0][0]
    if any(not np.allclose(m[:3, :3], m0[:3, :3], atol=1e-9) for m, _ in frames[1:]):
        lw.diag(scope, node, f"{what}: objects using this material have different "
                             "transforms; the first one's is used", "info")
    return frames[0]


def _mat3_rows(m: np.ndarray) -> tuple[IRNode, IRNode, IRNode]:
    return tuple(ir.const(tuple(float(x) for x in m[i]), VEC3) for i in range(3))  # type: ignore


def _apply3(m: np.ndarray, v: IRNode) -> IRNode:
    """Constant 3x3 matrix times an IR vec3."""
    if np.allclose(m, np.eye(3), atol=0.0):
        return v
    return ir.vec3(*(ir.dot(r, v) for r in _mat3_rows(m)))


def _object_normal(lw: Lowerer, scope: Scope, node: Node, n: IRNode) -> IRNode:
    """World normal -> object space (Cycles' object_inverse_normal_transform)."""
    fr = _frame(lw, scope, node, "object-space normal")
    if fr is None:
        return n
    return ir.normalize(_apply3(fr[0][:3, :3].T, n))


def _world_normal(lw: Lowerer, scope: Scope, node: Node, n: IRNode) -> IRNode:
    """Object normal -> world space (Cycles' object_normal_transform)."""
    fr = _frame(lw, scope, node, "object-space normal")
    if fr is None:
        return ir.normalize(n)
    return ir.normalize(_apply3(np.linalg.inv(fr[0][:3, :3]).T, n))


# --------------------------------------------------------------------------- coordinates


@register_node("ShaderNodeTexCoord")
def _tex_coord(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    if node.settings.get("from_instancer"):
        lw.diag(scope, node, "From Instancer is not supported: the instance's own "
                             "coordinates are used")
    outs: dict[str, IRNode] = {}
    if lw.mode != MATERIAL:
        d = lw.geom_position() if lw.mode == WORLD else -lw.light_inputs["L"]
        for key in ("Generated", "Normal", "Object", "Camera", "Window", "Reflection", "UV"):
            outs[key] = d
        if lw.mode == LIGHT:
            lw.diag(scope, node, "texture coordinates in a light tree: the world "
                                 "direction from the light is used", "info")
        outs["UV"] = ir.const((0.0, 0.0, 0.0), VEC3)
        return {k: Val(v, "VECTOR") for k, v in outs.items()}
    outs["Generated"] = ir.geom("generated")
    outs["Normal"] = _object_normal(lw, scope, node, ir.geom("N"))
    outs["UV"] = ir.geom("uv:")
    other = node.settings.get("object") or ""
    if other:
        inst = next((i for i in lw.snapshot.instances if i.object_name == other), None)
        if inst is None:
            lw.diag(scope, node, f"object '{other}' is not a mesh in the scene: the "
                                 "material's own object coordinates are used")
            outs["Object"] = ir.geom("object")
        else:
            minv = np.linalg.inv(np.asarray(inst.matrix_world, dtype=np.float64))
            outs["Object"] = _apply3(minv[:3, :3], ir.geom("P")) + \
                ir.const(tuple(float(x) for x in minv[:3, 3]), VEC3)
    else:
        outs["Object"] = ir.geom("object")
    outs["Camera"] = ir.geom("camera")
    outs["Window"] = ir.geom("window")
    n, i = ir.geom("N"), ir.geom("I")
    outs["Reflection"] = n * (2.0 * ir.dot(n, i)) - i
    return {k: Val(v, "VECTOR") for k, v in outs.items()}


@register_node("ShaderNodeUVMap")
def _uv_map(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    if lw.mode != MATERIAL:
        return {"UV": Val(ir.const((0.0, 0.0, 0.0), VEC3), "VECTOR")}
    if node.settings.get("from_instancer"):
        lw.diag(scope, node, "From Instancer is not supported: the object's UVs are used")
    return {"UV": Val(ir.geom(f"uv:{node.settings.get('uv_map', '') or ''}"), "VECTOR")}


@register_node("ShaderNodeNewGeometry")
def _geometry(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    if lw.mode != MATERIAL:
        n = lw.geom_normal()
        return {"Position": Val(lw.geom_position(), "VECTOR"), "Normal": Val(n, "VECTOR"),
                "True Normal": Val(n, "VECTOR"), "Incoming": Val(lw.geom_incoming(), "VECTOR"),
                "Tangent": Val(ir.const((0.0, 0.0, 0.0), VEC3), "VECTOR"),
                "Parametric": Val(ir.const((0.0, 0.0, 0.0), VEC3), "VECTOR"),
                "Backfacing": Val(ir.const(0.0), "VALUE"),
                "Pointiness": Val(ir.const(0.5), "VALUE"),
                "Random Per Island": Val(ir.const(0.0), "VALUE")}
    return {"Position": Val(ir.geom("P"), "VECTOR"), "Normal": Val(ir.geom("N"), "VECTOR"),
            "Tangent": Val(ir.geom("tangent"), "VECTOR"),
            "True Normal": Val(ir.geom("Ng"), "VECTOR"),
            "Incoming": Val(ir.geom("I"), "VECTOR"),
            "Parametric": Val(ir.geom("parametric"), "VECTOR"),
            "Backfacing": Val(ir.geom("backfacing"), "VALUE"),
            "Pointiness": Val(ir.geom("pointiness"), "VALUE"),
            "Random Per Island": Val(ir.geom("random_per_island"), "VALUE")}


@register_node("ShaderNodeObjectInfo")
def _object_info(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    if lw.mode != MATERIAL:
        return lw.unsupported(scope, node, "Object Info outside a material")
    g = {"Location": "object_info:location", "Color": "object_info:color",
         "Alpha": "object_info:alpha", "Object Index": "object_info:pass_index",
         "Material Index": "object_info:material_index", "Random": "object_info:random"}
    types = {"Location": "VECTOR", "Color": "RGBA"}
    return {k: Val(ir.geom(name), types.get(k, "VALUE")) for k, name in g.items()}


def _vec4_outputs(v4: IRNode) -> tuple[IRNode, IRNode, IRNode, IRNode]:
    xyz = ir.swizzle(v4, "xyz")
    avg = (ir.component(v4, 0) + ir.component(v4, 1) + ir.component(v4, 2)) * (1.0 / 3.0)
    return ir.cast(xyz, COLOR), xyz, avg, ir.component(v4, 3)


@register_node("ShaderNodeAttribute")
def _attribute(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    kind = node.settings.get("attribute_type", "GEOMETRY")
    if kind != "GEOMETRY" or lw.mode != MATERIAL:
        return lw.unsupported(scope, node, f"Attribute of type {kind}")
    name = node.settings.get("attribute_name", "") or ""
    col, vec, fac, alpha = _vec4_outputs(ir.geom(f"attr:{name}"))
    return {"Color": Val(col, "RGBA"), "Vector": Val(vec, "VECTOR"), "Fac": Val(fac, "VALUE"),
            "Alpha": Val(alpha, "VALUE")}


@register_node("ShaderNodeVertexColor")
def _vertex_color(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    if lw.mode != MATERIAL:
        return lw.unsupported(scope, node, "Color Attribute outside a material")
    col, _, _, alpha = _vec4_outputs(ir.geom(f"color_attr:{node.settings.get('layer_name', '')}"))
    return {"Color": Val(col, "RGBA"), "Alpha": Val(alpha, "VALUE")}


@register_node("ShaderNodeTangent")
def _tangent(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    if lw.mode != MATERIAL:
        return lw.unsupported(scope, node, "Tangent outside a material")
    n = ir.geom("N")
    if node.settings.get("direction_type", "RADIAL") == "UV_MAP":
        t = ir.geom(f"tangent:{node.settings.get('uv_map', '') or ''}")
    else:
        axis = node.settings.get("axis", "Z")
        if axis == "Z":
            return {"Tangent": Val(ir.geom("tangent"), "VECTOR")}
        g = ir.geom("generated") - 0.5
        gx, gy, gz = (ir.component(g, i) for i in range(3))
        zero = ir.const(0.0)
        t = ir.vec3(zero, -gz, gy) if axis == "X" else ir.vec3(-gz, zero, gx)
        fr = _frame(lw, scope, node, "radial tangent")
        if fr is not None:
            t = _apply3(np.linalg.inv(fr[0][:3, :3]).T, t)
    return {"Tangent": Val(ir.cross(n, ir.normalize(ir.cross(t, n))), "VECTOR")}


@register_node("ShaderNodeCameraData")
def _camera_data(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    if lw.mode != MATERIAL:
        return lw.unsupported(scope, node, "Camera Data outside a material")
    m = np.asarray(lw.snapshot.camera.matrix_world, dtype=np.float64)
    w2c = np.diag([1.0, 1.0, -1.0]) @ np.linalg.inv(m)[:3, :]  # Cycles: +Z forward
    v = _apply3(w2c[:, :3], ir.geom("P")) + ir.const(tuple(float(x) for x in w2c[:, 3]), VEC3)
    return {"View Vector": Val(ir.normalize(v), "VECTOR"),
            "View Z Depth": Val(ir.component(v, 2), "VALUE"),
            "View Distance": Val(ir.length(v), "VALUE")}


@register_node("ShaderNodeVectorTransform")
def _vector_transform(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    src = node.settings.get("convert_from", "WORLD")
    dst = node.settings.get("convert_to", "OBJECT")
    kind = node.settings.get("vector_type", "VECTOR")
    vec = lw.v(scope, node, "Vector")

    def to_world(space: str) -> np.ndarray:
        if space == "WORLD":
            return np.eye(4)
        if space == "CAMERA":
            return np.asarray(lw.snapshot.camera.matrix_world, dtype=np.float64) \
                @ np.diag([1.0, 1.0, -1.0, 1.0])
        fr = _frame(lw, scope, node, "Vector Transform object space")
        return fr[0] if fr is not None else np.eye(4)

    m = np.linalg.inv(to_world(dst)) @ to_world(src)
    if kind == "POINT":
        out = _apply3(m[:3, :3], vec) + ir.const(tuple(float(x) for x in m[:3, 3]), VEC3)
    elif kind == "NORMAL":
        out = ir.normalize(_apply3(np.linalg.inv(m[:3, :3]).T, vec))
    else:
        out = _apply3(m[:3, :3], vec)
    return {"Vector": Val(out, "VECTOR")}


# --------------------------------------------------------------------------- normals


def _has_tangent_sign() -> bool:
    return "tangent_sign" in ir.GEOM_PREFIXES


@register_node("ShaderNodeNormalMap")
def _normal_map(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    if lw.mode != MATERIAL:
        return {"Normal": Val(lw.geom_normal(), "VECTOR")}
    space = node.settings.get("space", "TANGENT")
    col = lw.c(scope, node, "Color")
    c = (ir.cast(col, VEC3) - 0.5) * 2.0
    n = ir.geom("N")  # faces the viewer (blender_nodes.face_viewer), as Cycles' sd->N
    back = ir.gt(ir.geom("backfacing"), 0.5)
    if space == "TANGENT":
        # Cycles builds the tangent frame on the mesh's own normal (not yet flipped
        # toward the viewer) and flips the result for backfacing hits below.
        n_mesh = ir.select(back, -n, n)
        uv = node.settings.get("uv_map", "") or ""
        t = ir.geom(f"tangent:{uv}")
        if _has_tangent_sign():
            sign = ir.geom(f"tangent_sign:{uv}")
        else:
            sign = ir.const(1.0)
            lw.diag(scope, node, "tangent-space normal map: the IR has no bitangent sign "
                                 "input, +1 is assumed (mirrored UVs flip the green channel)",
                    "info")
        b = ir.cross(n_mesh, t) * sign
        out = safe_normalize(t * ir.component(c, 0) + b * ir.component(c, 1)
                             + n_mesh * ir.component(c, 2))
    else:
        if space in ("BLENDER_OBJECT", "BLENDER_WORLD"):
            c = ir.vec3(ir.component(c, 0), -ir.component(c, 1), -ir.component(c, 2))
        if space in ("OBJECT", "BLENDER_OBJECT"):
            out = _world_normal(lw, scope, node, c)
        else:
            out = safe_normalize(c)
    out = ir.select(back, -out, out)
    strength = lw.f(scope, node, "Strength")
    if not (ir.is_const(strength) and ir.const_value(strength) == 1.0):
        s = ir.maximum(strength, 0.0)
        out = safe_normalize(n + (out - n) * s)
    out = ir.select(ir.eq(ir.dot(out, out), 0.0), n, out)
    return {"Normal": Val(out, "VECTOR")}


def _offset_geometry(lw: Lowerer, scope: Scope, node: Node, height: IRNode,
                     d: IRNode) -> IRNode:
    """``height`` with its geometry inputs moved by world vector ``d``."""
    prog = ir.Program("height", (("h", height),))
    mapping: dict[IRNode, IRNode] = {}
    frame = None
    for n in prog.nodes:
        if n.op != "geom":
            continue
        name = n.attr("name")
        if name == "P":
            mapping[n] = n + d
        elif name in ("object", "generated"):
            if frame is None:
                frame = _frame(lw, scope, node, "Bump of object/generated coordinates")
            m = np.eye(4) if frame is None else frame[0]
            dm = np.linalg.inv(m[:3, :3])
            if name == "generated":
                mesh = frame[1] if frame is not None else None
                size = np.asarray(getattr(mesh, "texspace_size", (1.0, 1.0, 1.0)),
                                  dtype=np.float64)
                size = np.where(size == 0, 1e-12, size)
                dm = np.diag(0.5 / size) @ dm
            mapping[n] = n + _apply3(dm, d)
        elif name == "camera":
            m = np.asarray(lw.snapshot.camera.matrix_world, dtype=np.float64)
            mapping[n] = n + _apply3(np.diag([1.0, 1.0, -1.0]) @ np.linalg.inv(m[:3, :3]), d)
        elif name.startswith("uv:") or name in ("window",) or name.startswith("attr:") \
                or name.startswith("color_attr:"):
            lw.diag(scope, node, f"Bump: the height depends on '{name}', which cannot be "
                                 "offset without surface derivatives (flat along it)", "info")
    if not mapping:
        return height
    return ir.substitute(prog, mapping).output("h")


@register_node("ShaderNodeBump")
def _bump(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    normal_in = lw.normal(scope, node, "Normal")
    if not lw.is_linked(scope, node, "Height") or lw.mode != MATERIAL:
        return {"Normal": Val(normal_in, "VECTOR")}
    h = lw.f(scope, node, "Height")
    strength = ir.maximum(lw.f(scope, node, "Strength"), 0.0)
    scale = lw.f(scope, node, "Distance")
    if node.settings.get("invert"):
        scale = -scale
    from ..lights import orthonormal_basis

    t1, _ = orthonormal_basis(normal_in)
    t2 = ir.cross(normal_in, t1)  # right-handed: t1 x t2 = N
    eps = BUMP_EPSILON
    hx = _offset_geometry(lw, scope, node, h, t1 * eps)
    hy = _offset_geometry(lw, scope, node, h, t2 * eps)
    grad = t1 * ((hx - h) * (1.0 / eps)) + t2 * ((hy - h) * (1.0 / eps))
    out = safe_normalize(normal_in - grad * scale)
    out = ir.select(ir.eq(ir.dot(out, out), 0.0), normal_in,
                    ir.normalize(out * strength + normal_in * (1.0 - strength)))
    # (Cycles 5.0 does not bend the Bump output toward Ng: measured by the node library;
    # the closures that use it do, see principled.valid_reflection_normal.)
    return {"Normal": Val(out, "VECTOR")}


@register_node("ShaderNodeDisplacement")
def _displacement(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    # Cycles' svm_node_displacement: (height - midlevel) * scale along the normal.
    if node.settings.get("space", "OBJECT") == "OBJECT":
        lw.diag(scope, node, "object-space displacement scale is taken in world units",
                "info")
    h = (lw.f(scope, node, "Height") - lw.f(scope, node, "Midlevel")) * lw.f(scope, node,
                                                                          "Scale")
    return {"Displacement": Val(lw.normal(scope, node) * h, "VECTOR")}


@register_node("ShaderNodeVectorDisplacement")
def _vector_displacement(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    lw.diag(scope, node, f"vector displacement in {node.settings.get('space', 'TANGENT')} "
                         "space is taken as a world-space vector", "info")
    v = ir.cast(lw.c(scope, node, "Vector"), VEC3) - lw.f(scope, node, "Midlevel")
    return {"Displacement": Val(v * lw.f(scope, node, "Scale"), "VECTOR")}


def displacement_as_bump(lw: Lowerer, scope: Scope, node: Node, disp: IRNode) -> IRNode:
    """The shading normal of a surface displaced by ``disp`` (Cycles' Bump Only method):
    the height ``dot(disp, N)`` through the same finite differences as the Bump node."""
    n = ir.geom("N")
    h = ir.dot(disp, n)
    from ..lights import orthonormal_basis

    t1, _ = orthonormal_basis(n)
    t2 = ir.cross(n, t1)
    eps = BUMP_EPSILON
    hx = _offset_geometry(lw, scope, node, h, t1 * eps)
    hy = _offset_geometry(lw, scope, node, h, t2 * eps)
    grad = t1 * ((hx - h) * (1.0 / eps)) + t2 * ((hy - h) * (1.0 / eps))
    return ir.normalize(n - grad)


# --------------------------------------------------------------------------- procedural


def _texture_vector(lw: Lowerer, scope: Scope, node: Node, key: str = "Vector") -> IRNode:
    """A texture's Vector input: unlinked is Generated (Cycles' implicit link)."""
    tm = node.settings.get("texture_mapping")
    if isinstance(tm, Mapping) and not _identity_mapping(tm):
        lw.diag(scope, node, "the node's legacy texture mapping is not applied")
    return lw.v(scope, node, key, implicit=lambda: lw.geom_coord("generated", scope, node))


def _identity_mapping(tm: Mapping[str, Any]) -> bool:
    def close(v: Any, ref: tuple[float, ...]) -> bool:
        return v is None or np.allclose(np.asarray(v, dtype=np.float64), ref)

    return (close(tm.get("translation"), (0.0, 0.0, 0.0))
            and close(tm.get("rotation"), (0.0, 0.0, 0.0))
            and close(tm.get("scale"), (1.0, 1.0, 1.0))
            and not tm.get("use_min") and not tm.get("use_max")
            and tm.get("mapping_x", "X") == "X" and tm.get("mapping_y", "Y") == "Y"
            and tm.get("mapping_z", "Z") == "Z")


def _norm(s: str) -> str:
    return s.lower().replace(" ", "_")


def lib_texture(lw: Lowerer, scope: Scope, node: Node, libname: str) -> dict[str, Val] | None:
    """Call a procedural-texture LibFunc, mapping its parameters to the node by name."""
    func = nodelib.LIBRARY.get(libname)
    if func is None:
        return None
    import sys

    module = sys.modules.get(func.numpy.__module__)
    inputs = {_norm(s.name): s for s in node.inputs}
    inputs.update({_norm(s.identifier): s for s in node.inputs})
    args: list[Any] = []
    for pname, ptype in func.params:
        if pname == "vector":
            args.append(_texture_vector(lw, scope, node))
        elif pname in inputs and ptype != "int":
            s = inputs[pname]
            args.append(lw.f(scope, node, s.identifier) if ptype == FLOAT
                        else (lw.c(scope, node, s.identifier) if ptype == COLOR
                              else lw.v(scope, node, s.identifier)))
        elif ptype == "int":
            code = _indexed_setting(node, pname)
            if code is None:
                value = _setting_for(node, pname)
                code = _enum_code(module, value)
            if code is None:
                value = _setting_for(node, pname)
                lw.diag(scope, node, f"{libname}: cannot map setting '{pname}' "
                                     f"({value!r}): outputs are their defaults")
                return None
            args.append(code)
        else:
            lw.diag(scope, node, f"{libname}: no input for parameter '{pname}'")
            return None
    res = ir.lib_call(libname, *args)
    outs: dict[str, Val] = {}
    by_name = {_norm(o.name): o for o in node.outputs}
    by_name.update({_norm(o.identifier): o for o in node.outputs})
    aliases = {"fac": "factor", "value": "fac"}
    for (oname, otype), val in zip(func.outputs, res):
        sock = by_name.get(oname) or by_name.get(aliases.get(oname, ""))
        if sock is None:
            continue
        stype = {"float": "VALUE", "color": "RGBA", "vec3": "VECTOR"}.get(otype, "VALUE")
        outs[sock.identifier] = Val(val, stype)
    return outs


def _indexed_setting(node: Node, pname: str) -> int | None:
    """An int setting through the node library's index (nodelib.index.BLENDER_NODES)."""
    try:
        from ..nodelib.index import BLENDER_NODES
    except ImportError:  # pragma: no cover - older node library
        return None
    entry = BLENDER_NODES.get(node.type)
    if entry is None or pname not in entry.settings:
        return None
    prop, table = entry.settings[pname]
    if "|" in prop:  # e.g. Wave: bands_direction | rings_direction, chosen by wave_type
        props = [p.strip() for p in prop.split("|")]
        key = next((k for k in table if any(node.settings.get(q) == k
                                             for q in node.settings)), None)
        if key is None:
            return None
        which = props[list(table).index(key)] if len(props) == len(table) else props[0]
        value, table = node.settings.get(which), table[key]
    else:
        value = node.settings.get(prop)
    if isinstance(value, str) and value in table:
        return int(table[value])
    if isinstance(value, bool) and value in table:
        return int(table[value])
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return int(value)
    return None


def _setting_for(node: Node, pname: str) -> Any:
    s = node.settings
    if pname in s:
        return s[pname]
    for key, value in s.items():
        if key.endswith(pname) or key.endswith("_" + pname) or pname.endswith(key):
            return value
    if pname == "dimensions":
        for key, value in s.items():
            if key.endswith("dimensions"):
                return value
    return None


def _enum_code(module: Any, value: Any) -> int | None:
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, (int, float)):
        return int(value)
    if isinstance(value, str):
        if len(value) == 2 and value[0].isdigit() and value[1] == "D":
            return int(value[0])  # "1D".."4D" dimensions
        for obj in vars(module).values() if module is not None else ():
            if isinstance(obj, dict) and value in obj and isinstance(obj[value], int):
                return obj[value]
    return None


def _procedural(libname: str):
    def handler(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
        outs = lib_texture(lw, scope, node, libname)
        if outs is None:
            return lw.unsupported(scope, node, f"{node.type} (no node library function "
                                               f"'{libname}')")
        return outs

    return handler


for _idname, _lib in (("ShaderNodeTexNoise", "tex_noise"),
                      ("ShaderNodeTexWhiteNoise", "tex_white_noise"),
                      ("ShaderNodeTexVoronoi", "tex_voronoi"),
                      ("ShaderNodeTexMagic", "tex_magic"),
                      ("ShaderNodeTexWave", "tex_wave"),
                      ("ShaderNodeTexBrick", "tex_brick"),
                      ("ShaderNodeTexGabor", "tex_gabor")):
    register_node(_idname)(_procedural(_lib))


@register_node("ShaderNodeTexChecker")
def _checker(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    outs = lib_texture(lw, scope, node, "tex_checker")
    if outs is not None:
        return outs
    # Fallback without the node library: Cycles' svm_checker in IR.
    p = _texture_vector(lw, scope, node) * lw.f(scope, node, "Scale")
    # Cycles' svm_checker, with its bias against precision issues on unit coordinates.
    p = (p + 0.000001) * 0.999999
    par = [ir.mod(ir.abs_(ir.floor(ir.component(p, i))), 2.0) for i in range(3)]
    same_xy = ir.eq(par[0], par[1])
    z_odd = ir.eq(par[2], 1.0)
    f = ir.select(ir.eq(same_xy, z_odd), ir.const(1.0), ir.const(0.0))
    col = ir.select(ir.eq(same_xy, z_odd), lw.c(scope, node, "Color1"),
                    lw.c(scope, node, "Color2"))
    return {"Color": Val(col, "RGBA"), "Fac": Val(f, "VALUE")}


@register_node("ShaderNodeTexGradient")
def _gradient(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    outs = lib_texture(lw, scope, node, "tex_gradient")
    if outs is not None:
        return outs
    # Fallback without the node library: Cycles' svm_gradient in IR.
    p = _texture_vector(lw, scope, node)
    x, y, z = (ir.component(p, i) for i in range(3))
    kind = node.settings.get("gradient_type", "LINEAR")
    if kind == "LINEAR":
        f = x
    elif kind == "QUADRATIC":
        r = ir.maximum(x, 0.0)
        f = r * r
    elif kind == "EASING":
        r = ir.clamp(x, 0.0, 1.0)
        t = r * r
        f = 3.0 * t - 2.0 * t * r
    elif kind == "DIAGONAL":
        f = (x + y) * 0.5
    elif kind == "RADIAL":
        f = ir.atan2(y, x) * (1.0 / (2.0 * math.pi)) + 0.5
    else:
        r = ir.maximum(0.999999 - ir.sqrt(x * x + y * y + z * z), 0.0)
        f = r * r if kind == "QUADRATIC_SPHERE" else r
    f = ir.saturate(f)
    return {"Color": Val(ir.cast(f, COLOR), "RGBA"), "Fac": Val(f, "VALUE")}


# --------------------------------------------------------------------------- images


_NON_COLOR = ("Non-Color", "Raw", "Generic Data", "Data")
_LINEAR = ("Linear Rec.709", "Linear", "Linear BT.709", "scene_linear", "Linear Rec.2020",
           "Linear CIE-XYZ E", "Linear CIE-XYZ D65", "ACEScg", "ACES2065-1")
_SRGB = ("sRGB", "sRGB Texture", "Filmic sRGB", "AgX Base sRGB")


def _image_path(img: Image) -> str | None:
    """A readable file for the image (packed data goes to a temporary file)."""
    if img.packed_data is not None:
        return _packed_file(img.name, img.file_format, img.packed_data)
    if img.filepath and os.path.isfile(img.filepath):
        return img.filepath
    return None


#: Temporary files holding packed images' data, written by this process: removed when
#: it exits (they were left in the temporary folder, one per packed image per process).
_PACKED_FILES: list[str] = []


@atexit.register
def remove_packed_files() -> None:
    """Delete the temporary files this process wrote for packed images."""
    while _PACKED_FILES:
        path = _PACKED_FILES.pop()
        try:
            os.unlink(path)
        except OSError:
            pass
    _packed_file.cache_clear()


@lru_cache(maxsize=64)
def _packed_file(name: str, fmt: str, data: bytes) -> str:
    ext = {"PNG": ".png", "JPEG": ".jpg", "OPEN_EXR": ".exr", "HDR": ".hdr", "TARGA": ".tga",
           "BMP": ".bmp", "TIFF": ".tif"}.get(fmt, ".img")
    fd, path = tempfile.mkstemp(prefix="lightspeed-packed-", suffix=ext)
    _PACKED_FILES.append(path)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    return path


@lru_cache(maxsize=256)
def _file_spec(path: str) -> tuple[int, int, int, bool] | None:
    """(width, height, channels, is_8bit) of an image file, or None if unreadable."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(path)
    if inp is None:
        return None
    try:
        spec = inp.spec()
        return spec.width, spec.height, spec.nchannels, spec.format == oiio.UINT8
    finally:
        inp.close()


def image_info(snapshot: SceneSnapshot, name: str) -> dict[str, Any] | None:
    """What the frontend needs to know of an image: ``None`` when it cannot be read.

    Keys: ``byte`` (8-bit storage: Cycles decodes sRGB after the lookup), ``colorspace``
    (``srgb``, ``linear`` or ``data``), ``channels``.
    """
    img = snapshot.images.get(name)
    if img is None:
        return None
    cs = img.colorspace
    kind = "data" if cs in _NON_COLOR else ("linear" if cs in _LINEAR else "srgb")
    if img.source == "GENERATED" and img.pixels is not None:
        return {"byte": True, "colorspace": kind, "channels": 4, "known": cs in
                _NON_COLOR + _LINEAR + _SRGB}
    path = _image_path(img)
    spec = _file_spec(path) if path else None
    if spec is None:
        return None
    return {"byte": spec[3], "colorspace": kind, "channels": spec[2],
            "known": cs in _NON_COLOR + _LINEAR + _SRGB}


def _read_straight(path: str) -> np.ndarray:
    """Pixels as stored in the file (float32, (H, W, C)), alpha not premultiplied."""
    from ..imageio import ImageIOError, read_image

    try:
        return read_image(path, unassociated_alpha=True)
    except ImageIOError as exc:
        raise FileNotFoundError(str(exc)) from exc


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """The sRGB EOTF (Cycles' color_srgb_to_linear), elementwise."""
    c = np.asarray(c, dtype=np.float32)
    return np.where(c < 0.04045, np.where(c < 0, 0.0, c / 12.92),
                    ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


def load_image(snapshot: SceneSnapshot, name: str) -> np.ndarray:
    """The array to bind for ``tex2d`` image ``name``: (H, W, 4) float32, row 0 at v = 0.

    Stored as Cycles stores it: 8-bit images keep their encoded values (the IR decodes
    sRGB after the lookup), other images are converted to scene linear (sRGB-encoded
    ones decoded); alpha is associated (premultiplied) unless the image is data, its
    alpha mode is CHANNEL_PACKED/NONE, or it is already premultiplied.
    """
    img = snapshot.images[name]
    info = image_info(snapshot, name)
    if info is None:
        raise FileNotFoundError(f"image '{name}' cannot be read")
    if img.source == "GENERATED" and img.pixels is not None:
        px = np.asarray(img.pixels, dtype=np.float32)
    else:
        px = _read_straight(_image_path(img))[::-1]  # files are top-down; v = 0 is bottom
    h, w = px.shape[:2]
    c = px.shape[2] if px.ndim == 3 else 1
    px = px.reshape(h, w, c)
    if c >= 3:
        rgb = px[..., :3]
    else:
        rgb = np.repeat(px[..., :1], 3, axis=-1)
    alpha = px[..., 3:4] if c >= 4 else (px[..., 1:2] if c == 2 else np.ones((h, w, 1),
                                                                              np.float32))
    if not info["byte"] and info["colorspace"] == "srgb":
        rgb = srgb_to_linear(rgb)
    if img.alpha_mode in ("CHANNEL_PACKED",) or info["colorspace"] == "data":
        pass
    elif img.alpha_mode == "NONE":
        alpha = np.ones_like(alpha)
    elif img.alpha_mode != "PREMUL" and c in (2, 4):
        if info["byte"]:
            # Cycles associates 8-bit pixels in integers: floor(v * a / 255).
            q = np.round(rgb * 255.0) * np.round(alpha * 255.0)
            rgb = np.floor(q / 255.0) / 255.0
        else:
            rgb = rgb * alpha
    return np.ascontiguousarray(np.concatenate([rgb, alpha], axis=-1), dtype=np.float32)


def _alpha_linked(scope: Scope, node: Node) -> bool:
    return any(ln.from_node == node.name and ln.from_socket == "Alpha" and not ln.muted
               for ln in scope.tree.links)


def _image_lookup(lw: Lowerer, scope: Scope, node: Node, uv: IRNode,
                  extension: str) -> tuple[IRNode, IRNode]:
    """tex2d of the node's image plus Cycles' post-lookup steps: (colour, alpha)."""
    name = node.image
    info = image_info(lw.snapshot, name) if name else None
    if info is None:
        what = f"image '{name}' cannot be read" if name else "no image"
        lw.diag(scope, node, f"{what}: the texture reads magenta (1, 0, 1), as in Cycles")
        return ir.const(MISSING_COLOR, COLOR), ir.const(1.0)
    if not info["known"]:
        lw.diag(scope, node, f"colour space '{lw.snapshot.images[name].colorspace}' is "
                             f"treated as {info['colorspace']}", "info")
    interp = node.settings.get("interpolation", "Linear")
    if interp not in ir.TEX_INTERPOLATION:
        interp = "Linear"
    if extension not in ir.TEX_EXTENSION:
        extension = "REPEAT"
    rgba = ir.tex2d(uv, name, interp, extension)
    rgb, alpha = ir.cast(ir.swizzle(rgba, "xyz"), COLOR), ir.component(rgba, 3)
    img = lw.snapshot.images[name]
    if _alpha_linked(scope, node) and info["colorspace"] != "data" \
            and img.alpha_mode not in ("CHANNEL_PACKED", "NONE"):
        keep = ir.or_(ir.eq(alpha, 1.0), ir.eq(alpha, 0.0))
        rgb = ir.select(keep, rgb, rgb / alpha)
    if info["byte"] and info["colorspace"] == "srgb":
        rgb = srgb_to_linear_ir(rgb)
    return rgb, alpha


def srgb_to_linear_ir(c: IRNode) -> IRNode:
    """Cycles' color_srgb_to_linear on an IR colour."""
    parts = []
    for i in range(3):
        x = ir.component(c, i)
        low = ir.select(ir.lt(x, 0.0), ir.const(0.0), x * (1.0 / 12.92))
        high = ir.pow_((x + 0.055) * (1.0 / 1.055), 2.4)
        parts.append(ir.select(ir.lt(x, 0.04045), low, high))
    return ir.color(*parts)


@register_node("ShaderNodeTexImage")
def _tex_image(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    if lw.mode == MATERIAL:
        vec = lw.v(scope, node, "Vector", implicit=lambda: ir.geom("uv:"))
    else:
        vec = lw.v(scope, node, "Vector", implicit=lambda: lw.geom_coord("uv", scope, node))
    proj = node.settings.get("projection", "FLAT")
    if proj == "SPHERE":
        uv = _map_to_sphere((vec - 0.5) * 2.0)
    elif proj == "TUBE":
        uv = _map_to_tube((vec - 0.5) * 2.0)
    else:
        if proj == "BOX":
            lw.diag(scope, node, "BOX projection is not supported: FLAT is used")
        uv = ir.vec2(ir.component(vec, 0), ir.component(vec, 1))
    tm = node.settings.get("texture_mapping")
    if isinstance(tm, Mapping) and not _identity_mapping(tm):
        lw.diag(scope, node, "the node's legacy texture mapping is not applied")
    rgb, alpha = _image_lookup(lw, scope, node, uv, node.settings.get("extension", "REPEAT"))
    return {"Color": Val(rgb, "RGBA"), "Alpha": Val(alpha, "VALUE")}


def _map_to_sphere(co: IRNode) -> IRNode:
    x, y, z = (ir.component(co, i) for i in range(3))
    l2 = ir.dot(co, co)
    u = ir.select(ir.and_(ir.eq(x, 0.0), ir.eq(y, 0.0)), ir.const(0.0),
                  0.5 - ir.atan2(x, y) * (1.0 / (2.0 * math.pi)))
    v = 1.0 - ir.acos(ir.clamp(z / ir.sqrt(l2), -1.0, 1.0)) * (1.0 / math.pi)
    ok = ir.gt(l2, 0.0)
    return ir.vec2(ir.select(ok, u, ir.const(0.0)), ir.select(ok, v, ir.const(0.0)))


def _map_to_tube(co: IRNode) -> IRNode:
    x, y, z = (ir.component(co, i) for i in range(3))
    ln = ir.sqrt(x * x + y * y)
    u = (1.0 - ir.atan2(x / ln, y / ln) * (1.0 / math.pi)) * 0.5
    v = (z + 1.0) * 0.5
    ok = ir.gt(ln, 0.0)
    return ir.vec2(ir.select(ok, u, ir.const(0.0)), ir.select(ok, v, ir.const(0.0)))


@register_node("ShaderNodeTexEnvironment")
def _tex_environment(lw: Lowerer, scope: Scope, node: Node) -> Mapping[str, Val]:
    vec = lw.v(scope, node, "Vector", implicit=lambda: lw.geom_coord("generated", scope, node))
    d = safe_normalize(vec)
    x, y, z = (ir.component(d, i) for i in range(3))
    if node.settings.get("projection", "EQUIRECTANGULAR") == "MIRROR_BALL":
        # Cycles' direction_to_mirrorball.
        div = 2.0 * ir.sqrt(ir.maximum(-0.5 * y + 0.5, 1e-30))
        u = 0.5 * (x / div + 1.0)
        v = 0.5 * (z / div + 1.0)
        uv = ir.vec2(u, v)
        ext = "EXTEND"
    else:
        u = 0.5 - ir.atan2(y, x) * (1.0 / (2.0 * math.pi))
        v = 1.0 - ir.acos(ir.clamp(z, -1.0, 1.0)) * (1.0 / math.pi)
        uv = ir.vec2(u, v)
        ext = "REPEAT"
    rgb, _ = _image_lookup(lw, scope, node, uv, ext)
    return {"Color": Val(rgb, "RGBA")}


__all__ = ["load_image", "image_info", "lib_texture", "object_frames", "srgb_to_linear",
           "srgb_to_linear_ir", "BUMP_EPSILON", "MISSING_COLOR"]
