"""Blender's own USD export read by read_usd, and our USD read by Blender's importer."""

from __future__ import annotations

import math

import bpy
import numpy as np
import pytest

from lightspeed.compiler import scene as sc
from lightspeed.compiler.blackbody import blackbody_rgb
from lightspeed.compiler.usd import read_usd, write_usd

BASE_COLOR = (0.8, 0.2, 0.1, 1.0)


def _light(name: str, kind: str, energy: float, location, **props) -> bpy.types.Object:
    data = bpy.data.lights.new(name, kind)
    data.energy = energy
    for k, v in props.items():
        setattr(data, k, v)
    obj = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(obj)
    obj.location = location
    return obj


def _build_scene() -> None:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    bpy.ops.mesh.primitive_cube_add(size=2.0, location=(1.0, 2.0, 3.0))
    cube = bpy.context.active_object
    cube.name = "Box"
    mat = bpy.data.materials.new("Red")
    mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = BASE_COLOR
    cube.data.materials.append(mat)
    _light("Point", "POINT", 100.0, (0.0, 0.0, 5.0), shadow_soft_size=0.2,
           color=(1.0, 0.5, 0.25))
    _light("Spot", "SPOT", 200.0, (3.0, 0.0, 5.0), spot_size=math.radians(60.0),
           spot_blend=0.3, shadow_soft_size=0.1)
    _light("Panel", "AREA", 50.0, (-3.0, 0.0, 5.0), shape="RECTANGLE", size=2.0,
           size_y=0.5)
    _light("Sun", "SUN", 3.0, (0.0, 0.0, 10.0), angle=math.radians(2.0))
    cam_data = bpy.data.cameras.new("Cam")
    cam_data.lens = 35.0
    cam = bpy.data.objects.new("Cam", cam_data)
    scene.collection.objects.link(cam)
    cam.location = (0.0, -10.0, 2.0)
    scene.camera = cam


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> sc.SceneSnapshot:
    _build_scene()
    path = str(tmp_path_factory.mktemp("usd") / "blender.usda")
    result = bpy.ops.wm.usd_export(filepath=path)
    assert result == {"FINISHED"}
    return read_usd(path)


def test_lights_come_back_in_blender_units(exported):
    s = exported
    assert {lt.name: lt.type for lt in s.lights} == {
        "Point": "POINT", "Spot": "SPOT", "Panel": "AREA", "Sun": "SUN"}
    point, spot, panel, sun = (s.light(n) for n in ("Point", "Spot", "Panel", "Sun"))
    assert point.energy == pytest.approx(100.0, rel=1e-4)
    assert spot.energy == pytest.approx(200.0, rel=1e-4)
    assert panel.energy == pytest.approx(50.0, rel=1e-4)
    assert sun.energy == pytest.approx(3.0, rel=1e-4)
    assert point.radius == pytest.approx(0.2, rel=1e-6)
    assert spot.spot_size == pytest.approx(math.radians(60.0), rel=1e-5)
    assert spot.spot_blend == pytest.approx(0.3, rel=1e-6)
    assert (panel.shape, panel.size, panel.size_y) == ("RECTANGLE", 2.0, 0.5)
    assert sun.angle == pytest.approx(math.radians(2.0), rel=1e-5)
    assert point.color == pytest.approx((1.0, 0.5, 0.25))
    assert spot.color == pytest.approx((1.0, 1.0, 1.0))
    np.testing.assert_allclose(point.location, [0, 0, 5], atol=1e-6)
    np.testing.assert_allclose(spot.location, [3, 0, 5], atol=1e-6)
    np.testing.assert_allclose(panel.location, [-3, 0, 5], atol=1e-6)
    np.testing.assert_allclose(spot.direction, [0, 0, -1], atol=1e-6)


def test_camera_mesh_and_material(exported):
    s = exported
    assert s.camera.name == "Cam"
    assert s.camera.lens == pytest.approx(35.0, rel=1e-5)
    assert s.camera.sensor_width == pytest.approx(36.0, rel=1e-5)
    assert (s.render.resolution_x, s.render.resolution_y) == (1920, 1080)
    np.testing.assert_allclose(s.camera.matrix_world[:3, 3], [0, -10, 2], atol=1e-6)
    box = s.instance("Box")
    assert s.meshes[box.mesh].triangle_count == 12
    assert s.triangle_count == 12
    np.testing.assert_allclose(box.matrix_world[:3, 3], [1, 2, 3], atol=1e-6)
    mat = s.materials[box.materials[0]]
    assert mat.name == "Red"
    principled = mat.node_tree.node("Principled BSDF")
    assert principled.input("Base Color").default == pytest.approx(BASE_COLOR, rel=1e-6)
    link = mat.node_tree.links_to("Material Output", "Surface")[0]
    assert link.from_node == "Principled BSDF"
    s.validate()


def test_blender_imports_our_lights_with_the_same_energies(tmp_path):
    """Our writer's standard attributes mean to Blender what we meant."""
    lights = [
        sc.Light(name="Key", type="POINT", energy=120.0, radius=0.3,
                 matrix_world=np.array([[1, 0, 0, 1], [0, 1, 0, 2], [0, 0, 1, 3],
                                        [0, 0, 0, 1]], float)),
        sc.Light(name="Cone", type="SPOT", energy=80.0, spot_size=math.radians(40.0),
                 spot_blend=0.25),
        sc.Light(name="Card", type="AREA", shape="RECTANGLE", size=1.5, size_y=0.75,
                 energy=40.0),
        sc.Light(name="Sky", type="SUN", energy=2.5, angle=math.radians(3.0)),
    ]
    path = str(tmp_path / "ours.usda")
    write_usd(sc.SceneSnapshot(lights=lights), path)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert bpy.ops.wm.usd_import(filepath=path) == {"FINISHED"}
    got = {o.name: o for o in bpy.data.objects if o.type == "LIGHT"}
    assert set(got) == {"Key", "Cone", "Card", "Sky"}
    assert got["Key"].data.energy == pytest.approx(120.0, rel=1e-4)
    assert got["Key"].data.shadow_soft_size == pytest.approx(0.3, rel=1e-6)
    assert tuple(got["Key"].matrix_world.translation) == pytest.approx((1.0, 2.0, 3.0))
    assert got["Cone"].data.type == "SPOT"
    assert got["Cone"].data.energy == pytest.approx(80.0, rel=1e-4)
    assert got["Cone"].data.spot_size == pytest.approx(math.radians(40.0), rel=1e-5)
    assert got["Cone"].data.spot_blend == pytest.approx(0.25, rel=1e-6)
    assert got["Card"].data.energy == pytest.approx(40.0, rel=1e-4)
    assert (got["Card"].data.size, got["Card"].data.size_y) == pytest.approx((1.5, 0.75))
    assert got["Sky"].data.energy == pytest.approx(2.5, rel=1e-4)
    assert got["Sky"].data.angle == pytest.approx(math.radians(3.0), rel=1e-5)


def test_blackbody_matches_blender_temperature_color():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    light = bpy.data.lights.new("T", "POINT")
    light.use_temperature = True
    for kelvin in (800.0, 964.0, 965.0, 1200.0, 1500.0, 2500.0, 3200.0, 5000.0, 6364.0,
                   6500.0, 9000.0, 11999.0, 12000.0, 20000.0):
        light.temperature = kelvin
        assert blackbody_rgb(kelvin) == pytest.approx(tuple(light.temperature_color),
                                                      abs=1e-5), kelvin


def test_blender_exported_temperature(tmp_path):
    """Blender writes colorTemperature only when it is not 6500 K, on or off."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    for name, kelvin in (("Warm", 3000.0), ("Plain", 6500.0)):
        data = bpy.data.lights.new(name, "POINT")
        data.use_temperature, data.temperature = True, kelvin
        bpy.context.scene.collection.objects.link(bpy.data.objects.new(name, data))
    path = str(tmp_path / "temp.usda")
    bpy.ops.wm.usd_export(filepath=path)
    s = read_usd(path)
    warm = s.light("Warm")
    assert warm.use_temperature and warm.temperature == 3000.0
    assert warm.temperature_color == pytest.approx(
        tuple(bpy.data.lights["Warm"].temperature_color), abs=1e-5)
    plain = s.light("Plain")  # enableColorTemperature: on at 6500 K, as Blender imports it
    assert plain.use_temperature and plain.temperature == 6500.0
