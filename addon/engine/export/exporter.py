"""Assembling a :class:`SceneSnapshot` from an evaluated depsgraph.

:func:`export_scene` walks the depsgraph once: render settings, camera, every object
instance (meshes and lights; curve-like objects the depsgraph yields no mesh for go
through ``to_mesh``), the world, and last the motion-blur samples (which re-evaluate
the depsgraph).  :func:`export_lights` and :func:`export_material` export one kind of
data as the snapshot holds it, for the viewport's re-reads after an edit.
"""

from __future__ import annotations

import time
from typing import Any

import bpy

from lightspeed.compiler.scene import Light, Material, SceneSnapshot

from .camera import read_camera
from .context import ExportContext, FrameSetter
from .lights import read_light
from .materials import read_material
from .meshes import add_tangents, read_mesh_fallback, read_mesh_instance
from .motion import sample_motion
from .objects import NON_MESH_GEOMETRY
from .render_settings import read_render_settings
from .world import read_world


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
    ctx = ExportContext(depsgraph, frame_set, tangents, timings)
    snap = ctx.snap
    snap.source = bpy.path.abspath(bpy.data.filepath) if bpy.data.filepath else ""
    snap.render = read_render_settings(ctx)
    snap.camera = read_camera(ctx)
    _instances_and_lights(ctx)
    world = ctx.scene_eval.world
    if world is not None:
        snap.world = read_world(ctx, world)
    if snap.render.use_motion_blur:  # last: it re-evaluates the depsgraph
        t_motion = time.perf_counter()
        sample_motion(ctx)
        ctx.tick("motion", t_motion)
    snap.validate()
    timings["total"] = timings.get("total", 0.0) + (time.perf_counter() - t0)
    return snap


def export_lights(depsgraph: Any) -> list[Light]:
    """Every light instance of an evaluated depsgraph, exported as the snapshot does
    (the viewport reads edited lights with this: one definition of a Light)."""
    ctx = ExportContext(depsgraph, None, "none")
    used: set[str] = set()
    for inst in depsgraph.object_instances:
        if inst.object.type == "LIGHT":
            read_light(ctx, inst, used)
    return list(ctx.snap.lights)


def export_material(depsgraph: Any, material: Any) -> tuple[Material, dict[str, Any]]:
    """One evaluated material as the snapshot holds it, with the node groups it uses."""
    ctx = ExportContext(depsgraph, None, "none")
    m = read_material(ctx, material.evaluated_get(depsgraph))
    return m, dict(ctx.snap.node_groups)


def _instances_and_lights(ctx: ExportContext) -> None:
    """Every object instance of the depsgraph: mesh instances and lights."""
    used: set[str] = set()
    light_used: set[str] = set()
    mesh_objects: set[str] = set()  # non-mesh geometry objects whose mesh we got
    fallback: list[str] = []  # curve-like objects that yielded no mesh instance
    pending_tangents: dict[int, set[str]] = {}
    for inst in ctx.dg.object_instances:
        obj = inst.object
        otype = obj.type
        if otype == "MESH":
            if inst.is_instance and inst.parent is not None \
                    and inst.parent.type in NON_MESH_GEOMETRY:
                mesh_objects.add(inst.parent.name)
            if not inst.is_instance and not inst.show_self:
                continue
            read_mesh_instance(ctx, inst, used, pending_tangents)
        elif otype == "LIGHT":
            read_light(ctx, inst, light_used)
        elif otype in NON_MESH_GEOMETRY and not inst.is_instance and inst.show_self:
            fallback.append(obj.name)
    for name in fallback:
        if name not in mesh_objects:
            read_mesh_fallback(ctx, name, used)
    if pending_tangents:
        add_tangents(ctx, pending_tangents)
