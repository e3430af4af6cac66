"""Mesh instances: triangles, split normals, UV maps, attributes, tangents, ORCO.

Geometry is read with ``foreach_get`` into numpy buffers and rearranged with numpy
indexing; there is no per-vertex or per-triangle Python loop.  A few choices, and why:

* Triangle corners come from ``loop_triangles.foreach_get("loops")``; triangle vertices
  are ``corner_vert[loops]`` (the ``.corner_vert`` attribute is a raw array, much faster
  than the computed ``loop_triangles`` ``vertices``), material indices are the
  ``material_index`` face attribute gathered with ``loop_triangle_polygons``.  The tests
  check both equal ``loop_triangles.foreach_get("vertices"/"material_index")``.
* Split normals: Blender stores them on the domain ``Mesh.normals_domain`` says and
  ``corner_normals`` is a gather of that domain, so POINT and FACE meshes read the (raw)
  vertex or face normals and gather them per corner; CORNER meshes read
  ``corner_normals``.  Either way the result equals ``corner_normals`` of each corner.
* Tangents (MikkTSpace via ``Mesh.calc_tangents``) cost about as much as everything else
  together, so by default (``tangents="auto"``) they are computed only for the UV maps
  that a material on the mesh needs them for (a tangent-space Normal Map node, a Tangent
  node in UV-map mode); ``"all"`` computes them for every UV map, ``"none"`` never.
  They are computed as Cycles computes them, MikkTSpace over the triangles (see
  :func:`triangle_tangents`), not over Blender's quads and n-gons.
* Non-finite vertex positions raise :class:`SnapshotError` naming the object (rather
  than dropping the object): a preview silently missing an object would disagree with
  Cycles without saying why.
* An object with no triangles or a tangent computation Blender refuses is skipped and
  reported in ``SceneSnapshot.diagnostics``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Iterable

import bpy
import numpy as np

from lightspeed.compiler.scene import Attribute, Mesh, SnapshotError

from .common import get, one_line, unique
from .context import ExportContext
from .materials import slot_materials
from .objects import add_instance, instance_name

# Mesh attributes that are not "generic" (read elsewhere, or Blender-internal meaning).
_BUILTIN_ATTRIBUTES = {
    "position", "material_index", "sharp_face", "sharp_edge", "custom_normal",
    "crease_vert", "crease_edge", "bevel_weight_vert", "bevel_weight_edge",
}
# data_type -> (components, foreach property, buffer dtype)
_ATTRIBUTE_LAYOUT: dict[str, tuple[int, str, Any]] = {
    "FLOAT": (1, "value", np.float32),
    "INT": (1, "value", np.int32),
    "INT8": (1, "value", np.int32),
    "BOOLEAN": (1, "value", np.bool_),
    "FLOAT2": (2, "vector", np.float32),
    "INT32_2D": (2, "value", np.int32),
    "FLOAT_VECTOR": (3, "vector", np.float32),
    "FLOAT_COLOR": (4, "color", np.float32),
    "BYTE_COLOR": (4, "color", np.float32),  # "color" is scene linear
}


@dataclass
class MeshUse:
    """Per snapshot mesh: which tangents the materials of its instances need."""

    key: str
    object_name: str
    tangent_uvs: set[str] = field(default_factory=set)
    flat: np.ndarray | None = None  # per triangle: flat shaded (Cycles' "not smooth")


# --------------------------------------------------------------------------- instances


def read_mesh_instance(ctx: ExportContext, inst: Any, used: set[str],
                       pending_tangents: dict[int, set[str]]) -> None:
    """Add a mesh instance (and its mesh, the first time the mesh data is seen).

    Tangents a later instance's materials need on an already-read mesh are collected
    in ``pending_tangents`` (mesh pointer -> UV maps) for :func:`add_tangents`.
    """
    obj = inst.object
    data = obj.data
    if data is None:
        return
    # Named before anything is skipped, exactly as motion._matrices_now names them.
    name = unique(instance_name(inst), used)
    materials = slot_materials(ctx, obj)
    needs = tangent_needs(ctx, materials)
    ptr = data.as_pointer()
    use = ctx.mesh_by_ptr.get(ptr)
    if use is None:
        key = _mesh_key(ctx, inst, data)
        use = MeshUse(key=key, object_name=obj.name, tangent_uvs=set(needs))
        ctx.mesh_by_ptr[ptr] = use
        mesh, use.flat = read_mesh(ctx, data, key, obj, needs, is_instance=inst.is_instance)
        if mesh is None:
            return
        ctx.snap.meshes[key] = mesh
    else:
        if use.key not in ctx.snap.meshes:
            return  # zero triangles, reported once
        extra = needs - use.tangent_uvs
        if extra:
            pending_tangents.setdefault(ptr, set()).update(extra)
            use.tangent_uvs |= extra
    add_instance(ctx, inst, name, use.key, materials)


def _mesh_key(ctx: ExportContext, inst: Any, data: Any) -> str:
    """Snapshot key of an evaluated mesh, stable across exports of the same scene.

    An object's own, unmodified mesh data keeps the data name (so objects sharing
    data share the key); evaluated geometry (modifiers, geometry nodes, curves) is
    named after the object that made it.
    """
    obj = inst.object
    original = obj.original
    own = getattr(original, "data", None)
    unmodified = (not inst.is_instance or inst.parent is None
                  or inst.parent.name != obj.name)
    if (unmodified and isinstance(own, bpy.types.Mesh) and own.name == data.name
            and len(original.modifiers) == 0):
        key = data.name
    else:
        owner = inst.parent.name if (inst.is_instance and inst.parent is not None) \
            else obj.name
        key = f"{owner}:{data.name}"
    return unique(key, ctx.mesh_keys)


def read_mesh_fallback(ctx: ExportContext, object_name: str, used: set[str]) -> None:
    """Curve-like object for which the depsgraph yielded no mesh: use to_mesh()."""
    obj = ctx.scene.objects.get(object_name)
    if obj is None:
        return
    ob_eval = obj.evaluated_get(ctx.dg)
    try:
        me = ob_eval.to_mesh()
    except RuntimeError as exc:
        ctx.diag.append(f"object '{object_name}': cannot convert to a mesh ({exc})")
        return
    try:
        if me is None or len(me.polygons) == 0:
            return  # a curve without bevel/extrude renders nothing: nothing to say
        materials = slot_materials(ctx, ob_eval)
        key = unique(f"{object_name}:{me.name}", ctx.mesh_keys)
        mesh, _ = read_mesh(ctx, me, key, ob_eval, tangent_needs(ctx, materials),
                            is_instance=False)
        if mesh is None:
            return
        ctx.snap.meshes[key] = mesh

        class _Fake:  # the attributes add_instance reads from an instance
            object = ob_eval
            is_instance = False
            parent = None
            random_id = 0
            matrix_world = ob_eval.matrix_world
            persistent_id = (0,)

        add_instance(ctx, _Fake, unique(object_name, used), key, materials)
    finally:
        ob_eval.to_mesh_clear()


# --------------------------------------------------------------------------- meshes


def tangent_needs(ctx: ExportContext, materials: Iterable[str]) -> set[str]:
    """The UV maps whose tangents these materials need (in ``"auto"`` mode)."""
    if ctx.tangent_mode != "auto":
        return set()
    out: set[str] = set()
    for m in materials:
        out |= ctx.material_tangents.get(m, set())
    return out


def read_mesh(ctx: ExportContext, me: Any, key: str, obj: Any, tangent_uvs: set[str],
              is_instance: bool) -> tuple[Mesh | None, np.ndarray | None]:
    """Read one evaluated mesh into a triangulated :class:`Mesh` (None: no triangles).

    Also returns which triangles are flat shaded (what tangents need later).
    """
    t0 = time.perf_counter()
    me.calc_loop_triangles()
    nt = len(me.loop_triangles)
    if nt == 0:
        # A geometry-nodes instancer without geometry of its own is normal.
        gn = any(m.type == "NODES" for m in obj.original.modifiers) if not is_instance \
            else True
        if not (gn and len(me.vertices) == 0):
            ctx.diag.append(f"object '{obj.name}': mesh '{me.name}' has no triangles; "
                            "skipped")
        return None, None
    nv = len(me.vertices)
    nl = len(me.loops)
    pos = get(me.attributes["position"].data, "vector", nv * 3, np.float32).reshape(nv, 3)
    bad = ~np.isfinite(pos).all(axis=1)
    if bad.any():
        raise SnapshotError(
            f"object '{obj.name}': {int(bad.sum())} of {nv} vertex positions are NaN or "
            f"Inf (first at vertex {int(np.argmax(bad))}); fix the geometry")
    loops = get(me.loop_triangles, "loops", nt * 3, np.int32).reshape(nt, 3)
    cv_attr = me.attributes.get(".corner_vert")
    if cv_attr is not None:
        corner_vert = get(cv_attr.data, "value", nl, np.int32)
    else:
        corner_vert = get(me.loops, "vertex_index", nl, np.int32)
    tris = corner_vert[loops]
    tri_face = get(me.loop_triangle_polygons, "value", nt, np.int32)
    mi_attr = me.attributes.get("material_index")
    if mi_attr is not None and mi_attr.domain == "FACE":
        mi = get(mi_attr.data, "value", len(me.polygons), np.int32)[tri_face]
    else:
        mi = np.zeros(nt, dtype=np.int32)

    tris = np.ascontiguousarray(tris, dtype=np.int32)
    mi = np.ascontiguousarray(mi, dtype=np.int32)
    t1 = ctx.tick("mesh_read", t0)
    normals = _corner_normals(me, loops, tris, tri_face, nv, nl)
    t1 = ctx.tick("normals", t1)
    mesh = Mesh(
        name=key,
        positions=pos,
        triangles=tris,
        corner_normals=normals,
        material_index=mi,
        texspace_location=tuple(float(x) for x in me.texspace_location),
        texspace_size=tuple(float(x) for x in me.texspace_size),
    )
    uv_names = []
    for uv in me.uv_layers:
        data = get(uv.uv, "vector", nl * 2, np.float32).reshape(nl, 2)
        mesh.uv_maps[uv.name] = np.ascontiguousarray(data[loops])
        uv_names.append(uv.name)
        if uv.active_render and not mesh.render_uv:
            mesh.render_uv = uv.name
    active = me.uv_layers.active
    mesh.active_uv = active.name if active is not None else ""
    if not mesh.render_uv and uv_names:
        mesh.render_uv = uv_names[0]
    t1 = ctx.tick("uvs", t1)
    _read_attributes(me, mesh, loops, tris, tri_face, set(uv_names))
    t1 = ctx.tick("attributes", t1)
    flat = _flat_triangles(me, tri_face)
    _compute_tangents(ctx, mesh, flat, tangent_uvs, obj.name)
    t1 = ctx.tick("tangents", t1)
    mesh.orco = _orco(me, obj, pos, is_instance)
    ctx.tick("orco", t1)
    return mesh, flat


def _corner_normals(me: Any, loops: np.ndarray, tris: np.ndarray, tri_face: np.ndarray,
                    nv: int, nl: int) -> np.ndarray:
    domain = me.normals_domain
    if domain == "POINT":
        vn = get(me.vertex_normals, "vector", nv * 3, np.float32).reshape(nv, 3)
        return np.ascontiguousarray(vn[tris])
    if domain == "FACE":
        nf = len(me.polygons)
        fn = get(me.polygon_normals, "vector", nf * 3, np.float32).reshape(nf, 3)
        return np.ascontiguousarray(np.repeat(fn[tri_face][:, None, :], 3, axis=1))
    cn = get(me.corner_normals, "vector", nl * 3, np.float32).reshape(nl, 3)
    return np.ascontiguousarray(cn[loops])


def _read_attributes(me: Any, mesh: Mesh, loops: np.ndarray, tris: np.ndarray,
                     tri_face: np.ndarray, uv_names: set[str]) -> None:
    color_names = {ca.name for ca in me.color_attributes}
    for attr in me.attributes:
        name = attr.name
        if name.startswith(".") or name in _BUILTIN_ATTRIBUTES or name in uv_names:
            continue
        layout = _ATTRIBUTE_LAYOUT.get(attr.data_type)
        if layout is None or attr.domain not in ("POINT", "CORNER", "FACE"):
            continue  # not readable by a shader Attribute node
        k, prop, dtype = layout
        n = len(attr.data)
        raw = get(attr.data, prop, n * k, dtype).reshape(n, k).astype(np.float32)
        if attr.domain == "POINT":
            per_corner = raw[tris]
        elif attr.domain == "CORNER":
            per_corner = raw[loops]
        else:
            per_corner = np.repeat(raw[tri_face][:, None, :], 3, axis=1)
        at = Attribute(name=name, data_type=attr.data_type, domain=attr.domain,
                       data=np.ascontiguousarray(per_corner))
        if name in color_names:
            mesh.color_attributes[name] = at
        else:
            mesh.attributes[name] = at
    cas = me.color_attributes
    mesh.active_color = cas.active_color_name or ""
    mesh.render_color = cas.default_color_name or ""


def _compute_tangents(ctx: ExportContext, mesh: Mesh, flat: np.ndarray,
                      tangent_uvs: set[str], object_name: str) -> None:
    """MikkTSpace tangents for the UV maps wanted (see :func:`triangle_tangents`)."""
    if ctx.tangent_mode == "none" or not mesh.uv_maps:
        return
    if ctx.tangent_mode == "all":
        wanted = list(mesh.uv_maps)
    else:
        wanted = []
        for uv in sorted(tangent_uvs):
            uv = uv or mesh.render_uv
            if uv in mesh.uv_maps and uv not in wanted:
                wanted.append(uv)
            elif uv not in mesh.uv_maps:
                ctx.diag.append(f"object '{object_name}': a material needs tangents for "
                                f"UV map '{uv}', which mesh '{mesh.name}' does not have")
    for uv in wanted:
        if uv in mesh.tangents:
            continue
        try:
            mesh.tangents[uv] = triangle_tangents(mesh, uv, flat)
        except RuntimeError as exc:
            ctx.diag.append(f"object '{object_name}': tangents for UV map '{uv}' of mesh "
                            f"'{mesh.name}' could not be computed ({one_line(exc)})")


def add_tangents(ctx: ExportContext, pending: dict[int, set[str]]) -> None:
    """Tangents a later instance's material asked for, on an already-read mesh."""
    t0 = time.perf_counter()
    for ptr, uvs in pending.items():
        use = ctx.mesh_by_ptr[ptr]
        _compute_tangents(ctx, ctx.snap.meshes[use.key], use.flat, uvs, use.object_name)
    ctx.tick("tangents", t0)


def _orco(me: Any, obj: Any, pos: np.ndarray, is_instance: bool) -> np.ndarray | None:
    """Undeformed positions when they differ from the evaluated ones (else None).

    Only for a real mesh object with modifiers or shape keys (``undeformed_co`` is
    Blender's ORCO layer, present in render depsgraphs); cheap otherwise.
    """
    if is_instance or obj.type != "MESH":
        return None
    original = obj.original
    own = getattr(original, "data", None)
    if len(original.modifiers) == 0 and not (own is not None and own.shape_keys):
        return None
    nv = pos.shape[0]
    orco = get(me.vertices, "undeformed_co", nv * 3, np.float32).reshape(nv, 3)
    if np.array_equal(orco, pos) or not np.isfinite(orco).all():
        return None
    return orco


# --------------------------------------------------------------------------- tangents


def triangle_tangents(mesh: Mesh, uv: str, flat: np.ndarray | None = None) -> np.ndarray:
    """MikkTSpace tangents of a snapshot mesh's triangles, (T, 3, 4): xyz and sign.

    Computed as Cycles does (``MikkMeshWrapper`` in ``scene/mesh.cpp``): MikkTSpace over
    the *triangles*, with the corner normal on smooth triangles and the geometric
    triangle normal on flat ones (``flat``, per triangle; default: none flat).  Blender's
    own ``calc_tangents`` on the original faces treats quads as quads (different
    tangents on curved quads, up to ~0.1 on a subdivided cube) and refuses n-gons, so a
    temporary all-triangle mesh with the same positions, UVs and, as exact "free"
    custom normals, those normals is handed to ``calc_tangents`` and removed again.
    """
    nt = mesh.triangle_count
    nv = mesh.positions.shape[0]
    tmp = bpy.data.meshes.new(".lightspeed-tangents")
    try:
        tmp.vertices.add(nv)
        tmp.loops.add(nt * 3)
        # The attribute arrays are raw storage: ~20x faster than vertices/loops "co" and
        # "vertex_index", which go through RNA per element.
        tmp.attributes["position"].data.foreach_set(
            "vector", np.ascontiguousarray(mesh.positions, dtype=np.float32).ravel())
        tmp.attributes[".corner_vert"].data.foreach_set(
            "value", np.ascontiguousarray(mesh.triangles, dtype=np.int32).ravel())
        tmp.polygons.add(nt)
        tmp.polygons.foreach_set("loop_start", np.arange(0, nt * 3, 3, dtype=np.int32))
        layer = tmp.uv_layers.new(name="UVMap")
        layer.uv.foreach_set("vector", np.ascontiguousarray(mesh.uv_maps[uv]).ravel())
        normals = mesh.corner_normals
        if flat is not None and flat.any():
            normals = normals.copy()
            normals[flat] = _triangle_normals(mesh.positions, mesh.triangles[flat])[:, None]
        layer_n = tmp.attributes.new("custom_normal", "FLOAT_VECTOR", "CORNER")
        layer_n.data.foreach_set("vector", np.ascontiguousarray(normals).ravel())
        tmp.calc_tangents(uvmap="UVMap")
        out = np.empty((nt * 3, 4), dtype=np.float32)
        out[:, :3] = get(tmp.loops, "tangent", nt * 9, np.float32).reshape(nt * 3, 3)
        out[:, 3] = get(tmp.loops, "bitangent_sign", nt * 3, np.float32)
        return out.reshape(nt, 3, 4)
    finally:
        bpy.data.meshes.remove(tmp)


def _triangle_normals(positions: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Geometric triangle normals, float32, as Cycles' ``Triangle::compute_normal``."""
    v0, v1, v2 = positions[tris[:, 0]], positions[tris[:, 1]], positions[tris[:, 2]]
    n = np.cross(v1 - v0, v2 - v0).astype(np.float32)
    length = np.sqrt(np.einsum("ij,ij->i", n, n)).astype(np.float32)
    out = np.zeros_like(n)
    out[:, 0] = 1.0  # Cycles' answer for a degenerate triangle
    ok = length > 0
    out[ok] = n[ok] / length[ok, None]
    return out


def _flat_triangles(me: Any, tri_face: np.ndarray) -> np.ndarray:
    """Per triangle: whether its face is flat shaded (``sharp_face``)."""
    domain = me.normals_domain
    if domain == "FACE":
        return np.ones(tri_face.shape[0], dtype=bool)
    attr = me.attributes.get("sharp_face")
    if domain == "POINT" or attr is None or attr.domain != "FACE":
        return np.zeros(tri_face.shape[0], dtype=bool)
    return get(attr.data, "value", len(me.polygons), np.bool_)[tri_face]
