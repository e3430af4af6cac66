"""Shader node trees as data: nodes, sockets, links, node groups, node settings.

A tree is read as :class:`~lightspeed.compiler.scene.NodeTree` (the compiler's
frontend turns it into shader IR); node groups go to ``snapshot.node_groups`` once
each, recursively.  A node's settings are its type's own RNA properties, read
generically (enums, colour ramps, curve mappings, nested structs, image and node-group
pointers), so a node type the compiler learns later needs no change here.
"""

from __future__ import annotations

from typing import Any

import bpy

from lightspeed.compiler.scene import InterfaceSocket, Link, Node, NodeTree, Socket

from .context import ExportContext
from .images import read_image

_SOCKET_TYPE_BY_IDNAME = (
    ("NodeSocketFloat", "VALUE"), ("NodeSocketInt", "INT"), ("NodeSocketBool", "BOOLEAN"),
    ("NodeSocketVector", "VECTOR"), ("NodeSocketColor", "RGBA"),
    ("NodeSocketShader", "SHADER"), ("NodeSocketString", "STRING"),
    ("NodeSocketMenu", "MENU"), ("NodeSocketRotation", "ROTATION"),
    ("NodeSocketMatrix", "MATRIX"), ("NodeSocketClosure", "CLOSURE"),
    ("NodeSocketBundle", "BUNDLE"), ("NodeSocketObject", "OBJECT"),
    ("NodeSocketImage", "IMAGE"), ("NodeSocketGeometry", "GEOMETRY"),
    ("NodeSocketCollection", "COLLECTION"), ("NodeSocketMaterial", "MATERIAL"),
    ("NodeSocketTexture", "TEXTURE"),
)
_NODE_BASE: set[str] = set()  # the properties every ShaderNode has (filled on first use)
_ID_TYPE_CACHE: dict[str, bool] = {}


# --------------------------------------------------------------------------- trees


def read_tree(ctx: ExportContext, tree: Any, name: str, owner: str) -> NodeTree:
    """A node tree as data; groups go to ``snapshot.node_groups`` (recursively).

    ``owner`` names what the tree belongs to in diagnostics ("material 'Gold'").
    """
    out = NodeTree(name=name)
    for n in tree.nodes:
        out.nodes.append(_node(ctx, n, owner))
    for ln in tree.links:
        out.links.append(Link(
            from_node=ln.from_node.name,
            from_socket=ln.from_socket.identifier,
            to_node=ln.to_node.name,
            to_socket=ln.to_socket.identifier,
            muted=bool(ln.is_muted),
            valid=bool(ln.is_valid),
        ))
    return out


def _group(ctx: ExportContext, tree: Any, owner: str) -> str:
    key = tree.name
    if key in ctx.groups_done:
        return key
    ctx.groups_done.add(key)
    group = read_tree(ctx, tree, key, f"node group '{key}' (in {owner})")
    for item in tree.interface.items_tree:
        if item.item_type != "SOCKET":
            continue
        group.interface.append(InterfaceSocket(
            identifier=item.identifier,
            name=item.name,
            in_out=item.in_out,
            type=_socket_type_from_idname(item.socket_type),
            default=plain(getattr(item, "default_value", None)),
            min_value=_float_or_none(getattr(item, "min_value", None)),
            max_value=_float_or_none(getattr(item, "max_value", None)),
        ))
    ctx.snap.node_groups[key] = group
    return key


def _socket(s: Any) -> Socket:
    default = plain(s.default_value) if hasattr(s, "default_value") else None
    return Socket(identifier=s.identifier, name=s.name, type=s.type, default=default,
                  enabled=bool(s.enabled), linked=bool(s.is_linked))


def _node(ctx: ExportContext, n: Any, owner: str) -> Node:
    node = Node(
        name=n.name,
        type=n.bl_idname,
        label=n.label,
        mute=bool(n.mute),
        inputs=[_socket(s) for s in n.inputs],
        outputs=[_socket(s) for s in n.outputs],
        parent=n.parent.name if n.parent is not None else "",
    )
    where = f"{owner}, node '{n.name}'"
    for ident, kind, fixed, is_flag, _is_array in node_properties(ctx, n):
        value = getattr(n, ident)
        if kind == "POINTER":
            if fixed == "Image":
                if value is not None:
                    node.image = read_image(ctx, value, where)
            elif fixed == "NodeTree":
                if value is not None:
                    node.group = _group(ctx, value, owner)
            elif fixed == "ColorRamp":
                node.settings[ident] = _color_ramp(value) if value is not None else None
            elif fixed == "CurveMapping":
                node.settings[ident] = _curve_mapping(value) if value is not None else None
            elif value is None:
                node.settings[ident] = "" if _is_id_type(fixed) else None
            elif isinstance(value, bpy.types.ID):
                node.settings[ident] = value.name
                if ident in ("script", "ies") and isinstance(value, bpy.types.Text):
                    # OSL script / IES profile embedded in the file: keep its text.
                    node.settings[f"{ident}_text"] = value.as_string()
            else:
                node.settings[ident] = _struct(value, depth=2)
        elif kind == "COLLECTION":
            node.settings[ident] = [_struct(item, depth=1) for item in value]
        elif kind == "ENUM" and is_flag:
            node.settings[ident] = tuple(sorted(value))
        else:
            node.settings[ident] = plain(value)
    return node


def node_properties(ctx: ExportContext, n: Any) -> list[tuple[str, str, str, bool, bool]]:
    """The node type's own RNA properties (those ShaderNode/Node do not have), as
    (identifier, type, fixed type, is enum flag, is array); read once per node type."""
    idn = n.bl_idname
    props = ctx.node_props.get(idn)
    if props is None:
        if not _NODE_BASE:
            _NODE_BASE.update(bpy.types.ShaderNode.bl_rna.properties.keys())
            _NODE_BASE.update(bpy.types.Node.bl_rna.properties.keys())
        props = []
        for p in n.bl_rna.properties:
            if p.identifier in _NODE_BASE:
                continue
            fixed = p.fixed_type.identifier if p.type in ("POINTER", "COLLECTION") \
                and p.fixed_type is not None else ""
            props.append((p.identifier, p.type, fixed,
                          bool(getattr(p, "is_enum_flag", False)),
                          bool(getattr(p, "is_array", False))))
        ctx.node_props[idn] = props
    return props


# --------------------------------------------------------------------------- RNA values


def plain(v: Any) -> Any:
    """An RNA value as a plain Python value (float/int/bool/str/tuple/None)."""
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    if isinstance(v, bpy.types.ID):
        return v.name
    if isinstance(v, (bytes, bytearray)):
        return bytes(v).decode("utf-8", "replace")
    if isinstance(v, (set, frozenset)):
        return tuple(sorted(str(x) for x in v))
    try:
        items = list(v)
    except TypeError:
        return None
    return tuple(plain(x) for x in items)


def _is_id_type(type_name: str) -> bool:
    """Whether an RNA struct name is an ID type (Object, Text, Image, ...)."""
    hit = _ID_TYPE_CACHE.get(type_name)
    if hit is None:
        cls = getattr(bpy.types, type_name, None)
        hit = isinstance(cls, type) and issubclass(cls, bpy.types.ID)
        _ID_TYPE_CACHE[type_name] = hit
    return hit


def _float_or_none(v: Any) -> float | None:
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return float(v)
    return None


def _socket_type_from_idname(idname: str) -> str:
    for prefix, kind in _SOCKET_TYPE_BY_IDNAME:
        if idname.startswith(prefix):
            return kind
    return idname


def _color_ramp(ramp: Any) -> dict[str, Any]:
    """A ColorRamp: interpolation, modes and elements as [position, r, g, b, a]."""
    return {
        "interpolation": ramp.interpolation,
        "color_mode": ramp.color_mode,
        "hue_interpolation": ramp.hue_interpolation,
        "elements": [[float(e.position), *(float(c) for c in e.color)]
                     for e in ramp.elements],
    }


def _curve_mapping(cm: Any) -> dict[str, Any]:
    """A CurveMapping: every curve's points as [x, y, handle_type], plus clipping."""
    return {
        "tone": getattr(cm, "tone", "STANDARD"),
        "extend": cm.extend,
        "use_clip": bool(cm.use_clip),
        "clip_min_x": float(cm.clip_min_x),
        "clip_min_y": float(cm.clip_min_y),
        "clip_max_x": float(cm.clip_max_x),
        "clip_max_y": float(cm.clip_max_y),
        "black_level": tuple(float(c) for c in cm.black_level),
        "white_level": tuple(float(c) for c in cm.white_level),
        "curves": [{"points": [[float(p.location[0]), float(p.location[1]), p.handle_type]
                               for p in curve.points]}
                   for curve in cm.curves],
    }


def _struct(s: Any, depth: int) -> Any:
    """A nested RNA struct (TexMapping, ColorMapping, ImageUser, ...) as a dict."""
    if s is None:
        return None
    if isinstance(s, bpy.types.ID):
        return s.name
    out: dict[str, Any] = {}
    for p in s.bl_rna.properties:
        ident = p.identifier
        if ident == "rna_type":
            continue
        v = getattr(s, ident)
        if p.type == "POINTER":
            fixed = p.fixed_type.identifier if p.fixed_type is not None else ""
            if fixed == "ColorRamp":
                out[ident] = _color_ramp(v) if v is not None else None
            elif fixed == "CurveMapping":
                out[ident] = _curve_mapping(v) if v is not None else None
            elif isinstance(v, bpy.types.ID) or v is None:
                out[ident] = v.name if v is not None else ""
            elif depth > 0:
                out[ident] = _struct(v, depth - 1)
        elif p.type == "COLLECTION":
            if depth > 0:
                out[ident] = [_struct(x, depth - 1) for x in v]
        elif p.type == "ENUM" and getattr(p, "is_enum_flag", False):
            out[ident] = tuple(sorted(v))
        else:
            out[ident] = plain(v)
    return out
