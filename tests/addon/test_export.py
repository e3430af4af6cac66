"""The depsgraph exporter reproduces exactly what bpy says about a scene.

Every scene in ``blender_scenes`` plus small targeted scenes built here is exported and
compared with bpy, read through a different path from the exporter's where possible:
counts, positions, per-corner normals, UVs, attributes, tangents, transforms (motion
samples included), lights, camera, node trees and images.  Bad input is reported, not
crashed on; a .blend is read in a subprocess with its scripts never run.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any, Callable

import bpy
import numpy as np
import pytest


import blender_scenes  # noqa: E402

from lightspeed.addon.engine import batch  # noqa: E402
from lightspeed.addon.engine.export import (  # noqa: E402
    cycles_object_random,
    export_scene,
    instance_name,
    triangle_tangents,
)
from lightspeed.compiler.blendfile import BlendLoadError, load_blend  # noqa: E402
from lightspeed.compiler.scene import SceneSnapshot, SnapshotError, differences  # noqa: E402

pytestmark = pytest.mark.blender


# --------------------------------------------------------------------------- building


def _reset() -> bpy.types.Scene:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


def _mesh(name: str, verts: list, faces: list) -> bpy.types.Mesh:
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts, [], faces)
    me.update()
    return me


def _cube_mesh(name: str, size: float = 1.0) -> bpy.types.Mesh:
    s = 0.5 * size
    v = [(-s, -s, -s), (s, -s, -s), (s, s, -s), (-s, s, -s),
         (-s, -s, s), (s, -s, s), (s, s, s), (-s, s, s)]
    f = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]
    me = _mesh(name, v, f)
    uv = me.uv_layers.new(name="UVMap")
    coords = np.array([(0, 0), (1, 0), (1, 1), (0, 1)] * 6, dtype=np.float32)
    uv.uv.foreach_set("vector", coords.ravel())
    return me


def _link(scene_or_coll: Any, obj: bpy.types.Object) -> bpy.types.Object:
    coll = scene_or_coll.collection if isinstance(scene_or_coll, bpy.types.Scene) \
        else scene_or_coll
    coll.objects.link(obj)
    return obj


def _object(scene: Any, name: str, data: Any, location=(0.0, 0.0, 0.0)) -> bpy.types.Object:
    ob = bpy.data.objects.new(name, data)
    ob.location = location
    return _link(scene, ob)


def _png(path: Path, w: int = 4, h: int = 2) -> Path:
    """Write a small PNG with Blender (deterministic pixels)."""
    img = bpy.data.images.new("tmp_png", w, h)
    px = np.linspace(0.0, 1.0, w * h * 4, dtype=np.float32)
    img.pixels.foreach_set(px)
    img.filepath_raw = str(path)
    img.file_format = "PNG"
    img.save()
    bpy.data.images.remove(img)
    return path


def _principled_material(name: str, assets: Path, color=(0.8, 0.2, 0.1, 1.0)
                         ) -> bpy.types.Material:
    """A material with most node kinds the exporter special-cases."""
    mat = bpy.data.materials.new(name)
    nt = mat.node_tree
    bsdf = nt.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = color
    bsdf.inputs["Roughness"].default_value = 0.37
    ramp = nt.nodes.new("ShaderNodeValToRGB")
    ramp.name = "Ramp"
    ramp.color_ramp.interpolation = "EASE"
    ramp.color_ramp.elements.new(0.4).color = (0.1, 0.5, 0.9, 1.0)
    math_node = nt.nodes.new("ShaderNodeMath")
    math_node.name = "Mul"
    math_node.operation = "MULTIPLY"
    math_node.inputs[1].default_value = 0.75
    curve = nt.nodes.new("ShaderNodeRGBCurve")
    curve.name = "Curves"
    curve.mapping.curves[3].points.new(0.3, 0.6)
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.name = "Packed Texture"
    png = _png(assets / f"{name}_packed.png")
    img = bpy.data.images.load(str(png))
    img.name = f"{name}Packed"
    img.pack()
    tex.image = img
    gen = nt.nodes.new("ShaderNodeTexImage")
    gen.name = "Generated Texture"
    gen.image = bpy.data.images.new(f"{name}Generated", 3, 2)
    nmap = nt.nodes.new("ShaderNodeNormalMap")
    nmap.name = "Normal Map"
    reroute = nt.nodes.new("NodeReroute")
    frame = nt.nodes.new("NodeFrame")
    frame.name = "Frame"
    math_node.parent = frame
    muted = nt.nodes.new("ShaderNodeInvert")
    muted.name = "Muted Invert"
    muted.mute = True
    group = nt.nodes.new("ShaderNodeGroup")
    group.name = "Group"
    group.node_tree = _node_group()
    nt.links.new(tex.outputs["Alpha"], math_node.inputs[0])
    nt.links.new(math_node.outputs[0], ramp.inputs["Fac"])
    nt.links.new(ramp.outputs["Color"], curve.inputs["Color"])
    nt.links.new(curve.outputs["Color"], muted.inputs["Color"])
    nt.links.new(muted.outputs["Color"], reroute.inputs[0])
    nt.links.new(reroute.outputs[0], group.inputs[0])
    nt.links.new(group.outputs[0], bsdf.inputs["Base Color"])
    nt.links.new(gen.outputs["Color"], nmap.inputs["Color"])
    nt.links.new(nmap.outputs["Normal"], bsdf.inputs["Normal"])
    return mat


def _node_group() -> bpy.types.NodeTree:
    existing = bpy.data.node_groups.get("Tint")
    if existing is not None:
        return existing
    inner = bpy.data.node_groups.new("Gain", "ShaderNodeTree")
    inner.interface.new_socket("Value", in_out="INPUT", socket_type="NodeSocketFloat")
    inner.interface.new_socket("Value", in_out="OUTPUT", socket_type="NodeSocketFloat")
    gi, go = inner.nodes.new("NodeGroupInput"), inner.nodes.new("NodeGroupOutput")
    m = inner.nodes.new("ShaderNodeMath")
    m.operation = "POWER"
    inner.links.new(gi.outputs[0], m.inputs[0])
    inner.links.new(m.outputs[0], go.inputs[0])
    outer = bpy.data.node_groups.new("Tint", "ShaderNodeTree")
    sock = outer.interface.new_socket("Color", in_out="INPUT", socket_type="NodeSocketColor")
    sock.default_value = (0.2, 0.4, 0.6, 1.0)
    outer.interface.new_socket("Color", in_out="OUTPUT", socket_type="NodeSocketColor")
    gi, go = outer.nodes.new("NodeGroupInput"), outer.nodes.new("NodeGroupOutput")
    sep = outer.nodes.new("ShaderNodeSeparateColor")
    comb = outer.nodes.new("ShaderNodeCombineColor")
    g = outer.nodes.new("ShaderNodeGroup")
    g.node_tree = inner
    outer.links.new(gi.outputs[0], sep.inputs[0])
    outer.links.new(sep.outputs[0], g.inputs[0])
    outer.links.new(g.outputs[0], comb.inputs[0])
    outer.links.new(comb.outputs[0], go.inputs[0])
    return outer


def build_targeted(assets: Path) -> bpy.types.Scene:
    """Shared data, object-level material links, collection instances, attributes of
    every domain, several normals domains, all light types with linking, DOF, motion."""
    scene = _reset()
    assets.mkdir(parents=True, exist_ok=True)
    data_mat = _principled_material("DataMat", assets)
    obj_mat = bpy.data.materials.new("ObjMat")
    plain = bpy.data.materials.new("Plain")

    shared = _cube_mesh("Shared")
    shared.materials.append(data_mat)
    _object(scene, "SharedA", shared, (-2.0, 0.0, 0.0))
    b = _object(scene, "SharedB", shared, (-2.0, 2.0, 0.0))
    b.material_slots[0].link = "OBJECT"
    b.material_slots[0].material = obj_mat

    # Smooth, subdivided, with attributes of every domain and two UV maps.
    me = _cube_mesh("ModdedMesh")
    me.materials.append(plain)
    me.materials.append(data_mat)
    me.polygons.foreach_set("use_smooth", np.ones(6, dtype=bool))
    me.polygons.foreach_set("material_index", np.array([0, 1, 0, 1, 0, 1], np.int32))
    uv2 = me.uv_layers.new(name="Second")
    uv2.uv.foreach_set("vector", np.linspace(0, 1, 48, dtype=np.float32))
    pc = me.color_attributes.new("PointCol", "FLOAT_COLOR", "POINT")
    pc.data.foreach_set("color", np.linspace(0, 1, 32, dtype=np.float32))
    cc = me.color_attributes.new("CornerCol", "BYTE_COLOR", "CORNER")
    cc.data.foreach_set("color", np.linspace(0, 1, 96, dtype=np.float32))
    me.color_attributes.active_color = me.color_attributes["CornerCol"]
    fa = me.attributes.new("face_weight", "FLOAT", "FACE")
    fa.data.foreach_set("value", np.arange(6, dtype=np.float32))
    va = me.attributes.new("offset", "FLOAT_VECTOR", "POINT")
    va.data.foreach_set("vector", np.arange(24, dtype=np.float32))
    ia = me.attributes.new("ident", "INT", "POINT")
    ia.data.foreach_set("value", np.arange(8, dtype=np.int32) * 3)
    fc = me.attributes.new("FaceCol", "FLOAT_COLOR", "FACE")
    fc.data.foreach_set("color", np.linspace(0, 1, 24, dtype=np.float32))
    modded = _object(scene, "Modded", me, (0.0, 0.0, 0.0))
    sub = modded.modifiers.new("Subdivision", "SUBSURF")
    sub.levels = sub.render_levels = 1

    # Flat shading (FACE normals) and smooth with a sharp edge (CORNER normals).
    _object(scene, "Flat", _cube_mesh("FlatMesh", 0.5), (2.0, 0.0, 0.0))
    sharp = _cube_mesh("SharpMesh", 0.5)
    sharp.polygons.foreach_set("use_smooth", np.ones(6, dtype=bool))
    se = sharp.attributes.new("sharp_edge", "BOOLEAN", "EDGE")
    flags = np.zeros(len(sharp.edges), dtype=bool)
    flags[:3] = True
    se.data.foreach_set("value", flags)
    sharp.update()
    _object(scene, "Sharp", sharp, (2.0, 2.0, 0.0))

    # A collection instanced twice (the collection itself is not in the scene).
    props = bpy.data.collections.new("Props")
    prop_mesh = _cube_mesh("PropMesh", 0.3)
    prop_mesh.materials.append(plain)
    _object(props, "Prop", prop_mesh)
    for k, name in enumerate(("PropsA", "PropsB")):
        e = bpy.data.objects.new(name, None)
        e.instance_type = "COLLECTION"
        e.instance_collection = props
        e.location = (0.0, 3.0 + k, 1.0)
        e.rotation_euler = (0.0, 0.0, 0.3 * (k + 1))
        _link(scene, e)

    # Animated object for motion blur.
    mover = _object(scene, "Mover", _cube_mesh("MoverMesh", 0.4), (0.0, -2.0, 0.0))
    mover.keyframe_insert("location", frame=1)
    mover.keyframe_insert("rotation_euler", frame=1)
    mover.location = (1.0, -2.0, 0.5)
    mover.rotation_euler = (0.0, 0.0, 1.0)
    mover.keyframe_insert("location", frame=2)
    mover.keyframe_insert("rotation_euler", frame=2)
    mover.location = (2.0, -2.0, 1.0)
    mover.keyframe_insert("location", frame=3)
    scene.frame_set(2)
    scene.render.use_motion_blur = True
    scene.render.motion_blur_shutter = 0.5

    # Lights of every type, with linking.
    receivers = bpy.data.collections.new("KeyReceivers")
    receivers.objects.link(bpy.data.objects["SharedA"])
    receivers.objects.link(bpy.data.objects["Flat"])
    receivers.collection_objects[1].light_linking.link_state = "EXCLUDE"
    child = bpy.data.collections.new("KeyChild")
    child.objects.link(bpy.data.objects["Sharp"])
    receivers.children.link(child)
    blockers = bpy.data.collections.new("FillBlockers")
    blockers.objects.link(bpy.data.objects["Modded"])

    point = bpy.data.lights.new("PointData", "POINT")
    point.energy, point.color, point.shadow_soft_size = 120.0, (1.0, 0.9, 0.8), 0.05
    point.use_soft_falloff = False
    fill = _object(scene, "Fill", point, (3.0, -3.0, 4.0))
    fill.light_linking.blocker_collection = blockers
    spot = bpy.data.lights.new("SpotData", "SPOT")
    spot.energy, spot.spot_size, spot.spot_blend = 800.0, math.radians(35.0), 0.3
    spot.use_temperature, spot.temperature = True, 3200.0
    key = _object(scene, "Key", spot, (-3.0, -3.0, 5.0))
    key.rotation_euler = (0.6, 0.0, -0.6)
    key.light_linking.receiver_collection = receivers
    key.visible_diffuse = False
    area = bpy.data.lights.new("AreaData", "AREA")
    area.shape, area.size, area.size_y, area.spread = "RECTANGLE", 2.0, 0.5, math.radians(90)
    area.energy, area.normalize = 300.0, False
    _object(scene, "Softbox", area, (0.0, 4.0, 3.0))
    disk = bpy.data.lights.new("DiskData", "AREA")
    disk.shape, disk.size = "DISK", 0.7
    _object(scene, "Disk", disk, (0.0, -4.0, 3.0))
    sun = bpy.data.lights.new("SunData", "SUN")
    sun.energy, sun.angle, sun.exposure = 3.0, math.radians(2.0), 0.5
    sun.use_shadow = False
    _object(scene, "Sun", sun).rotation_euler = (0.3, 0.2, 0.1)

    cam_data = bpy.data.cameras.new("CamData")
    cam_data.lens, cam_data.sensor_fit, cam_data.shift_x = 42.0, "HORIZONTAL", 0.05
    cam_data.clip_start, cam_data.clip_end = 0.05, 80.0
    cam_data.dof.use_dof, cam_data.dof.aperture_fstop = True, 2.2
    cam_data.dof.aperture_blades, cam_data.dof.aperture_rotation = 5, 0.2
    cam_data.dof.aperture_ratio = 1.3
    cam_data.dof.focus_object = bpy.data.objects["Modded"]
    cam = _object(scene, "Camera", cam_data, (6.0, -6.0, 4.0))
    cam.rotation_euler = (math.radians(65), 0.0, math.radians(45))
    cam.keyframe_insert("location", frame=1)
    cam.location = (6.5, -6.0, 4.0)
    cam.keyframe_insert("location", frame=3)
    scene.camera = cam

    world = bpy.data.worlds.new("Sky")
    bg = world.node_tree.nodes["Background"]
    bg.inputs["Color"].default_value = (0.1, 0.2, 0.3, 1.0)
    bg.inputs["Strength"].default_value = 2.5
    scene.world = world
    scene.render.resolution_x, scene.render.resolution_y = 320, 180
    scene.render.resolution_percentage = 50
    scene.cycles.pixel_filter_type, scene.cycles.filter_width = "GAUSSIAN", 2.0
    scene.cycles.samples = 16
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.exposure = 0.25
    scene.render.fps, scene.render.fps_base = 30, 1.001
    scene.frame_set(2)  # evaluate the animation just keyed (values set by hand win until)
    return scene


def build_generated(assets: Path) -> bpy.types.Scene:
    """Curves, text, surfaces, metaballs and geometry-nodes instances."""
    scene = _reset()
    mat = bpy.data.materials.new("CurveMat")
    bpy.ops.curve.primitive_bezier_circle_add(location=(0.0, 0.0, 0.0))
    circle = bpy.context.object
    circle.name = "Circle"
    circle.data.extrude = 0.1
    circle.data.materials.append(mat)
    bpy.ops.curve.primitive_bezier_curve_add(location=(0.0, 3.0, 0.0))  # no geometry
    bpy.context.object.name = "Wire"
    bpy.ops.object.text_add(location=(3.0, 0.0, 0.0))
    bpy.context.object.name = "Label"
    bpy.ops.surface.primitive_nurbs_surface_sphere_add(location=(-3.0, 0.0, 0.0))
    bpy.context.object.name = "Ball"
    bpy.ops.object.metaball_add(location=(0.0, -3.0, 0.0))
    bpy.context.object.name = "Blob"  # the family's basis: it carries the geometry
    bpy.ops.object.metaball_add(location=(0.4, -3.0, 0.0))
    bpy.context.object.name = "Blob.001"

    ico = _object(scene, "Ico", _cube_mesh("IcoMesh", 0.2), (0.0, 8.0, 0.0))
    ico.data.materials.append(mat)
    plane = _object(scene, "Scatter", _mesh("ScatterMesh", [(0, 0, 0), (1, 0, 0), (1, 1, 0),
                                                            (0, 1, 0)], [(0, 1, 2, 3)]),
                    (0.0, 5.0, 0.0))
    ng = bpy.data.node_groups.new("Scatter", "GeometryNodeTree")
    ng.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    ng.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    gi, go = ng.nodes.new("NodeGroupInput"), ng.nodes.new("NodeGroupOutput")
    info = ng.nodes.new("GeometryNodeObjectInfo")
    info.inputs["Object"].default_value = ico
    on_points = ng.nodes.new("GeometryNodeInstanceOnPoints")
    cube = ng.nodes.new("GeometryNodeMeshCube")
    on_points2 = ng.nodes.new("GeometryNodeInstanceOnPoints")
    join = ng.nodes.new("GeometryNodeJoinGeometry")
    ng.links.new(gi.outputs[0], on_points.inputs["Points"])
    ng.links.new(info.outputs["Geometry"], on_points.inputs["Instance"])
    ng.links.new(gi.outputs[0], on_points2.inputs["Points"])
    ng.links.new(cube.outputs[0], on_points2.inputs["Instance"])
    ng.links.new(on_points.outputs[0], join.inputs[0])
    ng.links.new(on_points2.outputs[0], join.inputs[0])
    ng.links.new(join.outputs[0], go.inputs[0])
    plane.modifiers.new("Scatter", "NODES").node_group = ng

    cam = _object(scene, "Camera", bpy.data.cameras.new("Cam"), (0.0, -12.0, 5.0))
    cam.rotation_euler = (math.radians(70), 0.0, 0.0)
    scene.camera = cam
    return scene


OWN_SCENES: dict[str, Callable[[Path], bpy.types.Scene]] = {
    "targeted": build_targeted,
    "generated": build_generated,
}
ALL_SCENES = [f"own:{n}" for n in OWN_SCENES] + [f"lib:{n}" for n in blender_scenes.SCENES]


def _build(which: str, tmp_path: Path) -> bpy.types.Scene:
    kind, name = which.split(":", 1)
    if kind == "own":
        return OWN_SCENES[name](tmp_path / "assets")
    return blender_scenes.build(name, str(tmp_path / "assets"))


def _export(**kw: Any) -> SceneSnapshot:
    return export_scene(bpy.context.evaluated_depsgraph_get(), **kw)


# --------------------------------------------------------------------------- ground truth


def _get(coll: Any, prop: str, n: int, dtype: Any) -> np.ndarray:
    buf = np.empty(n, dtype=dtype)
    if n:
        coll.foreach_get(prop, buf)
    return buf


def _plain(v: Any) -> Any:
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    if isinstance(v, bpy.types.ID):
        return v.name
    return tuple(_plain(x) for x in v)


def _corner_sample(nt: int, k: int = 40) -> np.ndarray:
    """Up to k (triangle, corner) pairs spread over the mesh."""
    idx = np.unique(np.linspace(0, nt * 3 - 1, min(k, nt * 3)).astype(int))
    return np.stack([idx // 3, idx % 3], axis=1)


def _check_mesh(me: bpy.types.Mesh, mesh: Any, tangents: bool) -> None:
    """One exported mesh against bpy, through bpy's own per-element API where cheap."""
    me.calc_loop_triangles()
    nt, nv, nl = len(me.loop_triangles), len(me.vertices), len(me.loops)
    assert mesh.triangle_count == nt
    tri_verts = _get(me.loop_triangles, "vertices", nt * 3, np.int32).reshape(nt, 3)
    tri_loops = _get(me.loop_triangles, "loops", nt * 3, np.int32).reshape(nt, 3)
    np.testing.assert_array_equal(mesh.triangles, tri_verts)
    np.testing.assert_array_equal(
        mesh.material_index, _get(me.loop_triangles, "material_index", nt, np.int32))
    np.testing.assert_array_equal(
        mesh.positions, _get(me.vertices, "co", nv * 3, np.float32).reshape(nv, 3))
    cn = _get(me.corner_normals, "vector", nl * 3, np.float32).reshape(nl, 3)
    np.testing.assert_array_equal(mesh.corner_normals, cn[tri_loops])
    assert set(mesh.uv_maps) == {uv.name for uv in me.uv_layers}
    for uv in me.uv_layers:
        ref = _get(uv.data, "uv", nl * 2, np.float32).reshape(nl, 2)
        np.testing.assert_array_equal(mesh.uv_maps[uv.name], ref[tri_loops])
    assert mesh.texspace_location == pytest.approx(tuple(me.texspace_location), abs=0)
    assert mesh.texspace_size == pytest.approx(tuple(me.texspace_size), abs=0)
    sample = _corner_sample(nt)
    for attr in me.attributes:
        got = mesh.color_attributes.get(attr.name) or mesh.attributes.get(attr.name)
        if got is None:
            continue
        assert got.data.shape[:2] == (nt, 3)
        for t, c in sample:
            loop = int(tri_loops[t, c])
            if attr.domain == "POINT":
                i = me.loops[loop].vertex_index
            elif attr.domain == "CORNER":
                i = loop
            else:
                i = me.loop_triangles[int(t)].polygon_index
            item = attr.data[i]
            ref = (item.color if hasattr(item, "color")
                   else item.vector if hasattr(item, "vector") else [item.value])
            np.testing.assert_array_equal(got.data[t, c], np.asarray(ref, np.float32))
    assert {ca.name for ca in me.color_attributes} <= set(mesh.color_attributes)
    if tangents:
        _check_tangents(me, mesh, tri_loops, sample)


def _check_tangents(me: bpy.types.Mesh, mesh: Any, tri_loops: np.ndarray,
                    sample: np.ndarray) -> None:
    """Tangents are MikkTSpace over the triangles (as Cycles): on an all-triangle mesh
    exactly Blender's calc_tangents; on any mesh unit, signed, orthogonal to N."""
    triangles_only = all(p.loop_total == 3 for p in me.polygons)
    smooth = me.normals_domain != "FACE" and not any(
        not p.use_smooth for p in me.polygons)
    for uv_name in [uv.name for uv in me.uv_layers]:  # calc_tangents invalidates uv
        t = mesh.tangents[uv_name]
        assert np.allclose(np.linalg.norm(t[..., :3], axis=-1), 1.0, atol=1e-4)
        assert set(np.unique(t[..., 3])) <= {-1.0, 1.0}
        if smooth:
            dots = np.abs(np.einsum("tck,tck->tc", t[..., :3], mesh.corner_normals))
            # MikkTSpace answers (1, 0, 0) where the triangle is degenerate in UV or 3D.
            fallback = np.all(t[..., :3] == np.float32([1.0, 0.0, 0.0]), axis=-1)
            assert np.all((dots < 1e-4) | fallback)
        if triangles_only:
            me.calc_tangents(uvmap=uv_name)
            for tri, c in sample[:10]:
                loop = me.loops[int(tri_loops[tri, c])]
                ref = np.asarray((*loop.tangent, loop.bitangent_sign), np.float32)
                if smooth:
                    np.testing.assert_array_equal(t[tri, c], ref)
                else:  # Blender: face normal; Cycles: recomputed triangle normal
                    np.testing.assert_allclose(t[tri, c], ref, atol=1e-5)
            me.free_tangents()


def check_exact(snap: SceneSnapshot, tangents: bool) -> None:
    """Compare a snapshot with the live depsgraph it was exported from."""
    dg = bpy.context.evaluated_depsgraph_get()
    scene = dg.scene_eval
    used: set[str] = set()
    checked: set[str] = set()
    expected_instances = 0
    expected_triangles = 0
    lights = 0
    for inst in dg.object_instances:
        obj = inst.object
        if obj.type == "LIGHT":
            lights += 1
            lt = snap.light(instance_name(inst) if inst.is_instance else obj.name)
            d = obj.data
            np.testing.assert_array_equal(lt.matrix_world, np.array(inst.matrix_world))
            assert lt.type == d.type
            assert lt.energy == d.energy and lt.color == tuple(d.color)
            assert lt.radius == d.shadow_soft_size and lt.cast_shadow == d.use_shadow
            assert lt.exposure == d.exposure and lt.normalize == d.normalize
            assert lt.use_temperature == d.use_temperature
            assert lt.temperature_color == tuple(d.temperature_color)
            assert lt.visible_diffuse == obj.visible_diffuse
            if d.type == "SPOT":
                assert (lt.spot_size, lt.spot_blend) == (d.spot_size, d.spot_blend)
            if d.type == "AREA":
                assert (lt.shape, lt.size, lt.size_y, lt.spread) == \
                    (d.shape, d.size, d.size_y, d.spread)
            if d.type == "SUN":
                assert lt.angle == d.angle
            continue
        if obj.type != "MESH" or (not inst.is_instance and not inst.show_self):
            continue
        name = instance_name(inst)
        base, k = name, 2
        while name in used:
            name, k = f"{base}~{k}", k + 1
        used.add(name)
        me = obj.data
        me.calc_loop_triangles()
        if len(me.loop_triangles) == 0:
            assert all(i.name != name for i in snap.instances)
            continue
        got = snap.instance(name)
        expected_instances += 1
        expected_triangles += len(me.loop_triangles)
        np.testing.assert_array_equal(got.matrix_world, np.array(inst.matrix_world))
        assert got.object_name == obj.name
        assert got.materials == [s.material.name if s.material else ""
                                 for s in obj.material_slots]
        assert got.visible_camera == (obj.visible_camera
                                      and not obj.original.indirect_only_get())
        assert got.cast_shadow == obj.visible_shadow or inst.is_instance
        assert got.pass_index == obj.pass_index
        assert got.random == cycles_object_random(
            obj.name, inst.random_id if inst.is_instance else None)
        if got.mesh not in checked:
            checked.add(got.mesh)
            _check_mesh(me, snap.meshes[got.mesh], tangents)
    assert len(snap.instances) == expected_instances
    assert snap.triangle_count == expected_triangles
    assert sorted(i.object_id for i in snap.instances) == list(
        range(1, len(snap.instances) + 1))
    assert len(snap.lights) == lights

    r = scene.render
    rs = snap.render
    assert (rs.resolution_x, rs.resolution_y, rs.resolution_percentage) == \
        (r.resolution_x, r.resolution_y, r.resolution_percentage)
    assert (rs.filter_type, rs.filter_width) == (scene.cycles.pixel_filter_type,
                                                 scene.cycles.filter_width)
    assert rs.view_transform == scene.view_settings.view_transform
    assert rs.exposure == scene.view_settings.exposure
    assert rs.fps == r.fps / r.fps_base and rs.frame == scene.frame_current
    assert rs.samples == scene.cycles.samples
    assert rs.use_motion_blur == r.use_motion_blur
    assert rs.film_transparent == r.film_transparent

    if scene.camera is not None:
        cam_ob = scene.camera.evaluated_get(dg)
        c, cam = cam_ob.data, snap.camera
        assert cam.name == cam_ob.name
        np.testing.assert_array_equal(cam.matrix_world, np.array(cam_ob.matrix_world))
        assert (cam.type, cam.lens, cam.sensor_width, cam.sensor_height, cam.sensor_fit) == \
            (c.type, c.lens, c.sensor_width, c.sensor_height, c.sensor_fit)
        assert (cam.ortho_scale, cam.shift_x, cam.shift_y, cam.clip_start, cam.clip_end) == \
            (c.ortho_scale, c.shift_x, c.shift_y, c.clip_start, c.clip_end)
        assert (cam.dof.use, cam.dof.fstop, cam.dof.blades, cam.dof.rotation,
                cam.dof.ratio) == (c.dof.use_dof, c.dof.aperture_fstop,
                                   c.dof.aperture_blades, c.dof.aperture_rotation,
                                   c.dof.aperture_ratio)
        if c.dof.focus_object is None:
            assert cam.dof.focus_distance == c.dof.focus_distance
        assert cam.shutter == r.motion_blur_shutter
        assert cam.shutter_position == r.motion_blur_position

    for name, mat in snap.materials.items():
        bmat = bpy.data.materials[name]
        if bmat.node_tree is None:
            assert mat.node_tree is None
            continue
        _check_tree(bmat.node_tree, mat.node_tree)
    for name, tree in snap.node_groups.items():
        _check_tree(bpy.data.node_groups[name], tree)
    for name, img in snap.images.items():
        bimg = bpy.data.images[name]
        assert img.colorspace == bimg.colorspace_settings.name
        assert img.size == tuple(bimg.size) and img.source == bimg.source
        if bimg.packed_file is not None:
            assert img.packed_data == bimg.packed_file.data
    if scene.world is not None and snap.world is not None and scene.world.node_tree:
        _check_tree(scene.world.node_tree, snap.world.node_tree)


def _check_tree(btree: bpy.types.NodeTree, tree: Any) -> None:
    assert len(tree.nodes) == len(btree.nodes)
    assert len(tree.links) == len(btree.links)
    for bnode in btree.nodes:
        node = tree.node(bnode.name)
        assert node.type == bnode.bl_idname and node.mute == bnode.mute
        assert [s.identifier for s in node.inputs] == [s.identifier for s in bnode.inputs]
        for s, bs in zip(node.inputs, bnode.inputs):
            assert s.type == bs.type and s.linked == bs.is_linked
            if hasattr(bs, "default_value"):
                assert s.default == _plain(bs.default_value), (bnode.name, bs.identifier)
            else:
                assert s.default is None
    links = {(ln.from_node, ln.from_socket, ln.to_node, ln.to_socket) for ln in tree.links}
    assert links == {(ln.from_node.name, ln.from_socket.identifier, ln.to_node.name,
                      ln.to_socket.identifier) for ln in btree.links}


# --------------------------------------------------------------------------- exactness


@pytest.mark.parametrize("which", ALL_SCENES)
def test_export_matches_bpy(which: str, tmp_path: Path) -> None:
    """Every scene: counts, geometry, transforms, lights, camera, trees equal bpy's."""
    _build(which, tmp_path)
    snap = _export(tangents="all")
    check_exact(snap, tangents=True)
    if which.startswith("lib:"):
        assert snap.diagnostics == []
    # The snapshot survives its own file format unchanged.
    path = tmp_path / "scene.lssnap"
    snap.save(path)
    assert differences(SceneSnapshot.load(path), snap) == []


@pytest.mark.parametrize("which", [w for w in ALL_SCENES if w.startswith("lib:")])
def test_export_is_deterministic(which: str, tmp_path: Path) -> None:
    """Building and exporting a scene twice gives the same content hash."""
    _build(which, tmp_path)
    first = _export().content_hash()
    _build(which, tmp_path)
    assert _export().content_hash() == first


# --------------------------------------------------------------------------- targeted


@pytest.fixture
def targeted(tmp_path: Path) -> SceneSnapshot:
    build_targeted(tmp_path / "assets")
    return _export()


def test_shared_mesh_data_and_object_material_link(targeted: SceneSnapshot) -> None:
    a, b = targeted.instance("SharedA"), targeted.instance("SharedB")
    assert a.mesh == b.mesh == "Shared"
    assert a.materials == ["DataMat"] and b.materials == ["ObjMat"]
    assert targeted.instance("Modded").mesh != "ModdedMesh"  # evaluated: keyed by object
    assert targeted.meshes[targeted.instance("Modded").mesh].triangle_count == 48


def test_collection_instances(targeted: SceneSnapshot) -> None:
    insts = [i for i in targeted.instances if i.is_instance]
    assert sorted(i.name for i in insts) == ["PropsA/Prop#0", "PropsB/Prop#0"]
    assert {i.mesh for i in insts} == {"PropMesh"}
    assert {i.parent for i in insts} == {"PropsA", "PropsB"}
    assert all(i.object_name == "Prop" for i in insts)
    np.testing.assert_array_equal(
        targeted.instance("PropsB/Prop#0").matrix_world,
        np.array(bpy.data.objects["PropsB"].matrix_world))  # Prop sits at the origin
    assert insts[0].random != insts[1].random


def test_normals_domains_and_attributes(targeted: SceneSnapshot) -> None:
    flat = targeted.meshes["FlatMesh"]
    sharp = targeted.meshes["SharpMesh"]
    assert bpy.data.meshes["FlatMesh"].normals_domain == "FACE"
    assert bpy.data.meshes["SharpMesh"].normals_domain == "CORNER"
    # Flat: the three corners of a triangle share its face normal.
    assert np.all(flat.corner_normals == flat.corner_normals[:, :1])
    assert not np.all(sharp.corner_normals == sharp.corner_normals[:, :1])
    modded = targeted.meshes[targeted.instance("Modded").mesh]
    assert set(modded.color_attributes) == {"PointCol", "CornerCol"}
    assert {"face_weight", "offset", "ident", "FaceCol"} <= set(modded.attributes)
    assert modded.attributes["ident"].data.shape[2] == 1
    assert modded.attributes["offset"].data.shape[2] == 3
    assert modded.attributes["FaceCol"].domain == "FACE"
    assert modded.active_color == "CornerCol" and modded.render_color == "PointCol"
    assert set(modded.uv_maps) == {"UVMap", "Second"} and modded.render_uv == "UVMap"
    assert set(np.unique(modded.material_index)) == {0, 1}


def test_tangents_only_where_needed(targeted: SceneSnapshot) -> None:
    # DataMat has a tangent-space Normal Map: meshes using it get render-UV tangents.
    assert set(targeted.meshes["Shared"].tangents) == {"UVMap"}
    assert set(targeted.meshes[targeted.instance("Modded").mesh].tangents) == {"UVMap"}
    assert targeted.meshes["FlatMesh"].tangents == {}
    t = targeted.meshes["Shared"].tangents["UVMap"]
    assert np.allclose(np.linalg.norm(t[..., :3], axis=-1), 1.0, atol=1e-5)
    assert set(np.unique(t[..., 3])) <= {-1.0, 1.0}


def test_node_tree_content(targeted: SceneSnapshot) -> None:
    bmat = bpy.data.materials["DataMat"]
    tree = targeted.materials["DataMat"].node_tree
    assert len(tree.nodes) == len(bmat.node_tree.nodes) == 12
    assert len(tree.links) == len(bmat.node_tree.links) == 10
    bsdf = tree.node("Principled BSDF")
    assert bsdf.input("Base Color").default == pytest.approx((0.8, 0.2, 0.1, 1.0))
    assert bsdf.input("Roughness").default == bmat.node_tree.nodes["Principled BSDF"] \
        .inputs["Roughness"].default_value
    assert bsdf.input("Base Color").linked
    assert tree.node("Principled BSDF").settings["distribution"] == "MULTI_GGX"
    ramp = tree.node("Ramp").settings["color_ramp"]
    belem = bmat.node_tree.nodes["Ramp"].color_ramp.elements[1]
    assert ramp["interpolation"] == "EASE"
    assert ramp["elements"][1] == [belem.position, *belem.color]
    assert ramp["elements"][1][1:4] == pytest.approx([0.1, 0.5, 0.9])
    assert tree.node("Mul").settings == {"operation": "MULTIPLY", "use_clamp": False}
    assert tree.node("Mul").parent == "Frame"
    curves = tree.node("Curves").settings["mapping"]
    assert len(curves["curves"]) == 4
    pts = curves["curves"][3]["points"]
    assert len(pts) == 3 and pts[1][0] == pytest.approx(0.3) and pts[1][1] == \
        pytest.approx(0.6) and pts[1][2] == "AUTO"
    assert tree.node("Muted Invert").mute
    assert tree.node("Reroute").type == "NodeReroute"
    tex = tree.node("Packed Texture")
    assert tex.image == "DataMatPacked"
    assert tex.settings["interpolation"] == "Linear"
    assert tex.settings["texture_mapping"]["vector_type"] == "POINT"
    assert tree.node("Group").group == "Tint"
    assert set(targeted.node_groups) == {"Tint", "Gain"}
    tint = targeted.node_groups["Tint"]
    ins = [s for s in tint.interface if s.in_out == "INPUT"]
    assert ins[0].type == "RGBA" and ins[0].default == pytest.approx((0.2, 0.4, 0.6, 1.0))
    assert targeted.node_groups["Gain"].node("Math").settings["operation"] == "POWER"


def test_images_packed_and_generated(targeted: SceneSnapshot) -> None:
    packed = targeted.images["DataMatPacked"]
    bimg = bpy.data.images["DataMatPacked"]
    assert packed.packed_data == bimg.packed_file.data and len(packed.packed_data) > 8
    assert packed.packed_data[:8] == b"\x89PNG\r\n\x1a\n"
    assert os.path.isabs(packed.filepath)
    assert packed.size == (4, 2)
    gen = targeted.images["DataMatGenerated"]
    bgen = bpy.data.images["DataMatGenerated"]
    assert gen.source == "GENERATED" and gen.pixels.shape == (2, 3, 4)
    ref = np.empty(len(bgen.pixels), np.float32)
    bgen.pixels.foreach_get(ref)
    np.testing.assert_array_equal(gen.pixels.ravel(), ref)
    assert targeted.diagnostics == []


def test_lights_and_linking(targeted: SceneSnapshot) -> None:
    assert sorted(lt.name for lt in targeted.lights) == ["Disk", "Fill", "Key", "Softbox",
                                                          "Sun"]
    key = targeted.light("Key")
    assert key.type == "SPOT" and key.spot_size == pytest.approx(math.radians(35.0))
    assert key.use_temperature and key.temperature == 3200.0
    assert key.temperature_color != (1.0, 1.0, 1.0)
    assert not key.visible_diffuse and key.visible_glossy
    assert key.receivers is not None and key.receivers.collection == "KeyReceivers"
    assert key.receivers.include == ["SharedA", "Sharp"]
    assert key.receivers.exclude == ["Flat"]
    assert key.receivers.contains("SharedA") and not key.receivers.contains("Flat")
    assert not key.receivers.contains("Modded")
    fill = targeted.light("Fill")
    assert fill.blockers is not None and fill.blockers.include == ["Modded"]
    assert fill.receivers is None and not fill.use_soft_falloff and fill.radius == \
        pytest.approx(0.05)
    soft = targeted.light("Softbox")
    assert (soft.shape, soft.size, soft.size_y, soft.normalize) == ("RECTANGLE", 2.0, 0.5,
                                                                    False)
    assert targeted.light("Disk").shape == "DISK"
    sun = targeted.light("Sun")
    assert sun.angle == pytest.approx(math.radians(2.0)) and not sun.cast_shadow
    assert sun.exposure == 0.5
    np.testing.assert_allclose(sun.direction, -np.array(
        bpy.data.objects["Sun"].matrix_world)[:3, 2], atol=1e-12)


def test_camera_render_world(targeted: SceneSnapshot) -> None:
    cam = targeted.camera
    assert cam.name == "Camera" and cam.lens == 42.0 and cam.sensor_fit == "HORIZONTAL"
    cob = bpy.data.objects["Camera"]
    focus = np.array(bpy.data.objects["Modded"].matrix_world)[:3, 3]
    mw = np.array(cob.matrix_world)
    axis = mw[:3, 2] / np.linalg.norm(mw[:3, 2])
    assert cam.dof.focus_distance == pytest.approx(abs(np.dot(axis, mw[:3, 3] - focus)))
    assert cam.dof.use and cam.dof.blades == 5
    rs = targeted.render
    assert (rs.width, rs.height) == (160, 90)
    assert rs.filter_type == "GAUSSIAN" and rs.filter_width == 2.0
    assert rs.fps == pytest.approx(30 / 1.001) and rs.frame == 2
    assert targeted.world is not None and targeted.world.strength == 2.5
    assert targeted.world.color == pytest.approx((0.1, 0.2, 0.3))


def test_motion_blur_samples_match_bpy(targeted: SceneSnapshot) -> None:
    scene = bpy.context.scene
    assert (scene.frame_current, scene.frame_subframe) == (2, 0.0)  # restored
    mover = targeted.instance("Mover")
    np.testing.assert_array_equal(mover.motion_times, [-0.25, 0.0, 0.25])
    assert mover.has_motion and not targeted.instance("SharedA").has_motion
    assert not np.allclose(mover.motion_matrices[0], mover.motion_matrices[2])
    cam = targeted.camera
    np.testing.assert_array_equal(cam.motion_times, mover.motion_times)
    for k, (frame, sub) in enumerate(((1, 0.75), (2, 0.0), (2, 0.25))):
        scene.frame_set(frame, subframe=sub)
        ob = bpy.data.objects["Mover"].evaluated_get(bpy.context.evaluated_depsgraph_get())
        np.testing.assert_array_equal(mover.motion_matrices[k], np.array(ob.matrix_world))
        cob = bpy.data.objects["Camera"].evaluated_get(bpy.context.evaluated_depsgraph_get())
        np.testing.assert_array_equal(cam.motion_matrices[k], np.array(cob.matrix_world))
    scene.frame_set(2)
    np.testing.assert_array_equal(mover.matrix_world, mover.motion_matrices[1])


def test_motion_blur_positions_and_static(tmp_path: Path) -> None:
    scene = build_targeted(tmp_path)
    scene.render.motion_blur_position = "START"
    snap = _export()
    np.testing.assert_array_equal(snap.instance("Mover").motion_times, [0.0, 0.25, 0.5])
    bpy.data.objects["Mover"].cycles.use_motion_blur = False
    scene.render.motion_blur_position = "END"
    snap = _export()
    assert snap.camera.motion_times.tolist() == [-0.5, -0.25, 0.0]
    assert snap.instance("Mover").motion_times.tolist() == [0.0]
    scene.render.use_motion_blur = False
    snap = _export()
    assert all(i.motion_times.tolist() == [0.0] and i.motion_matrices.shape == (1, 4, 4)
               for i in snap.instances)
    assert snap.camera.motion_times.tolist() == [0.0]


def test_curves_text_metaballs_and_geometry_nodes(tmp_path: Path) -> None:
    build_generated(tmp_path)
    snap = _export()
    names = [i.name for i in snap.instances]
    for own in ("Circle", "Label", "Ball", "Blob"):
        assert names.count(own) == 1, names
        assert not snap.instance(own).is_instance or snap.instance(own).parent == own
    assert "Wire" not in names and "Blob.001" not in names  # no geometry of their own
    assert snap.instance("Circle").materials == ["CurveMat"]
    scatter = [i for i in snap.instances if i.parent == "Scatter"]
    assert len(scatter) == 8 and len({i.mesh for i in scatter}) == 2
    assert all(i.name.startswith("Scatter/Scatter#") for i in scatter)
    assert snap.diagnostics == []


def test_render_depsgraph_export(tmp_path: Path) -> None:
    """batch.export_current exports what a render sees (render levels), with motion."""
    scene = build_targeted(tmp_path)
    sub = bpy.data.objects["Modded"].modifiers["Subdivision"]
    sub.levels, sub.render_levels = 0, 2
    viewport = _export()
    render = batch.export_current(scene)
    key_v, key_r = viewport.instance("Modded").mesh, render.instance("Modded").mesh
    assert viewport.meshes[key_v].triangle_count == 12
    assert render.meshes[key_r].triangle_count == 6 * 16 * 2
    np.testing.assert_array_equal(render.instance("Mover").motion_matrices,
                                  viewport.instance("Mover").motion_matrices)
    np.testing.assert_array_equal(render.camera.motion_matrices,
                                  viewport.camera.motion_matrices)
    assert (scene.frame_current, scene.frame_subframe) == (2, 0.0)
    assert scene.render.engine != batch._ENGINE_ID
    assert render.diagnostics == []


def test_visibility_holdout_portal_and_instanced_lights() -> None:
    scene = _reset()
    a = _object(scene, "Ghost", _cube_mesh("GhostMesh"))
    a.visible_camera, a.visible_shadow, a.visible_glossy = False, False, False
    a.is_holdout = True
    a.pass_index, a.color = 7, (0.1, 0.2, 0.3, 0.4)
    a.lightgroup = "Rim"
    lamps = bpy.data.collections.new("Lamps")
    bulb = bpy.data.lights.new("BulbData", "POINT")
    bulb.use_nodes = True
    _object(lamps, "Bulb", bulb)
    _object(lamps, "Shade", _cube_mesh("ShadeMesh"))
    e = bpy.data.objects.new("Rig", None)
    e.instance_type, e.instance_collection = "COLLECTION", lamps
    e.visible_diffuse = False  # an instancer's ray visibility applies to its instances
    _link(scene, e)
    indirect = bpy.data.collections.new("Bounce")
    scene.collection.children.link(indirect)
    _object(indirect, "Bouncer", _cube_mesh("BouncerMesh"))
    scene.view_layers[0].layer_collection.children["Bounce"].indirect_only = True
    portal = bpy.data.lights.new("PortalData", "AREA")
    portal.cycles.is_portal = True
    _object(scene, "Portal", portal)
    snap = _export()
    ghost = snap.instance("Ghost")
    assert (ghost.visible_camera, ghost.cast_shadow, ghost.visible_glossy,
            ghost.visible_diffuse, ghost.holdout) == (False, False, False, True, True)
    assert ghost.pass_index == 7 and ghost.color == pytest.approx((0.1, 0.2, 0.3, 0.4))
    assert ghost.lightgroup == "Rim"
    shade = snap.instance("Rig/Shade#1")
    assert shade.parent == "Rig" and not shade.visible_diffuse and shade.visible_glossy
    assert not snap.instance("Bouncer").visible_camera  # indirect-only collection
    assert [lt.name for lt in snap.lights] == ["Rig/Bulb#0"]
    assert not snap.light("Rig/Bulb#0").visible_diffuse
    tree = snap.light("Rig/Bulb#0").node_tree
    assert tree is not None and {n.type for n in tree.nodes} == {
        n.bl_idname for n in bulb.node_tree.nodes}
    assert "ShaderNodeEmission" in {n.type for n in tree.nodes}
    np.testing.assert_array_equal(snap.light("Rig/Bulb#0").matrix_world,
                                  np.array(e.matrix_world))
    assert any("'Portal'" in d and "portal" in d for d in snap.diagnostics)
    assert any("has no camera" in d for d in snap.diagnostics)


def test_orco_from_render_depsgraph(tmp_path: Path) -> None:
    """Generated coordinates: undeformed positions of a deformed mesh (render only)."""
    scene = build_targeted(tmp_path)
    deform = bpy.data.objects["Flat"].modifiers.new("Twist", "SIMPLE_DEFORM")
    deform.angle = 0.5
    render = batch.export_current(scene)
    flat = render.meshes[render.instance("Flat").mesh]
    orig = _get(bpy.data.meshes["FlatMesh"].vertices, "co", 24, np.float32).reshape(8, 3)
    np.testing.assert_array_equal(flat.orco, orig)
    assert not np.array_equal(flat.positions, orig)
    assert render.meshes["Shared"].orco is None  # undeformed: same as positions


def test_frame_set_that_does_not_move_the_depsgraph_is_caught(tmp_path: Path) -> None:
    build_targeted(tmp_path)
    with pytest.raises(SnapshotError, match="did not follow the frame change"):
        export_scene(bpy.context.evaluated_depsgraph_get(), frame_set=lambda f, sf: None)


def test_scene_without_camera_exports_from_the_viewport() -> None:
    scene = _reset()
    _object(scene, "Box", _cube_mesh("Box"))
    snap = batch.export_current(scene)
    assert [i.name for i in snap.instances] == ["Box"]
    assert any("viewport depsgraph" in d for d in snap.diagnostics)


# --------------------------------------------------------------------------- bad input


def test_empty_mesh_is_skipped_with_diagnostic(tmp_path: Path) -> None:
    scene = _reset()
    _object(scene, "Nothing", bpy.data.meshes.new("EmptyMesh"))
    _object(scene, "Edges", _mesh("EdgeOnly", [(0, 0, 0), (1, 0, 0)], []))
    _object(scene, "Box", _cube_mesh("Box"))
    snap = _export()
    assert [i.name for i in snap.instances] == ["Box"]
    assert any("'Nothing'" in d and "no triangles" in d for d in snap.diagnostics)
    assert any("'Edges'" in d for d in snap.diagnostics)


def test_missing_texture_is_reported(tmp_path: Path) -> None:
    scene = _reset()
    mat = bpy.data.materials.new("Brick")
    tex = mat.node_tree.nodes.new("ShaderNodeTexImage")
    tex.name = "Albedo Texture"
    img = bpy.data.images.new("BrickAlbedo", 2, 2)
    img.source = "FILE"
    img.filepath = str(tmp_path / "does_not_exist.png")
    tex.image = img
    me = _cube_mesh("Box")
    me.materials.append(mat)
    _object(scene, "Box", me)
    snap = _export()
    assert snap.instance("Box").materials == ["Brick"]
    lines = [d for d in snap.diagnostics if "does_not_exist.png" in d]
    assert len(lines) == 1
    assert "'BrickAlbedo'" in lines[0] and "'Brick'" in lines[0]
    assert "'Albedo Texture'" in lines[0]
    assert snap.images["BrickAlbedo"].filepath == str(tmp_path / "does_not_exist.png")


def test_nan_positions_raise_naming_the_object() -> None:
    scene = _reset()
    me = _cube_mesh("Broken")
    co = np.zeros(24, np.float32)
    me.vertices.foreach_get("co", co)
    co[4] = np.nan
    me.vertices.foreach_set("co", co)
    _object(scene, "BrokenBox", me)
    with pytest.raises(SnapshotError, match="object 'BrokenBox'.*NaN or Inf"):
        _export()


def test_ngon_tangents_are_computed_on_triangles() -> None:
    """Blender's calc_tangents refuses n-gons; the exporter triangulates like Cycles."""
    scene = _reset()
    angles = np.linspace(0.0, 2.0 * math.pi, 7)[:-1]
    me = _mesh("Ngon", [(math.cos(a), math.sin(a), 0.0) for a in angles], [tuple(range(6))])
    uv = me.uv_layers.new(name="UVMap")
    co = np.array([(math.cos(a), math.sin(a)) for a in angles], np.float32)
    uv.uv.foreach_set("vector", co.ravel())  # UV = (x, y): tangent is +X, sign +1
    _object(scene, "Ngon", me)
    with pytest.raises(RuntimeError, match="tris/quads"):
        bpy.data.meshes["Ngon"].calc_tangents(uvmap="UVMap")
    snap = _export(tangents="all")
    t = snap.meshes["Ngon"].tangents["UVMap"]
    assert t.shape == (4, 3, 4) and not [d for d in snap.diagnostics if "tangent" in d]
    np.testing.assert_allclose(t[..., :3], np.broadcast_to([1.0, 0.0, 0.0], (4, 3, 3)),
                               atol=1e-6)
    np.testing.assert_array_equal(t[..., 3], 1.0)


def test_tangents_are_over_triangles_like_cycles(tmp_path: Path) -> None:
    """On curved quads MikkTSpace over triangles (Cycles) differs from Blender's quad
    tangents; with a Triangulate modifier both see the same triangles and agree."""
    build_targeted(tmp_path)
    modded = bpy.data.objects["Modded"]
    snap = _export(tangents="all")
    mesh = snap.meshes[snap.instance("Modded").mesh]
    ev = modded.evaluated_get(bpy.context.evaluated_depsgraph_get()).data
    ev.calc_loop_triangles()
    nt, nl = len(ev.loop_triangles), len(ev.loops)
    loops = _get(ev.loop_triangles, "loops", nt * 3, np.int32).reshape(nt, 3)
    ev.calc_tangents(uvmap="UVMap")
    quad = _get(ev.loops, "tangent", nl * 3, np.float32).reshape(nl, 3)[loops]
    ev.free_tangents()
    diff = np.abs(quad - mesh.tangents["UVMap"][..., :3]).max()
    assert 1e-3 < diff < 0.5  # a real difference, not a different tangent field
    np.testing.assert_array_equal(
        triangle_tangents(mesh, "UVMap"), mesh.tangents["UVMap"])  # smooth: no flat
    assert ".lightspeed-tangents" not in bpy.data.meshes
    modded.modifiers.new("Triangulate", "TRIANGULATE")
    snap = _export(tangents="all")
    check_exact(snap, tangents=True)  # exact against Blender on the triangle mesh


def test_missing_tangent_uv_map_is_reported() -> None:
    scene = _reset()
    mat = bpy.data.materials.new("Bumpy")
    nmap = mat.node_tree.nodes.new("ShaderNodeNormalMap")
    nmap.uv_map = "Detail"
    me = _cube_mesh("Box")
    me.materials.append(mat)
    _object(scene, "Box", me)
    snap = _export()
    assert snap.meshes["Box"].tangents == {}
    assert any("'Box'" in d and "'Detail'" in d for d in snap.diagnostics)


def test_corrupt_blend_raises_naming_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "x.blend"
    bad.write_bytes(np.random.default_rng(3).integers(0, 256, 4096, np.uint8).tobytes())
    with pytest.raises(BlendLoadError, match="x.blend") as info:
        load_blend(bad)
    assert "not supported" in str(info.value) or "cannot read" in str(info.value)
    assert info.value.returncode == 3


MARKER_SCRIPT = "open({path!r}, 'w').write('ran')\n"


def test_blend_scripts_never_run_and_file_round_trips(tmp_path: Path) -> None:
    """A text block registered to run on load does not run; load_blend == in-process."""
    build_targeted(tmp_path / "assets")
    marker = tmp_path / "marker.txt"
    text = bpy.data.texts.new("autorun.py")
    text.write(MARKER_SCRIPT.format(path=str(marker)))
    text.use_module = True
    blend = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    snap = load_blend(blend)
    assert not marker.exists()
    assert snap.source == str(blend)
    # The payload is real: with auto-execution allowed, Blender would run it.
    probe = ("import bpy; bpy.context.preferences.filepaths.use_scripts_auto_execute = True; "
             f"bpy.ops.wm.open_mainfile(filepath={str(blend)!r})")
    subprocess.run([sys.executable, "-c", probe], capture_output=True, timeout=120)
    assert marker.exists()
    marker.unlink()
    # Same content as exporting the reopened file in-process (no render-only changes).
    bpy.ops.wm.open_mainfile(filepath=str(blend), load_ui=False, use_scripts=False)
    here = _export()
    here.source = snap.source
    assert differences(snap, here) == []
    assert not marker.exists()


# --------------------------------------------------------------------------- Cycles


@pytest.mark.cycles
def test_object_random_matches_cycles(tmp_path: Path) -> None:
    """Object Info Random as Cycles renders it: real objects (non-ASCII name), instances."""
    scene = _reset()
    mat = bpy.data.materials.new("Random")
    nt = mat.node_tree
    nt.nodes.clear()
    info, em = nt.nodes.new("ShaderNodeObjectInfo"), nt.nodes.new("ShaderNodeEmission")
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    nt.links.new(info.outputs["Random"], em.inputs["Color"])
    nt.links.new(em.outputs[0], out.inputs["Surface"])

    def plane(name: str, x: float, y: float, coll: Any = scene) -> None:
        me = _mesh(name, [(-.4, -.4, 0), (.4, -.4, 0), (.4, .4, 0), (-.4, .4, 0)],
                   [(0, 1, 2, 3)])
        me.materials.append(mat)
        _object(coll, name, me, (x, y, 0.0))

    plane("Réal", 0.0, 0.0)
    plane("Other", 1.0, 0.0)
    coll = bpy.data.collections.new("C")
    plane("Inst", 0.0, 0.0, coll)
    e = bpy.data.objects.new("E", None)
    e.instance_type, e.instance_collection, e.location = "COLLECTION", coll, (0.0, 1.0, 0.0)
    _link(scene, e)
    cam = _object(scene, "Cam", bpy.data.cameras.new("Cam"), (0.5, 0.5, 5.0))
    cam.data.type, cam.data.ortho_scale = "ORTHO", 2.0
    scene.camera = cam
    scene.world = None
    scene.render.engine = "CYCLES"
    scene.cycles.samples, scene.cycles.use_denoising = 1, False
    scene.cycles.pixel_filter_type, scene.cycles.filter_width = "BOX", 0.01
    scene.render.resolution_x = scene.render.resolution_y = 8
    scene.render.filepath = str(tmp_path / "random.exr")
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(str(tmp_path / "random.exr"))
    px = np.empty(8 * 8 * 4, np.float32)
    img.pixels.foreach_get(px)
    px = px.reshape(8, 8, 4)  # bottom row first
    snap = _export()
    assert len(snap.instances) == 3
    for inst in snap.instances:
        x, y = inst.matrix_world[0, 3], inst.matrix_world[1, 3]
        col, row = int((x + 0.55) / 0.25), int((y + 0.55) / 0.25)
        assert px[row, col, 0] == np.float32(inst.random), inst.name
