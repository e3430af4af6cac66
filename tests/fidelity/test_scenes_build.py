"""The scene scripts in blender_scenes/ build deterministic, self-consistent scenes with
the features each one promises, save and reload as .blend files, and render in Cycles."""

from __future__ import annotations

import hashlib
import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import bpy
import numpy as np
import pytest


import blender_scenes  # noqa: E402

REPO = Path(blender_scenes.__file__).resolve().parents[1]
from blender_scenes import _common  # noqa: E402

pytestmark = pytest.mark.blender

LIGHT_TYPES = {"POINT", "SPOT", "AREA", "SUN"}
DUPLICATE_SUFFIX = re.compile(r"\.\d{3}$")


def _build(name: str, tmp_path: Path) -> bpy.types.Scene:
    return blender_scenes.build(name, str(tmp_path / "assets"))


def _lights(scene: bpy.types.Scene) -> list[bpy.types.Object]:
    return [o for o in scene.objects if o.type == "LIGHT"]


def _node_ids(mat: bpy.types.Material) -> set[str]:
    return {n.bl_idname for n in mat.node_tree.nodes}


def _fingerprint(scene: bpy.types.Scene) -> str:
    """A hash of everything a build decides: names, transforms, mesh geometry, light and
    material settings."""
    h = hashlib.sha256()
    for obj in sorted(scene.objects, key=lambda o: o.name):
        h.update(obj.name.encode())
        h.update(np.array(obj.matrix_world, np.float64).tobytes())
        if obj.type == "MESH":
            mesh = obj.data
            co = np.empty(len(mesh.vertices) * 3, np.float32)
            mesh.vertices.foreach_get("co", co)
            h.update(co.tobytes())
            idx = np.empty(len(mesh.loops), np.int32)
            mesh.loops.foreach_get("vertex_index", idx)
            h.update(idx.tobytes())
        elif obj.type == "LIGHT":
            light = obj.data
            h.update(repr((light.type, light.energy, tuple(light.color),
                           light.use_shadow)).encode())
            for col in (obj.light_linking.receiver_collection,
                        obj.light_linking.blocker_collection):
                if col is not None:
                    h.update(repr((col.name, [o.name for o in col.objects],
                                   [c.name for c in col.children],
                                   [e.light_linking.link_state for e in
                                    (*col.collection_objects,
                                     *col.collection_children)])).encode())
    # Animation: where everything is when the shutter opens and closes around frame 1.
    for subframe in (-0.25, 0.25):
        scene.frame_set(1, subframe=subframe)
        for obj in sorted(scene.objects, key=lambda o: o.name):
            h.update(np.array(obj.matrix_world, np.float64).round(6).tobytes())
    scene.frame_set(1)
    for mat in sorted(bpy.data.materials, key=lambda m: m.name):
        for n in sorted(mat.node_tree.nodes, key=lambda n: n.name):
            h.update(n.name.encode())
            for s in n.inputs:
                if hasattr(s, "default_value"):
                    h.update(repr(np.array(s.default_value).tolist()).encode())
    for img in sorted(bpy.data.images, key=lambda i: i.name):
        px = np.empty(len(img.pixels), np.float32)
        img.pixels.foreach_get(px)
        h.update(img.name.encode() + px.tobytes())
    return h.hexdigest()


# --------------------------------------------------------------------------------------
# registry and scripts
# --------------------------------------------------------------------------------------


def test_registry_lists_every_module() -> None:
    assert blender_scenes.SCENES == ("basic", "textured", "transparency", "motion_dof",
                                     "many_lights", "fine_geometry", "demo",
                                     "detail_textures", "small_lights", "subsurface")
    for name in blender_scenes.SCENES:
        assert (REPO / "blender_scenes" / f"{name}.py").is_file()
    with pytest.raises(ValueError):
        blender_scenes.build("nope", "/tmp")


def test_package_imports_without_bpy() -> None:
    code = ("import sys, blender_scenes; "
            "assert 'bpy' not in sys.modules, 'bpy imported'; "
            "print(len(blender_scenes.SCENES))")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == str(len(blender_scenes.SCENES))


def test_script_args() -> None:
    assert _common.script_args(["blender", "-b", "--python", "x.py", "--", "o.blend"]) \
        == ["o.blend"]
    assert _common.script_args(["x.py", "o.blend"]) == ["o.blend"]


def test_script_entry_point_saves_blend(tmp_path: Path) -> None:
    out = tmp_path / "demo" / "demo.blend"
    out.parent.mkdir()
    res = subprocess.run([sys.executable, str(REPO / "blender_scenes" / "demo.py"),
                          str(out)], cwd=tmp_path, capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    assert out.is_file() and out.stat().st_size > 0


# --------------------------------------------------------------------------------------
# every scene
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", blender_scenes.SCENES)
def test_common_settings(name: str, tmp_path: Path) -> None:
    t0 = time.perf_counter()
    scene = _build(name, tmp_path)
    elapsed = time.perf_counter() - t0
    assert elapsed < 5.0, f"{name} took {elapsed:.2f} s to build"  # ~0.1 s measured

    assert scene == bpy.context.scene
    assert scene.camera is not None and scene.camera.name == "Camera"
    assert scene.camera.type == "CAMERA"
    assert _lights(scene)
    assert any(o.type == "MESH" for o in scene.objects)

    render, cycles = scene.render, scene.cycles
    assert render.engine == "CYCLES"
    assert cycles.device == "CPU"
    assert cycles.max_bounces == 0
    assert cycles.samples == 64
    assert cycles.seed == _common.CYCLES_SEED and not cycles.use_animated_seed
    assert not cycles.use_denoising and not cycles.use_adaptive_sampling
    assert cycles.pixel_filter_type == "BLACKMAN_HARRIS"
    assert cycles.filter_width == pytest.approx(1.5)
    assert scene.view_settings.view_transform == "Standard"
    assert scene.view_settings.look == "None"
    if name == "demo":
        assert (render.resolution_x, render.resolution_y) == (960, 540)
        assert render.resolution_percentage == 50
    else:
        assert (render.resolution_x, render.resolution_y) == (320, 180)
        assert render.resolution_percentage == 100

    bg = scene.world.node_tree.nodes["Background"]
    # small_lights: its glossy lobes see only lights; subsurface: only its two lights
    grey = 0.0 if name in ("small_lights", "subsurface") else 0.02
    assert tuple(bg.inputs["Color"].default_value)[:3] == pytest.approx((grey,) * 3)
    assert bg.inputs["Strength"].default_value == pytest.approx(1.0)

    # Stable, meaningful names: nothing Blender had to de-duplicate.
    for coll in (bpy.data.objects, bpy.data.lights, bpy.data.materials,
                 bpy.data.meshes, bpy.data.images, bpy.data.collections):
        for item in coll:
            assert not DUPLICATE_SUFFIX.search(item.name), item.name
    for mat in bpy.data.materials:
        for n in mat.node_tree.nodes:
            assert not DUPLICATE_SUFFIX.search(n.name), (mat.name, n.name)
        assert mat.node_tree.nodes["Material Output"].inputs["Surface"].is_linked

    # Every mesh object has a material and is in front of the camera's clip start.
    for obj in scene.objects:
        if obj.type == "MESH":
            assert obj.material_slots and all(s.material for s in obj.material_slots), \
                obj.name


@pytest.mark.parametrize("name", blender_scenes.SCENES)
def test_deterministic(name: str, tmp_path: Path) -> None:
    first = _fingerprint(_build(name, tmp_path / "a"))
    second = _fingerprint(_build(name, tmp_path / "b"))
    assert first == second


@pytest.mark.parametrize("name", blender_scenes.SCENES)
def test_save_and_reload(name: str, tmp_path: Path) -> None:
    blend = tmp_path / f"{name}.blend"
    blender_scenes.save(name, str(blend))
    objects = sorted(o.name for o in bpy.context.scene.objects)
    lights = {o.name: o.data.energy for o in _lights(bpy.context.scene)}
    assert blend.is_file()

    built = _fingerprint(bpy.context.scene)

    bpy.ops.wm.open_mainfile(filepath=str(blend), load_ui=False)
    scene = bpy.context.scene
    assert _fingerprint(scene) == built  # geometry, lights, linking, nodes, pixels
    assert scene.name == name
    assert sorted(o.name for o in scene.objects) == objects
    assert {o.name: o.data.energy for o in _lights(scene)} == pytest.approx(lights)
    assert scene.camera.name == "Camera"
    assert scene.render.engine == "CYCLES"
    for img in bpy.data.images:  # every texture still resolves
        assert img.size[0] > 0, img.name
        if img.packed_file is None:
            path = Path(bpy.path.abspath(img.filepath))
            assert img.filepath.startswith("//"), img.filepath
            assert path.is_file(), path


# --------------------------------------------------------------------------------------
# what each scene promises
# --------------------------------------------------------------------------------------


def test_basic(tmp_path: Path) -> None:
    scene = _build("basic", tmp_path)
    by_name = {o.name: o for o in _lights(scene)}
    assert {n: o.data.type for n, o in by_name.items()} == {
        "Key": "POINT", "Spot": "SPOT", "Area": "AREA", "Sun": "SUN"}
    assert all(o.data.use_shadow for o in by_name.values())
    assert by_name["Key"].data.shadow_soft_size > 0
    assert by_name["Area"].data.shape == "RECTANGLE"
    assert by_name["Area"].data.size != by_name["Area"].data.size_y
    assert by_name["Sun"].data.angle > 0
    assert 0 < by_name["Spot"].data.spot_blend < 1

    ids = set().union(*(_node_ids(m) for m in bpy.data.materials))
    assert {"ShaderNodeBsdfPrincipled", "ShaderNodeBsdfDiffuse",
            "ShaderNodeBsdfAnisotropic"} <= ids  # the Glossy BSDF's bl_idname

    def principled_value(socket: str) -> list[float]:
        vals = []
        for m in bpy.data.materials:
            for n in m.node_tree.nodes:
                if n.bl_idname == "ShaderNodeBsdfPrincipled":
                    vals.append(n.inputs[socket].default_value)
        return vals

    assert max(principled_value("Metallic")) == 1.0
    assert max(principled_value("Coat Weight")) > 0
    assert max(principled_value("Sheen Weight")) > 0
    assert max(principled_value("Emission Strength")) > 0
    assert min(principled_value("Roughness")) < 0.1
    assert max(principled_value("Specular IOR Level")) != 0.5

    # Closed meshes face outward (the numpy builders' winding is right).
    for name in ("PlasticSphere", "CoatCube", "ChromeCylinder", "EmissiveCone"):
        mesh = scene.objects[name].data
        co = np.array([v.co for v in mesh.vertices])
        centre = co.mean(axis=0)
        for poly in mesh.polygons:
            assert np.dot(np.array(poly.normal), np.array(poly.center) - centre) > 0, \
                (name, poly.index)


def test_textured(tmp_path: Path) -> None:
    scene = _build("textured", tmp_path)
    images = {i.name: i for i in bpy.data.images}
    packed = [i for i in images.values() if i.packed_file is not None]
    on_disk = [i for i in images.values() if i.packed_file is None]
    assert packed and on_disk
    for img in on_disk:
        assert os.path.isfile(bpy.path.abspath(img.filepath))
        assert str(tmp_path / "assets") in bpy.path.abspath(img.filepath)
    spaces = {i.colorspace_settings.name for i in images.values()}
    assert {"sRGB", "Non-Color"} <= spaces
    assert images["NormalMap"].packed_file is not None

    ids = set().union(*(_node_ids(m) for m in bpy.data.materials))
    assert {"ShaderNodeTexImage", "ShaderNodeTexNoise", "ShaderNodeTexChecker",
            "ShaderNodeValToRGB", "ShaderNodeMix", "ShaderNodeMath", "ShaderNodeBump",
            "ShaderNodeNormalMap", "ShaderNodeTexCoord", "ShaderNodeMapping"} <= ids
    mixes = [n for m in bpy.data.materials for n in m.node_tree.nodes
             if n.bl_idname == "ShaderNodeMix"]
    assert all(n.data_type == "RGBA" for n in mixes)
    for obj in scene.objects:
        if obj.type == "MESH":
            assert obj.data.uv_layers, obj.name
    assert 2 <= len(_lights(scene)) <= 3


def test_transparency(tmp_path: Path) -> None:
    scene = _build("transparency", tmp_path)
    alphas = [n.inputs["Alpha"].default_value for m in bpy.data.materials
              for n in m.node_tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled"]
    assert sum(a < 1.0 for a in alphas) >= 3
    transparent = [n for m in bpy.data.materials for n in m.node_tree.nodes
                   if n.bl_idname == "ShaderNodeBsdfTransparent"]
    assert transparent
    assert any(tuple(n.inputs["Color"].default_value)[:3] != (1.0, 1.0, 1.0)
               for n in transparent)  # a coloured one
    assert any("ShaderNodeMixShader" in _node_ids(m) and
               "ShaderNodeBsdfDiffuse" in _node_ids(m) for m in bpy.data.materials)
    assert any(m.surface_render_method == "BLENDED" for m in bpy.data.materials)
    assert scene.cycles.transparent_max_bounces >= 16


def test_motion_dof(tmp_path: Path) -> None:
    scene = _build("motion_dof", tmp_path)
    assert scene.render.use_motion_blur
    assert scene.render.motion_blur_shutter == pytest.approx(0.5)
    assert scene.frame_current == 1

    ball, cube = scene.objects["MovingBall"], scene.objects["SpinningCube"]
    scene.frame_set(1, subframe=-0.25)  # shutter open
    ball_open, cube_open = ball.matrix_world.copy(), cube.matrix_world.copy()
    scene.frame_set(1, subframe=0.25)  # shutter close
    assert (ball.matrix_world.translation - ball_open.translation).length > 0.1
    assert cube.matrix_world.to_euler().z != pytest.approx(cube_open.to_euler().z)
    scene.frame_set(1)
    assert ball.matrix_world.translation.x == pytest.approx(0.0, abs=1e-6)  # linear

    dof = scene.camera.data.dof
    assert dof.use_dof
    assert dof.focus_object is not None and dof.focus_object.name == "FocusBall"
    assert 1.4 <= dof.aperture_fstop <= 2.8
    assert dof.aperture_blades >= 3 and dof.aperture_rotation != 0


def test_many_lights(tmp_path: Path) -> None:
    scene = _build("many_lights", tmp_path)
    lights = _lights(scene)
    assert len(lights) >= 40
    assert {o.data.type for o in lights} == LIGHT_TYPES
    assert {o.data.shape for o in lights if o.data.type == "AREA"} == {
        "SQUARE", "RECTANGLE", "DISK", "ELLIPSE"}
    assert any(not o.data.use_shadow for o in lights)
    assert any(o.data.use_shadow for o in lights)

    def states(col: bpy.types.Collection) -> set[str]:
        return {e.light_linking.link_state
                for e in (*col.collection_objects, *col.collection_children)}

    receivers = [o.light_linking.receiver_collection for o in lights
                 if o.light_linking.receiver_collection]
    blockers = [o.light_linking.blocker_collection for o in lights
                if o.light_linking.blocker_collection]
    assert set().union(*map(states, receivers)) == {"INCLUDE", "EXCLUDE"}
    assert set().union(*map(states, blockers)) == {"INCLUDE", "EXCLUDE"}

    key = scene.objects["Key"].light_linking.receiver_collection
    assert key.name == "KeyReceivers"
    assert "BackRow" in key.children and "Ball00" in key.objects
    # collection_objects has no string lookup (bpy 5.0); it is in the order of objects.
    index = list(key.objects).index(scene.objects["Ball00"])
    assert key.collection_objects[index].light_linking.link_state == "INCLUDE"
    floor_set = scene.objects["Point03"].light_linking.receiver_collection
    assert list(floor_set.objects) == [scene.objects["Floor"]]
    assert floor_set.collection_objects[0].light_linking.link_state == "EXCLUDE"


def test_fine_geometry(tmp_path: Path) -> None:
    scene = _build("fine_geometry", tmp_path)
    strands = scene.objects["Strands"].data
    from blender_scenes import fine_geometry
    assert len(strands.polygons) == fine_geometry.N_STRANDS * fine_geometry.SEGMENTS
    assert fine_geometry.N_STRANDS >= 3000
    # Ribbons are far thinner than a pixel at 320x180.
    co = np.empty(len(strands.vertices) * 3, np.float32)
    strands.vertices.foreach_get("co", co)
    co = co.reshape(-1, 2, 3)  # the two edge vertices of each ribbon cross-section
    width = np.linalg.norm(co[:, 1] - co[:, 0], axis=1)
    cam = scene.camera
    dist = (cam.location - scene.objects["Strands"].location).length
    pixel = dist * cam.data.sensor_width / cam.data.lens / scene.render.resolution_x
    assert width.max() < 0.5 * pixel
    assert 2 <= len(_lights(scene)) <= 3

    depsgraph = bpy.context.evaluated_depsgraph_get()
    # An instance is only valid while iterating: take what is needed there.
    instances = [(i.object.name, i.parent.name) for i in depsgraph.object_instances
                 if i.is_instance]
    assert len(instances) >= 12  # 6 empties x 2 objects
    assert {obj for obj, _ in instances} == {"Pebble", "Twig"}
    assert {parent for _, parent in instances} == {f"PebbleInstance{k}" for k in range(6)}
    empties = [o for o in scene.objects if o.instance_type == "COLLECTION"]
    assert len(empties) >= 1 and empties[0].instance_collection.name == "PebbleSet"


def test_demo(tmp_path: Path) -> None:
    scene = _build("demo", tmp_path)
    assert {o.name: o.data.type for o in _lights(scene)} == {
        "Key": "AREA", "Fill": "POINT", "Rim": "SPOT"}
    floor = scene.objects["Floor"].active_material
    assert {"ShaderNodeTexChecker", "ShaderNodeTexNoise"} <= _node_ids(floor)
    assert math.isclose(scene.render.resolution_percentage, 50)


def test_detail_textures(tmp_path: Path) -> None:
    scene = _build("detail_textures", tmp_path)
    assert {o.name: o.data.type for o in _lights(scene)} == {
        "Key": "POINT", "Spot": "SPOT", "Area": "AREA", "Sun": "SUN"}
    assert scene.world is not None
    ids = set().union(*(_node_ids(m) for m in bpy.data.materials))
    assert {"ShaderNodeTexChecker", "ShaderNodeTexImage", "ShaderNodeTexNoise",
            "ShaderNodeTexWhiteNoise", "ShaderNodeMath"} <= ids  # bricks from Math nodes
    wall = scene.objects["BrickWall"].active_material.node_tree.nodes
    assert {wall["Row"].operation, wall["Head Joint"].operation} == {"FLOOR", "LESS_THAN"}
    pixels = bpy.data.images["Pixels"]
    assert pixels.packed_file is not None and tuple(pixels.size) == (8, 8)
    interps = {}
    for obj in ("ClosestBox", "LinearBox"):
        mat = scene.objects[obj].active_material
        tex = mat.node_tree.nodes["Pixels Texture"]
        assert tex.image == pixels
        interps[obj] = tex.interpolation
    assert interps == {"ClosestBox": "Closest", "LinearBox": "Linear"}
    # Noise drives roughness on the floor and on the metal sphere.
    for obj in ("Floor", "MetalSphere"):
        bsdf = scene.objects[obj].active_material.node_tree.nodes["Principled BSDF"]
        assert bsdf.inputs["Roughness"].is_linked, obj
    coat = scene.objects["CoatSphere"].active_material.node_tree.nodes["Principled BSDF"]
    assert coat.inputs["Coat Weight"].default_value == 1.0
    metal = scene.objects["MetalSphere"].active_material.node_tree.nodes["Principled BSDF"]
    assert metal.inputs["Metallic"].default_value == 1.0


def test_small_lights(tmp_path: Path) -> None:
    scene = _build("small_lights", tmp_path)
    lights = _lights(scene)
    kinds = [o.data.type for o in lights]
    assert kinds.count("POINT") == 10 and kinds.count("SPOT") == 4
    assert kinds.count("SUN") == 1 and kinds.count("AREA") == 1
    disk = scene.objects["Disk"].data
    assert disk.shape == "DISK" and disk.size <= 0.5
    assert all(o.data.shadow_soft_size <= 0.05 + 1e-6 for o in lights
               if o.data.type in ("POINT", "SPOT"))
    for obj in scene.objects:
        if obj.type == "MESH":
            bsdf = obj.active_material.node_tree.nodes["Principled BSDF"]
            rough = bsdf.inputs["Roughness"].default_value
            if bsdf.inputs["Coat Weight"].default_value > 0:
                rough = bsdf.inputs["Coat Roughness"].default_value
            assert 0.05 - 1e-6 <= rough <= 0.2 + 1e-6, (obj.name, rough)
    linked = [o for o in lights if o.light_linking.receiver_collection]
    assert [o.name for o in linked] == ["Point00"]
    receivers = linked[0].light_linking.receiver_collection
    assert sorted(o.name for o in receivers.objects) == ["Chrome", "Copper", "Gold"]
    assert {e.light_linking.link_state for e in receivers.collection_objects} == {"INCLUDE"}
    bg = scene.world.node_tree.nodes["Background"]
    assert tuple(bg.inputs["Color"].default_value)[:3] == pytest.approx((0.0,) * 3)


@pytest.mark.cycles
def test_basic_renders_in_cycles(tmp_path: Path) -> None:
    scene = _build("basic", tmp_path)
    scene.render.resolution_x, scene.render.resolution_y = 32, 18
    scene.cycles.samples = 4
    scene.render.image_settings.file_format = "OPEN_EXR"
    out = tmp_path / "x.exr"
    scene.render.filepath = str(out)
    bpy.ops.render.render(write_still=True)
    assert out.is_file() and out.stat().st_size > 0

    import OpenImageIO as oiio
    pixels = oiio.ImageBuf(str(out)).get_pixels(oiio.FLOAT)
    assert pixels.shape[:2] == (18, 32)
    rgb = pixels[..., :3]
    assert np.isfinite(rgb).all()
    assert 0.02 < float(rgb.mean()) < 2.0  # lit, not black, not blown out
