"""Depsgraph updates -> relighting edits or a re-bake.

The viewport keeps a *target*: the lights and the editable material-input values the
scene has now (plain :mod:`lightspeed.compiler.scene` data).  Each depsgraph update
either changes the target, which the relighting session can follow with edits
(``set_light``, ``add_light``, ``remove_light``, ``set_material_input``), or changes
something a bake cache was made for (camera, geometry, a non-editable material input,
render resolution, world), which needs a re-bake.

Most of this module is pure logic over plain data (:class:`Update`, :class:`Target`,
:class:`Light`, :class:`Material`), so it is tested without Blender.  The readers the
viewport calls with the real depsgraph only read: :func:`read_updates`,
:func:`read_view_state`, :func:`editable_paths` and :func:`frozen_lights` use nothing but
the objects they are given (tested with stand-ins); :func:`read_lights` and
:func:`read_material` go through the exporter, which imports bpy, only when called.
Importing this module never imports bpy.

Cache identity: :func:`scene_key` hashes the snapshot *without* its lights and without
the values of the editable material inputs (both are edits the cache serves), plus the
bake options.  A light edit therefore never invalidates a cache, and the cache for a
scene is found again from the scene alone after a file reload or an undo.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Sequence

import numpy as np

from lightspeed.compiler.scene import Light, Material, SceneSnapshot

#: Session-editable light properties, in Blender's names (``Session.set_light``).
EDITABLE_LIGHT_FIELDS = ("color", "energy", "exposure", "matrix_world", "radius",
                         "spot_size", "spot_blend", "size", "size_y", "shape", "angle",
                         "cast_shadow", "use_soft_falloff", "diffuse_factor",
                         "specular_factor", "normalize")
#: Object types whose transform or geometry is baked (hider, shading samples, shadows).
GEOMETRY_OBJECT_TYPES = frozenset({"MESH", "CURVE", "CURVES", "SURFACE", "FONT", "META",
                                   "POINTCLOUD", "VOLUME", "GREASEPENCIL"})
#: ID types whose change always means a re-bake (checked against the scene key first).
_REBAKE_ID_TYPES = {"MESH": "mesh", "CURVE": "curve", "CURVES": "curves",
                    "METABALL": "metaball", "IMAGE": "image", "WORLD": "world",
                    "POINTCLOUD": "point cloud", "VOLUME": "volume", "TEXTURE": "texture"}


# --------------------------------------------------------------------------- plain data


@dataclass(frozen=True)
class Update:
    """One ``DepsgraphUpdate`` as plain data."""

    id_type: str  # ID.id_type: OBJECT, LIGHT, MATERIAL, NODETREE, CAMERA, SCENE, MESH...
    name: str
    object_type: str = ""  # Object.type for OBJECT updates (MESH, LIGHT, CAMERA...)
    transform: bool = False
    geometry: bool = False
    shading: bool = False
    embedded: bool = False  # a node tree embedded in a material/world/light


@dataclass
class Target:
    """What the relighting should show: the scene's lights and editable input values."""

    lights: dict[str, Light] = field(default_factory=dict)
    material_values: dict[str, Any] = field(default_factory=dict)  # "Mat.Node.Input"
    frozen: frozenset[str] = frozenset()  # lights whose edits the preview ignores


@dataclass(frozen=True)
class SetLight:
    """``session.set_light(name, **props)``."""

    name: str
    props: dict[str, Any]


@dataclass(frozen=True)
class AddLight:
    """``session.add_light(light)``."""

    light: Light


@dataclass(frozen=True)
class RemoveLight:
    """``session.remove_light(name)``."""

    name: str


@dataclass(frozen=True)
class SetMaterialInput:
    """``session.set_material_input(path, value)``."""

    path: str
    value: Any


Edit = SetLight | AddLight | RemoveLight | SetMaterialInput


@dataclass
class Plan:
    """What a batch of updates asks for."""

    lights_changed: bool = False  # re-read the lights (cheap, every light)
    materials: set[str] = field(default_factory=set)  # materials to re-read
    all_materials: bool = False  # a node group changed: re-read every material
    rebake: list[str] = field(default_factory=list)  # reasons, to verify by scene key

    @property
    def empty(self) -> bool:
        """Nothing to do."""
        return not (self.lights_changed or self.materials or self.all_materials
                    or self.rebake)


# --------------------------------------------------------------------------- sorting


def sort_updates(updates: Iterable[Update], camera: str = "") -> Plan:
    """Sort depsgraph updates into light/material re-reads and re-bake reasons.

    ``camera`` is the scene camera's object name.  Selection-only updates (no
    transform, geometry or shading flag) of objects are ignored; a SCENE update is
    not a reason by itself (render settings and the object set are compared by the
    caller, see :func:`view_reasons`).
    """
    plan = Plan()
    for u in updates:
        if u.id_type == "LIGHT":
            plan.lights_changed = True
        elif u.id_type == "OBJECT":
            if u.object_type == "LIGHT":
                if u.transform or u.geometry or u.shading:
                    plan.lights_changed = True
            elif u.object_type == "CAMERA":
                if u.transform and (not camera or u.name == camera):
                    plan.rebake.append(f"camera '{u.name}' moved")
            elif u.object_type in GEOMETRY_OBJECT_TYPES:
                if u.transform:
                    plan.rebake.append(f"object '{u.name}' moved")
                elif u.geometry:
                    plan.rebake.append(f"object '{u.name}' changed its geometry")
            elif u.object_type == "EMPTY" and u.transform:
                # An empty may instance a collection: what moves with it is baked.
                plan.rebake.append(f"empty '{u.name}' moved")
        elif u.id_type == "CAMERA":
            plan.rebake.append(f"camera data '{u.name}' changed")
        elif u.id_type == "MATERIAL":
            plan.materials.add(u.name)
        elif u.id_type == "NODETREE":
            if not u.embedded:  # a node group: any material may use it
                plan.all_materials = True
                plan.lights_changed = True  # light node trees may use it too
        elif u.id_type in _REBAKE_ID_TYPES:
            if u.id_type != "MESH" or u.geometry:  # mesh "shading" = a material slot
                plan.rebake.append(f"{_REBAKE_ID_TYPES[u.id_type]} '{u.name}' changed")
        elif u.id_type == "COLLECTION" and (u.transform or u.geometry):
            plan.lights_changed = True  # lights may have been (un)linked or hidden
    return plan


@dataclass(frozen=True)
class ViewState:
    """Cheap per-update facts: the scene camera, render settings and the object set."""

    camera: str  # digest of the scene camera (object, transform, lens data)
    render: str  # digest of the render settings a bake depends on
    objects: str  # digest of the set of visible geometry instances


def view_reasons(old: ViewState | None, new: ViewState) -> list[str]:
    """Re-bake reasons from comparing two :class:`ViewState`."""
    if old is None:
        return []
    out = []
    if old.camera != new.camera:
        out.append("the camera changed")
    if old.render != new.render:
        out.append("the render settings changed")
    if old.objects != new.objects:
        out.append("objects were added, removed or hidden")
    return out


# --------------------------------------------------------------------------- light diff


def _plain_value(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return tuple(float(x) for x in v.ravel())
    if isinstance(v, tuple):
        return tuple(_plain_value(x) for x in v)
    if isinstance(v, float):
        return float(v)
    return v


def light_props(lt: Light) -> dict[str, Any]:
    """The session-editable properties of a light, as comparable plain values."""
    return {k: _plain_value(getattr(lt, k)) for k in EDITABLE_LIGHT_FIELDS}


def light_rest(lt: Light) -> str:
    """Digest of everything about a light that ``set_light`` cannot change."""
    rest = {f.name: getattr(lt, f.name) for f in dataclasses.fields(lt)
            if f.name not in EDITABLE_LIGHT_FIELDS}
    return _digest(rest)


def _session_props(props: dict[str, Any]) -> dict[str, Any]:
    """Plain props -> ``set_light`` keyword values (matrix as a 4x4 array)."""
    out = dict(props)
    if "matrix_world" in out:
        out["matrix_world"] = np.asarray(out["matrix_world"], dtype=np.float64).reshape(4, 4)
    return out


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return a == b


def diff_lights(old: dict[str, Light], new: dict[str, Light],
                frozen: Iterable[str] = ()) -> list[Edit]:
    """Edits that turn the lights ``old`` into ``new``; frozen lights are left alone.

    A changed editable property becomes one ``SetLight`` with only the changed
    properties (so an energy edit does not re-trace the light's shadows); a change
    ``set_light`` cannot express (type, node tree, linking, temperature...) becomes
    ``RemoveLight`` + ``AddLight``.
    """
    frozen = set(frozen)
    edits: list[Edit] = []
    for name in old:
        if name not in new and name not in frozen:
            edits.append(RemoveLight(name))
    for name, lt in new.items():
        if name in frozen:
            continue
        before = old.get(name)
        if before is None:
            edits.append(AddLight(copy.deepcopy(lt)))
            continue
        if light_rest(before) != light_rest(lt):
            edits.append(RemoveLight(name))
            edits.append(AddLight(copy.deepcopy(lt)))
            continue
        a, b = light_props(before), light_props(lt)
        changed = {k: v for k, v in b.items() if not _same(a[k], v)}
        if changed:
            edits.append(SetLight(name, _session_props(changed)))
    return edits


def diff_material_values(old: dict[str, Any], new: dict[str, Any]) -> list[Edit]:
    """``SetMaterialInput`` edits for the editable inputs whose value changed."""
    return [SetMaterialInput(path, value) for path, value in new.items()
            if path not in old or not _same(_plain_value(old[path]), _plain_value(value))]


def diff_targets(old: Target, new: Target) -> list[Edit]:
    """All edits from one target to the next (lights frozen in ``new`` excluded; a
    light unfrozen since ``old`` gets the edits made while it was frozen)."""
    return (diff_lights(old.lights, new.lights, new.frozen)
            + diff_material_values(old.material_values, new.material_values))


def carry_frozen(old: Target | None, new: Target) -> Target:
    """``new`` with the frozen lights' state taken from ``old`` (edits ignored meanwhile).

    A light frozen while it exists keeps the state it had when it was frozen, so
    unfreezing it later produces the edits made in between.
    """
    if old is None or not new.frozen:
        return new
    lights = dict(new.lights)
    for name in new.frozen:
        if name in old.lights:
            lights[name] = old.lights[name]
    return Target(lights, dict(new.material_values), new.frozen)


# --------------------------------------------------------------------------- materials


def material_values(materials: Iterable[Material], editable: Iterable[str]) -> dict[str, Any]:
    """Current values of the editable inputs ("Mat.Node.Input") found in ``materials``."""
    want = set(editable)
    out: dict[str, Any] = {}
    if not want:
        return out
    for mat in materials:
        if mat.node_tree is None:
            continue
        prefix = mat.name + "."
        for node in mat.node_tree.nodes:
            for s in node.inputs:
                for key in (f"{prefix}{node.name}.{s.name}",
                            f"{prefix}{node.name}.{s.identifier}"):
                    if key in want and not s.linked:
                        out[key] = s.default
    return out


def material_digest(mat: Material, editable: Iterable[str]) -> str:
    """Digest of a material with its editable inputs' values left out.

    Two materials with the same digest bake the same cache; a difference in an
    editable input's value is an edit, any other difference a re-bake.
    """
    return _digest(_strip_material(mat, set(editable)))


# --------------------------------------------------------------------------- cache key


def _digest(obj: Any) -> str:
    from lightspeed.compiler.scene import plain_digest

    return plain_digest(obj)


def scene_key(snapshot: SceneSnapshot, editable: Iterable[str]) -> str:
    """The part of a snapshot's content hash a bake depends on.

    Lights, the editable inputs' values, the file path and the export diagnostics are
    left out: they are edits (or notes), not what the cache was made for.
    """
    want = set(editable)
    s = copy.copy(snapshot)
    s.lights = []
    s.source = ""
    s.diagnostics = []
    s.materials = {k: _strip_material(m, want) for k, m in snapshot.materials.items()}
    return s.content_hash()


def _strip_material(mat: Material, want: set[str]) -> Material:
    """``mat`` with its editable inputs' (``want``) values set to None (a copy if any)."""
    if mat.node_tree is None or not any(p.startswith(mat.name + ".") for p in want):
        return mat
    m = copy.deepcopy(mat)
    prefix = m.name + "."
    for node in m.node_tree.nodes:
        for s in node.inputs:
            if f"{prefix}{node.name}.{s.name}" in want \
                    or f"{prefix}{node.name}.{s.identifier}" in want:
                s.default = None
    return m


# --------------------------------------------------------------------------- bpy readers


def read_updates(depsgraph: Any) -> list[Update]:
    """``depsgraph.updates`` as :class:`Update` records (call inside view_update or a
    ``depsgraph_update_post`` handler: elsewhere the list is empty)."""
    out = []
    for u in depsgraph.updates:
        ident = u.id
        id_type = getattr(ident, "id_type", "")
        obj_type = getattr(ident, "type", "") if id_type == "OBJECT" else ""
        out.append(Update(id_type=id_type, name=ident.name, object_type=obj_type,
                          transform=bool(u.is_updated_transform),
                          geometry=bool(u.is_updated_geometry),
                          shading=bool(u.is_updated_shading),
                          embedded=bool(getattr(ident, "is_embedded_data", False))))
    return out


def read_lights(depsgraph: Any) -> dict[str, Light]:
    """Every light instance of the evaluated depsgraph, exported as the snapshot does."""
    from .export import export_lights

    return {lt.name: lt for lt in export_lights(depsgraph)}


def read_material(depsgraph: Any, name: str) -> tuple[Material, dict[str, Any]] | None:
    """One material exported as the snapshot does, with the node groups it uses."""
    import bpy

    mat = bpy.data.materials.get(name)
    if mat is None:
        return None
    from .export import export_material

    return export_material(depsgraph, mat)


def material_state(m: Material, groups: dict[str, Any], editable: Iterable[str]
                   ) -> tuple[str, dict[str, Any]]:
    """(digest incl. the node groups it uses, editable values) of an exported material."""
    used = sorted({n.group for n in (m.node_tree.nodes if m.node_tree else []) if n.group})
    return (_digest([material_digest(m, editable)] + [groups[g] for g in used if g in groups]),
            material_values([m], editable))


def read_view_state(depsgraph: Any, bake_options: dict[str, Any]) -> ViewState:
    """The scene camera, the render settings a bake uses and the visible object set."""
    scene = depsgraph.scene_eval
    r = scene.render
    cam = scene.camera
    cam_desc: list[Any] = [None]
    if cam is not None:
        ob = cam.evaluated_get(depsgraph)
        d = ob.data
        cam_desc = [ob.name, [list(row) for row in ob.matrix_world], d.type, d.lens,
                    d.sensor_width, d.sensor_height, d.sensor_fit, d.ortho_scale,
                    d.shift_x, d.shift_y, d.clip_start, d.clip_end, d.dof.use_dof,
                    d.dof.focus_distance, d.dof.aperture_fstop,
                    d.dof.focus_object.name if d.dof.focus_object else ""]
    cycles = getattr(scene, "cycles", None)
    render_desc = [r.resolution_x, r.resolution_y, r.resolution_percentage,
                   r.pixel_aspect_x, r.pixel_aspect_y, r.film_transparent,
                   r.use_motion_blur, r.motion_blur_shutter, scene.frame_current,
                   getattr(cycles, "pixel_filter_type", ""),
                   getattr(cycles, "filter_width", 0.0),
                   scene.world.name if scene.world else "",
                   json.dumps(bake_options, sort_keys=True, default=str)]
    names = sorted(f"{inst.object.name}/{inst.persistent_id[0]}"
                   for inst in depsgraph.object_instances
                   if inst.object.type in GEOMETRY_OBJECT_TYPES)
    return ViewState(camera=_digest(_jsonable(cam_desc)), render=_digest(_jsonable(render_desc)),
                     objects=hashlib.sha256("\n".join(names).encode()).hexdigest())


def _jsonable(v: Any) -> Any:
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, float):
        return float(v)
    if v is None or isinstance(v, (bool, int, str)):
        return v
    return str(v)


def editable_paths(materials: Sequence[Any]) -> list[str]:
    """The "Material.Node.Input" paths marked editable on bpy materials, sorted."""
    out = set()
    for mat in materials:
        props = getattr(mat, "lightspeed", None)
        if props is None:
            continue
        for item in props.editable:
            node = mat.node_tree.nodes.get(item.node) if mat.node_tree else None
            if node is None:
                continue
            sock = next((s for s in node.inputs if s.identifier == item.socket), None)
            if sock is not None:
                out.add(f"{mat.name}.{node.name}.{sock.name}")
    return sorted(out)


def frozen_lights(depsgraph: Any) -> frozenset[str]:
    """Names of the light objects whose light data has Freeze on."""
    out = set()
    for ob in depsgraph.scene.objects:
        if ob.type == "LIGHT" and ob.data is not None:
            props = getattr(ob.data, "lightspeed", None)
            if props is not None and props.freeze:
                out.add(ob.name)
    return frozenset(out)
