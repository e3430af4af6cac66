"""Evaluated depsgraph -> :class:`~lightspeed.compiler.scene.SceneSnapshot`.

This is the only code path by which Blender data reaches the compiler.  Everything is
read from the *evaluated* depsgraph (modifiers, geometry nodes, drivers and animation
applied), so the snapshot is what a render engine given that depsgraph would see.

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
* Object Info "Random": Cycles uses ``DepsgraphObjectInstance.random_id`` for
  depsgraph instances and ``hash_uint2(hash_string(object name), 0)`` for real objects,
  scaled by ``1 / 0xFFFFFFFF`` in float32; :func:`cycles_object_random` reproduces it.
* Non-finite vertex positions raise :class:`SnapshotError` naming the object (rather
  than dropping the object): a preview silently missing an object would disagree with
  Cycles without saying why.
* Bad but survivable input (an object with no triangles, a texture file that does not
  exist, a tangent computation Blender refuses) is skipped and reported in
  ``SceneSnapshot.diagnostics``, a list of readable lines naming the object, material,
  node or image.

Motion blur: when ``render.use_motion_blur`` is on, every instance's and the camera's
``matrix_world`` is sampled at shutter open, centre and close (Blender's
``motion_blur_shutter`` and ``motion_blur_position``), once per time for all objects,
by stepping the frame and re-evaluating the depsgraph; the frame is restored afterwards.
For a depsgraph that ``Scene.frame_set`` does not drive (a render engine's), pass the
engine's ``frame_set``.  The default, ``Scene.frame_set``, is a real frame change: like
any frame change in Blender it re-applies animation, so a value edited by hand on an
animated property (not keyed) reverts to its animated value afterwards.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable

import bpy
import numpy as np

from lightspeed.compiler.scene import (
    Attribute,
    Camera,
    DepthOfField,
    Image,
    InterfaceSocket,
    Instance,
    Light,
    Link,
    LinkSet,
    Material,
    Mesh,
    Node,
    NodeTree,
    RenderSettings,
    SceneSnapshot,
    SnapshotError,
    Socket,
    World,
)

__all__ = ["export_scene", "cycles_object_random", "instance_name", "triangle_tangents",
           "FrameSetter"]

#: ``frame_set(frame, subframe)``: step the depsgraph being exported to a time.
FrameSetter = Callable[[int, float], None]

_INT_MAX = 2147483647  # unused persistent_id entries
_NON_MESH_GEOMETRY = {"CURVE", "SURFACE", "FONT", "META"}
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


# --------------------------------------------------------------------------- small helpers


def _matrix(m: Any) -> np.ndarray:
    """A mathutils.Matrix as a (4, 4) float64 array (rows as in Blender)."""
    return np.array(m, dtype=np.float64).reshape(4, 4)


def _get(collection: Any, prop: str, count: int, dtype: Any) -> np.ndarray:
    """``collection.foreach_get(prop)`` into a new flat numpy buffer."""
    buf = np.empty(count, dtype=dtype)
    if count:
        collection.foreach_get(prop, buf)
    return buf


def _hash_string(s: str) -> int:
    # Cycles' hash_string: ``i = i * 37 + c`` over the UTF-8 bytes, unsigned (checked
    # against Cycles renders of Object Info Random for a non-ASCII object name).
    i = 0
    for b in s.encode("utf-8"):
        i = (i * 37 + b) & 0xFFFFFFFF
    return i


def _rot(x: int, k: int) -> int:
    return ((x << k) | (x >> (32 - k))) & 0xFFFFFFFF


def _hash_uint2(kx: int, ky: int) -> int:
    # Jenkins lookup3 "final" mix, as Cycles' hash_uint2 / Blender's BLI_hash_int_2d.
    a = b = c = (0xDEADBEEF + (2 << 2) + 13) & 0xFFFFFFFF
    a = (a + kx) & 0xFFFFFFFF
    b = (b + ky) & 0xFFFFFFFF
    c ^= b
    c = (c - _rot(b, 14)) & 0xFFFFFFFF
    a ^= c
    a = (a - _rot(c, 11)) & 0xFFFFFFFF
    b ^= a
    b = (b - _rot(a, 25)) & 0xFFFFFFFF
    c ^= b
    c = (c - _rot(b, 16)) & 0xFFFFFFFF
    a ^= c
    a = (a - _rot(c, 4)) & 0xFFFFFFFF
    b ^= a
    b = (b - _rot(a, 14)) & 0xFFFFFFFF
    c ^= b
    c = (c - _rot(b, 24)) & 0xFFFFFFFF
    return c


def cycles_object_random(object_name: str, random_id: int | None = None) -> float:
    """Cycles' Object Info "Random" for an object (or a depsgraph instance's random_id).

    Real objects: ``hash_uint2(hash_string(name), 0)``; instances: the instance's
    ``random_id``; both scaled to [0, 1] in float32 as Cycles does.
    """
    rid = _hash_uint2(_hash_string(object_name), 0) if random_id is None else random_id
    rid &= 0xFFFFFFFF
    return float(np.float32(rid) * (np.float32(1.0) / np.float32(0xFFFFFFFF)))


def _plain(v: Any) -> Any:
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
    return tuple(_plain(x) for x in items)


def instance_name(inst: Any) -> str:
    """Snapshot name of a depsgraph instance (before making it unique).

    Real objects keep their object name.  Depsgraph instances are
    ``"<instancer>/<object>#<persistent id>"``, except the mesh a curve, surface, text
    or metaball object evaluates to (Blender yields it as an instance of the object
    itself), which keeps the object's name.
    """
    obj = inst.object
    if not inst.is_instance:
        return obj.name
    parent = inst.parent
    if parent is None:
        return obj.name
    if parent.name == obj.name and parent.type in _NON_MESH_GEOMETRY:
        return obj.name
    pid = ".".join(str(p) for p in inst.persistent_id if p != _INT_MAX)
    return f"{parent.name}/{obj.name}#{pid}"


def _unique(name: str, used: set[str]) -> str:
    if name not in used:
        used.add(name)
        return name
    k = 2
    while f"{name}~{k}" in used:
        k += 1
    used.add(f"{name}~{k}")
    return f"{name}~{k}"


def _motion_times(render: Any) -> list[float]:
    """Shutter open, centre and close relative to the frame (Blender's positions)."""
    s = float(render.motion_blur_shutter)
    pos = render.motion_blur_position
    if pos == "START":
        return [0.0, 0.5 * s, s]
    if pos == "END":
        return [-s, -0.5 * s, 0.0]
    return [-0.5 * s, 0.0, 0.5 * s]


# --------------------------------------------------------------------------- records


@dataclass
class _MeshUse:
    """Per snapshot mesh: which tangents the materials of its instances need."""

    key: str
    object_name: str
    tangent_uvs: set[str] = field(default_factory=set)
    flat: np.ndarray | None = None  # per triangle: flat shaded (Cycles' "not smooth")


# --------------------------------------------------------------------------- exporter


def export_lights(depsgraph: Any) -> list[Light]:
    """Every light instance of an evaluated depsgraph, exported as the snapshot does
    (the viewport reads edited lights with this: one definition of a Light)."""
    ex = _Exporter(depsgraph, None, "none")
    used: set[str] = set()
    for inst in depsgraph.object_instances:
        if inst.object.type == "LIGHT":
            ex._light(inst, used)
    return list(ex.snap.lights)


def export_material(depsgraph: Any, material: Any) -> tuple[Material, dict[str, Any]]:
    """One evaluated material as the snapshot holds it, with the node groups it uses."""
    ex = _Exporter(depsgraph, None, "none")
    m = ex._material(material.evaluated_get(depsgraph))
    return m, dict(ex.snap.node_groups)


class _Exporter:
    """One export pass over an evaluated depsgraph."""

    def __init__(self, depsgraph: Any, frame_set: FrameSetter | None, tangents: str,
                 timings: dict[str, float] | None = None) -> None:
        if tangents not in ("auto", "all", "none"):
            raise ValueError(f"tangents must be 'auto', 'all' or 'none', not {tangents!r}")
        self.dg = depsgraph
        self.scene = depsgraph.scene  # original: frame_set and camera pointer
        self.scene_eval = depsgraph.scene_eval
        self.view_layer = depsgraph.view_layer
        self.frame_set = frame_set
        self.tangent_mode = tangents
        self.timings = timings if timings is not None else {}
        self.snap = SceneSnapshot(name=self.scene.name)
        self.diag = self.snap.diagnostics
        self._mesh_by_ptr: dict[int, _MeshUse] = {}
        self._mesh_keys: set[str] = set()
        self._material_tangents: dict[str, set[str]] = {}
        self._groups_done: set[str] = set()
        self._node_props: dict[str, list[Any]] = {}
        self._node_base = (set(bpy.types.ShaderNode.bl_rna.properties.keys())
                           | set(bpy.types.Node.bl_rna.properties.keys()))

    # ---- top level

    def run(self) -> SceneSnapshot:
        snap = self.snap
        snap.source = bpy.path.abspath(bpy.data.filepath) if bpy.data.filepath else ""
        snap.render = self._render_settings()
        snap.camera = self._camera()
        self._instances_and_lights()
        world = self.scene_eval.world
        if world is not None:
            snap.world = self._world(world)
        if snap.render.use_motion_blur:  # last: it re-evaluates the depsgraph
            self._tick("motion", self._sample_motion_timed())
        snap.validate()
        return snap

    # ---- render settings

    def _render_settings(self) -> RenderSettings:
        sc = self.scene_eval
        r = sc.render
        cycles = getattr(sc, "cycles", None)
        rs = RenderSettings(
            resolution_x=int(r.resolution_x),
            resolution_y=int(r.resolution_y),
            resolution_percentage=int(r.resolution_percentage),
            pixel_aspect_x=float(r.pixel_aspect_x),
            pixel_aspect_y=float(r.pixel_aspect_y),
            film_transparent=bool(r.film_transparent),
            view_transform=sc.view_settings.view_transform,
            look=sc.view_settings.look,
            exposure=float(sc.view_settings.exposure),
            gamma=float(sc.view_settings.gamma),
            display_device=sc.display_settings.display_device,
            frame=int(sc.frame_current),
            fps=float(r.fps) / float(r.fps_base),
            use_motion_blur=bool(r.use_motion_blur),
        )
        if cycles is not None:
            rs.filter_type = cycles.pixel_filter_type
            rs.filter_width = float(cycles.filter_width)
            rs.samples = int(cycles.samples)
        else:
            self.diag.append("render: Cycles settings unavailable; default pixel filter used")
        return rs

    # ---- camera

    def _camera(self) -> Camera:
        cam_obj = self.scene.camera
        if cam_obj is None:
            self.diag.append(f"scene '{self.scene.name}' has no camera: default camera used")
            return Camera()
        ob = cam_obj.evaluated_get(self.dg)
        data = ob.data
        r = self.scene_eval.render
        cam_type = data.type
        if cam_type not in ("PERSP", "ORTHO"):
            self.diag.append(f"camera '{ob.name}': type {cam_type} is not supported; "
                             "exported as perspective")
            cam_type = "PERSP"
        mw = _matrix(ob.matrix_world)
        dof = data.dof
        return Camera(
            name=ob.name,
            type=cam_type,
            matrix_world=mw,
            lens=float(data.lens),
            sensor_width=float(data.sensor_width),
            sensor_height=float(data.sensor_height),
            sensor_fit=data.sensor_fit,
            ortho_scale=float(data.ortho_scale),
            shift_x=float(data.shift_x),
            shift_y=float(data.shift_y),
            clip_start=float(data.clip_start),
            clip_end=float(data.clip_end),
            dof=DepthOfField(
                use=bool(dof.use_dof),
                focus_distance=self._focus_distance(ob, dof, mw),
                fstop=float(dof.aperture_fstop),
                blades=int(dof.aperture_blades),
                rotation=float(dof.aperture_rotation),
                ratio=float(dof.aperture_ratio),
            ),
            shutter=float(r.motion_blur_shutter),
            shutter_position=r.motion_blur_position,
            motion_times=np.zeros(1),
            motion_matrices=mw[None].copy(),
        )

    def _focus_distance(self, cam: Any, dof: Any, mw: np.ndarray) -> float:
        """Focus distance; with a focus object, its distance along the camera axis.

        As Cycles: ``|dot(normalize(camera z), camera position - focus position)|``; a
        bone sub-target of an armature focus object uses the bone's head.
        """
        target = dof.focus_object
        if target is None:
            return float(dof.focus_distance)
        t_eval = target.evaluated_get(self.dg)
        tm = _matrix(t_eval.matrix_world)
        sub = dof.focus_subtarget
        if sub and t_eval.type == "ARMATURE" and t_eval.pose and sub in t_eval.pose.bones:
            tm = tm @ _matrix(t_eval.pose.bones[sub].matrix)
        axis = mw[:3, 2]
        n = float(np.linalg.norm(axis))
        if n == 0.0:
            return float(dof.focus_distance)
        return float(abs(np.dot(axis / n, mw[:3, 3] - tm[:3, 3])))

    # ---- instances and lights

    def _instances_and_lights(self) -> None:
        used: set[str] = set()
        light_used: set[str] = set()
        mesh_objects: set[str] = set()  # non-mesh geometry objects whose mesh we got
        fallback: list[str] = []  # curve-like objects that yielded no mesh instance
        pending_tangents: dict[int, set[str]] = {}
        for inst in self.dg.object_instances:
            obj = inst.object
            otype = obj.type
            if otype == "MESH":
                if inst.is_instance and inst.parent is not None \
                        and inst.parent.type in _NON_MESH_GEOMETRY:
                    mesh_objects.add(inst.parent.name)
                if not inst.is_instance and not inst.show_self:
                    continue
                self._mesh_instance(inst, used, pending_tangents)
            elif otype == "LIGHT":
                self._light(inst, light_used)
            elif otype in _NON_MESH_GEOMETRY and not inst.is_instance and inst.show_self:
                fallback.append(obj.name)
        for name in fallback:
            if name not in mesh_objects:
                self._to_mesh_fallback(name, used)
        if pending_tangents:
            self._add_tangents(pending_tangents)

    def _visibility(self, inst: Any) -> dict[str, bool]:
        obj = inst.object
        parent = inst.parent if inst.is_instance else None

        def flag(name: str) -> bool:
            v = bool(getattr(obj, name, True))
            # Cycles: an instance is visible to a ray type only if its instancer is.
            if parent is not None and parent.name != obj.name:
                v = v and bool(getattr(parent, name, True))
            return v

        holdout = bool(obj.is_holdout) or (parent is not None and bool(parent.is_holdout))
        indirect_only = False
        original = obj.original
        try:
            holdout = holdout or bool(original.holdout_get(view_layer=self.view_layer))
            indirect_only = bool(original.indirect_only_get(view_layer=self.view_layer))
        except (RuntimeError, TypeError, ReferenceError):
            pass  # object not in this view layer (geometry-nodes temporaries)
        return {
            "visible_camera": flag("visible_camera") and not indirect_only,
            "cast_shadow": flag("visible_shadow"),
            "visible_diffuse": flag("visible_diffuse"),
            "visible_glossy": flag("visible_glossy"),
            "visible_transmission": flag("visible_transmission"),
            "holdout": holdout,
        }

    def _slot_materials(self, obj: Any) -> list[str]:
        names = []
        for slot in obj.material_slots:
            mat = slot.material
            if mat is None:
                names.append("")
                continue
            names.append(mat.name)
            if mat.name not in self.snap.materials:
                self.snap.materials[mat.name] = self._material(mat)
        return names

    def _mesh_instance(self, inst: Any, used: set[str],
                       pending_tangents: dict[int, set[str]]) -> None:
        obj = inst.object
        data = obj.data
        if data is None:
            return
        # Named before anything is skipped, exactly as _matrices_now names them.
        name = _unique(instance_name(inst), used)
        materials = self._slot_materials(obj)
        needs = self._tangent_needs(materials)
        ptr = data.as_pointer()
        use = self._mesh_by_ptr.get(ptr)
        if use is None:
            key = self._mesh_key(inst, data)
            use = _MeshUse(key=key, object_name=obj.name, tangent_uvs=set(needs))
            self._mesh_by_ptr[ptr] = use
            mesh, use.flat = self._read_mesh(data, key, obj, needs,
                                             is_instance=inst.is_instance)
            if mesh is None:
                return
            self.snap.meshes[key] = mesh
        else:
            if use.key not in self.snap.meshes:
                return  # zero triangles, reported once
            extra = needs - use.tangent_uvs
            if extra:
                pending_tangents.setdefault(ptr, set()).update(extra)
                use.tangent_uvs |= extra
        self._add_instance(inst, name, use.key, materials)

    def _add_instance(self, inst: Any, name: str, mesh_key: str,
                      materials: list[str]) -> None:
        obj = inst.object
        mw = _matrix(inst.matrix_world)
        parent = inst.parent if inst.is_instance else None
        vis = self._visibility(inst)
        lightgroup = obj.lightgroup or (parent.lightgroup if parent is not None else "")
        random = (cycles_object_random(obj.name, inst.random_id) if inst.is_instance
                  else cycles_object_random(obj.name))
        self.snap.instances.append(Instance(
            name=name,
            object_name=obj.name,
            mesh=mesh_key,
            object_id=len(self.snap.instances) + 1,
            matrix_world=mw,
            motion_times=np.zeros(1),
            motion_matrices=mw[None].copy(),
            materials=materials,
            is_instance=bool(inst.is_instance),
            parent=parent.name if parent is not None else "",
            pass_index=int(obj.pass_index),
            color=tuple(float(c) for c in obj.color),
            random=random,
            lightgroup=lightgroup,
            **vis,
        ))

    def _mesh_key(self, inst: Any, data: Any) -> str:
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
        return _unique(key, self._mesh_keys)

    def _to_mesh_fallback(self, object_name: str, used: set[str]) -> None:
        """Curve-like object for which the depsgraph yielded no mesh: use to_mesh()."""
        obj = self.scene.objects.get(object_name)
        if obj is None:
            return
        ob_eval = obj.evaluated_get(self.dg)
        try:
            me = ob_eval.to_mesh()
        except RuntimeError as exc:
            self.diag.append(f"object '{object_name}': cannot convert to a mesh ({exc})")
            return
        try:
            if me is None or len(me.polygons) == 0:
                return  # a curve without bevel/extrude renders nothing: nothing to say
            materials = self._slot_materials(ob_eval)
            key = _unique(f"{object_name}:{me.name}", self._mesh_keys)
            mesh, _ = self._read_mesh(me, key, ob_eval, self._tangent_needs(materials),
                                      is_instance=False)
            if mesh is None:
                return
            self.snap.meshes[key] = mesh

            class _Fake:  # the attributes _add_instance reads from an instance
                object = ob_eval
                is_instance = False
                parent = None
                random_id = 0
                matrix_world = ob_eval.matrix_world
                persistent_id = (0,)

            self._add_instance(_Fake, _unique(object_name, used), key, materials)
        finally:
            ob_eval.to_mesh_clear()

    # ---- meshes

    def _tangent_needs(self, materials: Iterable[str]) -> set[str]:
        if self.tangent_mode != "auto":
            return set()
        out: set[str] = set()
        for m in materials:
            out |= self._material_tangents.get(m, set())
        return out

    def _read_mesh(self, me: Any, key: str, obj: Any, tangent_uvs: set[str],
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
                self.diag.append(f"object '{obj.name}': mesh '{me.name}' has no triangles; "
                                 "skipped")
            return None, None
        nv = len(me.vertices)
        nl = len(me.loops)
        pos = _get(me.attributes["position"].data, "vector", nv * 3, np.float32).reshape(nv, 3)
        bad = ~np.isfinite(pos).all(axis=1)
        if bad.any():
            raise SnapshotError(
                f"object '{obj.name}': {int(bad.sum())} of {nv} vertex positions are NaN or "
                f"Inf (first at vertex {int(np.argmax(bad))}); fix the geometry")
        loops = _get(me.loop_triangles, "loops", nt * 3, np.int32).reshape(nt, 3)
        cv_attr = me.attributes.get(".corner_vert")
        if cv_attr is not None:
            corner_vert = _get(cv_attr.data, "value", nl, np.int32)
        else:
            corner_vert = _get(me.loops, "vertex_index", nl, np.int32)
        tris = corner_vert[loops]
        tri_face = _get(me.loop_triangle_polygons, "value", nt, np.int32)
        mi_attr = me.attributes.get("material_index")
        if mi_attr is not None and mi_attr.domain == "FACE":
            mi = _get(mi_attr.data, "value", len(me.polygons), np.int32)[tri_face]
        else:
            mi = np.zeros(nt, dtype=np.int32)

        tris = np.ascontiguousarray(tris, dtype=np.int32)
        mi = np.ascontiguousarray(mi, dtype=np.int32)
        t1 = self._tick("mesh_read", t0)
        normals = self._corner_normals(me, loops, tris, tri_face, nv, nl)
        t1 = self._tick("normals", t1)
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
            data = _get(uv.uv, "vector", nl * 2, np.float32).reshape(nl, 2)
            mesh.uv_maps[uv.name] = np.ascontiguousarray(data[loops])
            uv_names.append(uv.name)
            if uv.active_render and not mesh.render_uv:
                mesh.render_uv = uv.name
        active = me.uv_layers.active
        mesh.active_uv = active.name if active is not None else ""
        if not mesh.render_uv and uv_names:
            mesh.render_uv = uv_names[0]
        t1 = self._tick("uvs", t1)
        self._read_attributes(me, mesh, loops, tris, tri_face, set(uv_names))
        t1 = self._tick("attributes", t1)
        flat = _flat_triangles(me, tri_face)
        self._compute_tangents(mesh, flat, tangent_uvs, obj.name)
        t1 = self._tick("tangents", t1)
        mesh.orco = self._orco(me, obj, pos, is_instance)
        self._tick("orco", t1)
        return mesh, flat

    def _tick(self, what: str, since: float) -> float:
        """Add the time since ``since`` to ``timings[what]``; return now."""
        now = time.perf_counter()
        self.timings[what] = self.timings.get(what, 0.0) + (now - since)
        return now

    @staticmethod
    def _corner_normals(me: Any, loops: np.ndarray, tris: np.ndarray, tri_face: np.ndarray,
                        nv: int, nl: int) -> np.ndarray:
        domain = me.normals_domain
        if domain == "POINT":
            vn = _get(me.vertex_normals, "vector", nv * 3, np.float32).reshape(nv, 3)
            return np.ascontiguousarray(vn[tris])
        if domain == "FACE":
            nf = len(me.polygons)
            fn = _get(me.polygon_normals, "vector", nf * 3, np.float32).reshape(nf, 3)
            return np.ascontiguousarray(np.repeat(fn[tri_face][:, None, :], 3, axis=1))
        cn = _get(me.corner_normals, "vector", nl * 3, np.float32).reshape(nl, 3)
        return np.ascontiguousarray(cn[loops])

    def _read_attributes(self, me: Any, mesh: Mesh, loops: np.ndarray, tris: np.ndarray,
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
            raw = _get(attr.data, prop, n * k, dtype).reshape(n, k).astype(np.float32)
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

    def _compute_tangents(self, mesh: Mesh, flat: np.ndarray, tangent_uvs: set[str],
                          object_name: str) -> None:
        """MikkTSpace tangents for the UV maps wanted (see :func:`triangle_tangents`)."""
        if self.tangent_mode == "none" or not mesh.uv_maps:
            return
        if self.tangent_mode == "all":
            wanted = list(mesh.uv_maps)
        else:
            wanted = []
            for uv in sorted(tangent_uvs):
                uv = uv or mesh.render_uv
                if uv in mesh.uv_maps and uv not in wanted:
                    wanted.append(uv)
                elif uv not in mesh.uv_maps:
                    self.diag.append(f"object '{object_name}': a material needs tangents for "
                                     f"UV map '{uv}', which mesh '{mesh.name}' does not have")
        for uv in wanted:
            if uv in mesh.tangents:
                continue
            try:
                mesh.tangents[uv] = triangle_tangents(mesh, uv, flat)
            except RuntimeError as exc:
                self.diag.append(f"object '{object_name}': tangents for UV map '{uv}' of mesh "
                                 f"'{mesh.name}' could not be computed ({_one_line(exc)})")

    def _add_tangents(self, pending: dict[int, set[str]]) -> None:
        """Tangents a later instance's material asked for, on an already-read mesh."""
        t0 = time.perf_counter()
        for ptr, uvs in pending.items():
            use = self._mesh_by_ptr[ptr]
            self._compute_tangents(self.snap.meshes[use.key], use.flat, uvs, use.object_name)
        self._tick("tangents", t0)

    @staticmethod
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
        orco = _get(me.vertices, "undeformed_co", nv * 3, np.float32).reshape(nv, 3)
        if np.array_equal(orco, pos) or not np.isfinite(orco).all():
            return None
        return orco

    # ---- lights

    def _light(self, inst: Any, used: set[str]) -> None:
        obj = inst.object
        data = obj.data
        if data is None:
            return
        name = _unique(instance_name(inst), used)
        cyc = getattr(data, "cycles", None)
        if cyc is not None and getattr(cyc, "is_portal", False):
            self.diag.append(f"light '{name}' is a portal (emits no light): skipped")
            return
        vis = self._visibility(inst)
        node_tree = None
        if data.use_nodes and data.node_tree is not None:
            node_tree = self._tree(data.node_tree, data.name, f"light '{name}'")
        ll = getattr(obj, "light_linking", None)
        lt = Light(
            name=name,
            data_name=data.name,
            type=data.type,
            matrix_world=_matrix(inst.matrix_world),
            color=tuple(float(c) for c in data.color),
            energy=float(data.energy),
            exposure=float(data.exposure),
            normalize=bool(data.normalize),
            radius=float(getattr(data, "shadow_soft_size", 0.0)),
            use_soft_falloff=bool(getattr(data, "use_soft_falloff", True)),
            cast_shadow=bool(data.use_shadow),
            diffuse_factor=float(data.diffuse_factor),
            specular_factor=float(data.specular_factor),
            transmission_factor=float(data.transmission_factor),
            use_temperature=bool(data.use_temperature),
            temperature=float(data.temperature),
            temperature_color=tuple(float(c) for c in data.temperature_color),
            node_tree=node_tree,
            receivers=self._link_set(ll.receiver_collection) if ll is not None else None,
            blockers=self._link_set(ll.blocker_collection) if ll is not None else None,
            lightgroup=obj.lightgroup or "",
            visible_camera=vis["visible_camera"],
            visible_diffuse=vis["visible_diffuse"],
            visible_glossy=vis["visible_glossy"],
            visible_transmission=vis["visible_transmission"],
        )
        if data.type == "SPOT":
            lt.spot_size = float(data.spot_size)
            lt.spot_blend = float(data.spot_blend)
        elif data.type == "AREA":
            lt.shape = data.shape
            lt.size = float(data.size)
            lt.size_y = float(data.size_y)
            lt.spread = float(data.spread)
        elif data.type == "SUN":
            lt.angle = float(data.angle)
        self.snap.lights.append(lt)

    @staticmethod
    def _link_set(collection: Any) -> LinkSet | None:
        """A light/shadow linking collection, child collections flattened."""
        if collection is None:
            return None
        ls = LinkSet(collection=collection.name)

        def add(name: str, state: str) -> None:
            target = ls.include if state == "INCLUDE" else ls.exclude
            if name not in target:
                target.append(name)

        for ob, co in zip(collection.objects, collection.collection_objects):
            add(ob.name, co.light_linking.link_state)
        for child, cc in zip(collection.children, collection.collection_children):
            state = cc.light_linking.link_state
            for ob in child.all_objects:
                add(ob.name, state)
        return ls

    # ---- motion blur

    def _sample_motion_timed(self) -> float:
        t0 = time.perf_counter()
        self._sample_motion()
        return t0

    def _sample_motion(self) -> None:
        """Sample instance and camera transforms over the shutter, once per time."""
        times = _motion_times(self.scene_eval.render)
        scene = self.scene
        frame = int(scene.frame_current)
        subframe = float(scene.frame_subframe)
        frame_set = self.frame_set or (lambda f, sf: scene.frame_set(f, subframe=sf))
        by_time: list[dict[str, np.ndarray]] = []
        cam_by_time: list[np.ndarray] = []
        current = {inst.name: inst.matrix_world for inst in self.snap.instances}
        try:
            for t in times:
                if t == 0.0 and subframe == 0.0:
                    by_time.append(current)
                    cam_by_time.append(self.snap.camera.matrix_world)
                    continue
                absolute = frame + subframe + t
                f = math.floor(absolute)
                sf = absolute - f
                frame_set(int(f), float(sf))
                got = int(self.dg.scene_eval.frame_current)
                if got != int(f):
                    raise SnapshotError(
                        "motion blur: the depsgraph did not follow the frame change "
                        f"(asked for frame {int(f)}, it is at {got}); export a render "
                        "engine's depsgraph with frame_set=engine.frame_set")
                by_time.append(self._matrices_now())
                cam_by_time.append(self._camera_matrix_now())
        finally:
            frame_set(frame, subframe)
        nomotion = self._objects_without_motion()
        missing = []
        for inst in self.snap.instances:
            if inst.object_name in nomotion:
                continue
            mats = []
            for d in by_time:
                m = d.get(inst.name)
                if m is None:
                    missing.append(inst.name)
                    m = inst.matrix_world
                mats.append(m)
            inst.motion_times = np.asarray(times, dtype=np.float64)
            inst.motion_matrices = np.stack(mats).astype(np.float64)
        if missing:
            names = sorted(set(missing))
            self.diag.append("motion blur: instance(s) not present at every shutter time "
                             f"(held still there): {', '.join(names[:10])}"
                             + (" ..." if len(names) > 10 else ""))
        cam = self.snap.camera
        if scene.camera is not None:
            cam.motion_times = np.asarray(times, dtype=np.float64)
            cam.motion_matrices = np.stack(cam_by_time).astype(np.float64)

    def _matrices_now(self) -> dict[str, np.ndarray]:
        """Instance name -> matrix_world for the depsgraph's current time."""
        used: set[str] = set()
        out: dict[str, np.ndarray] = {}
        for inst in self.dg.object_instances:
            obj = inst.object
            if obj.type != "MESH" or obj.data is None:
                continue
            if not inst.is_instance and not inst.show_self:
                continue
            out[_unique(instance_name(inst), used)] = _matrix(inst.matrix_world)
        return out

    def _camera_matrix_now(self) -> np.ndarray:
        cam = self.scene.camera
        if cam is None:
            return self.snap.camera.matrix_world
        return _matrix(cam.evaluated_get(self.dg).matrix_world)

    def _objects_without_motion(self) -> set[str]:
        """Objects with Cycles' per-object motion blur switched off."""
        out = set()
        for inst in self.snap.instances:
            ob = self.scene.objects.get(inst.object_name)
            cyc = getattr(ob, "cycles", None) if ob is not None else None
            if cyc is not None and not cyc.use_motion_blur:
                out.add(inst.object_name)
        return out

    # ---- materials and node trees

    def _material(self, mat: Any) -> Material:
        m = Material(
            name=mat.name,
            diffuse_color=tuple(float(c) for c in mat.diffuse_color),
            roughness=float(mat.roughness),
            metallic=float(mat.metallic),
            pass_index=int(mat.pass_index),
            blend_method=mat.surface_render_method,
            use_backface_culling=bool(mat.use_backface_culling),
        )
        needs: set[str] = set()
        if mat.node_tree is not None:
            m.node_tree = self._tree(mat.node_tree, mat.name, f"material '{mat.name}'")
            needs = self._tree_tangent_needs(mat.node_tree, set())
        self._material_tangents[mat.name] = needs
        return m

    def _tree_tangent_needs(self, tree: Any, seen: set[str]) -> set[str]:
        """UV maps ("" = the mesh's render UV map) whose tangents the tree uses."""
        out: set[str] = set()
        for n in tree.nodes:
            if n.mute:
                continue
            idn = n.bl_idname
            if idn == "ShaderNodeNormalMap" and n.space == "TANGENT":
                out.add(n.uv_map)
            elif idn == "ShaderNodeTangent" and n.direction_type == "UV_MAP":
                out.add(n.uv_map)
            elif idn == "ShaderNodeGroup" and n.node_tree is not None \
                    and n.node_tree.name not in seen:
                seen.add(n.node_tree.name)
                out |= self._tree_tangent_needs(n.node_tree, seen)
        return out

    def _tree(self, tree: Any, name: str, owner: str) -> NodeTree:
        """A node tree as data; groups go to ``snapshot.node_groups`` (recursively)."""
        out = NodeTree(name=name)
        for n in tree.nodes:
            out.nodes.append(self._node(n, owner))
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

    def _group(self, tree: Any, owner: str) -> str:
        key = tree.name
        if key in self._groups_done:
            return key
        self._groups_done.add(key)
        group = self._tree(tree, key, f"node group '{key}' (in {owner})")
        for item in tree.interface.items_tree:
            if item.item_type != "SOCKET":
                continue
            group.interface.append(InterfaceSocket(
                identifier=item.identifier,
                name=item.name,
                in_out=item.in_out,
                type=_socket_type_from_idname(item.socket_type),
                default=_plain(getattr(item, "default_value", None)),
                min_value=_float_or_none(getattr(item, "min_value", None)),
                max_value=_float_or_none(getattr(item, "max_value", None)),
            ))
        self.snap.node_groups[key] = group
        return key

    @staticmethod
    def _socket(s: Any) -> Socket:
        default = _plain(s.default_value) if hasattr(s, "default_value") else None
        return Socket(identifier=s.identifier, name=s.name, type=s.type, default=default,
                      enabled=bool(s.enabled), linked=bool(s.is_linked))

    def _node(self, n: Any, owner: str) -> Node:
        node = Node(
            name=n.name,
            type=n.bl_idname,
            label=n.label,
            mute=bool(n.mute),
            inputs=[self._socket(s) for s in n.inputs],
            outputs=[self._socket(s) for s in n.outputs],
            parent=n.parent.name if n.parent is not None else "",
        )
        where = f"{owner}, node '{n.name}'"
        for ident, kind, fixed, is_flag, is_array in self._props_of(n):
            value = getattr(n, ident)
            if kind == "POINTER":
                if fixed == "Image":
                    if value is not None:
                        node.image = self._image(value, where)
                elif fixed == "NodeTree":
                    if value is not None:
                        node.group = self._group(value, owner)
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
                node.settings[ident] = _plain(value)
        return node

    def _props_of(self, n: Any) -> list[tuple[str, str, str, bool, bool]]:
        """The node type's own RNA properties (those ShaderNode/Node do not have)."""
        idn = n.bl_idname
        props = self._node_props.get(idn)
        if props is None:
            props = []
            for p in n.bl_rna.properties:
                if p.identifier in self._node_base:
                    continue
                fixed = p.fixed_type.identifier if p.type in ("POINTER", "COLLECTION") \
                    and p.fixed_type is not None else ""
                props.append((p.identifier, p.type, fixed,
                              bool(getattr(p, "is_enum_flag", False)),
                              bool(getattr(p, "is_array", False))))
            self._node_props[idn] = props
        return props

    # ---- images

    def _image(self, img: Any, where: str) -> str:
        key = img.name
        if key in self.snap.images:
            self._check_image_file(self.snap.images[key], where)
            return key
        original = getattr(img, "original", img) or img
        packed = original.packed_file
        filepath = ""
        if img.filepath:
            filepath = bpy.path.abspath(img.filepath, library=img.library)
            if os.path.isabs(filepath):
                filepath = os.path.normpath(filepath)
            elif packed is None:  # Blender reads such a path relative to the cwd
                filepath = os.path.abspath(filepath)
            else:
                filepath = ""  # packed under a bare name: there is no file to point to
        entry = Image(
            name=key,
            filepath=filepath if img.source != "GENERATED" else "",
            source=img.source,
            colorspace=img.colorspace_settings.name,
            alpha_mode=img.alpha_mode,
            file_format=img.file_format,
            packed_data=bytes(packed.data) if packed is not None else None,
        )
        entry.size = (int(img.size[0]), int(img.size[1]))
        if img.source == "GENERATED":
            w, h = entry.size
            channels = int(original.channels) or 4
            px = np.empty(w * h * channels, dtype=np.float32)
            if px.size:
                original.pixels.foreach_get(px)
            px = px.reshape(h, w, channels)
            if channels != 4:  # generated images are RGBA; be safe anyway
                full = np.ones((h, w, 4), dtype=np.float32)
                full[..., :min(channels, 4)] = px[..., :4]
                px = full
            entry.pixels = px  # Blender's row order: row 0 is the bottom row
        self.snap.images[key] = entry
        self._check_image_file(entry, where)
        return key

    def _check_image_file(self, entry: Image, where: str) -> None:
        if entry.source != "FILE" or entry.packed_data is not None:
            return
        if entry.filepath and os.path.isfile(entry.filepath):
            return
        path = entry.filepath or "(no file path)"
        line = (f"image '{entry.name}' ({where}): file {path} does not exist and is not "
                "packed; the texture reads as missing (pink in Cycles)")
        if line not in self.diag:
            self.diag.append(line)

    # ---- world

    def _world(self, world: Any) -> World:
        w = World(name=world.name, color=tuple(float(c) for c in world.color))
        tree = world.node_tree
        if tree is None:
            return w
        w.node_tree = self._tree(tree, world.name, f"world '{world.name}'")
        bg = _world_background(tree)
        if bg is not None:
            col = bg.inputs["Color"].default_value
            w.color = (float(col[0]), float(col[1]), float(col[2]))
            w.strength = float(bg.inputs["Strength"].default_value)
        return w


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
        out[:, :3] = _get(tmp.loops, "tangent", nt * 9, np.float32).reshape(nt * 3, 3)
        out[:, 3] = _get(tmp.loops, "bitangent_sign", nt * 3, np.float32)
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
    return _get(attr.data, "value", len(me.polygons), np.bool_)[tri_face]


def _one_line(exc: BaseException | str) -> str:
    return " ".join(str(exc).split())


# --------------------------------------------------------------------------- RNA helpers

_ID_TYPE_CACHE: dict[str, bool] = {}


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
            out[ident] = _plain(v)
    return out


def _world_background(tree: Any) -> Any:
    """The Background node feeding the active World Output (or the first one)."""
    outputs = [n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputWorld"]
    active = [n for n in outputs if n.is_active_output] or outputs
    for out in active:
        surf = out.inputs.get("Surface")
        if surf is not None and surf.is_linked:
            src = surf.links[0].from_node
            if src.bl_idname == "ShaderNodeBackground":
                return src
    for n in tree.nodes:
        if n.bl_idname == "ShaderNodeBackground":
            return n
    return None


# --------------------------------------------------------------------------- entry point


def export_scene(depsgraph: Any, *, frame_set: FrameSetter | None = None,
                 tangents: str = "auto",
                 timings: dict[str, float] | None = None) -> SceneSnapshot:
    """Export an evaluated depsgraph to a validated :class:`SceneSnapshot`.

    ``frame_set(frame, subframe)`` steps the depsgraph for motion blur; by default
    ``depsgraph.scene.frame_set`` (right for a view layer's depsgraph, e.g.
    ``bpy.context.evaluated_depsgraph_get()``); a render engine passes its own
    ``self.frame_set``.  ``tangents``: ``"auto"`` (UV maps materials need), ``"all"``
    or ``"none"``.  Raises :class:`SnapshotError` for input it cannot export (non-finite
    vertex positions); recoverable problems are listed in ``snapshot.diagnostics``.
    ``timings``, when given, receives seconds spent per phase (``mesh_read``,
    ``normals``, ``uvs``, ``attributes``, ``tangents``, ``orco``, ``motion``, ``total``).
    """
    timings = timings if timings is not None else {}
    t0 = time.perf_counter()
    snap = _Exporter(depsgraph, frame_set, tangents, timings).run()
    timings["total"] = timings.get("total", 0.0) + (time.perf_counter() - t0)
    return snap
