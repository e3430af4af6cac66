"""USD I/O without bpy: lossless round trips, reading other tools' USD, bad input."""

from __future__ import annotations

import dataclasses
import math
import os
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade, Vt

from lightspeed.compiler import scene as sc
from lightspeed.compiler.scene import SnapshotError, differences
from lightspeed.compiler.blackbody import blackbody_rgb
from lightspeed.compiler.usd import read_usd, write_usd

# --------------------------------------------------------------------------- fixtures


def _rot_z(angle: float, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    m = np.eye(4)
    c, s = math.cos(angle), math.sin(angle)
    m[:2, :2] = [[c, -s], [s, c]]
    m[:3, 3] = t
    return m


def _sock(ident, typ, default=None, linked=False, name=None):
    return sc.Socket(identifier=ident, name=name or ident, type=typ, default=default,
                     linked=linked)


def _material_tree() -> sc.NodeTree:
    principled = sc.Node(
        name="Principled BSDF", type="ShaderNodeBsdfPrincipled",
        inputs=[_sock("Base Color", "RGBA", (0.8, 0.3, 0.1, 1.0), linked=True),
                _sock("Roughness", "VALUE", 0.25, linked=True),
                _sock("Metallic", "VALUE", 0.1),
                _sock("IOR", "VALUE", 1.45),
                _sock("Alpha", "VALUE", 0.9),
                _sock("Emission Color", "RGBA", (1.0, 0.5, 0.0, 1.0)),
                _sock("Emission Strength", "VALUE", 2.0)],
        outputs=[_sock("BSDF", "SHADER", linked=True)],
        settings={"distribution": "MULTI_GGX", "subsurface_method": "RANDOM_WALK"})
    image = sc.Node(
        name="Image Texture", type="ShaderNodeTexImage", image="checker.png",
        inputs=[_sock("Vector", "VECTOR", (0.0, 0.0, 0.0), linked=True)],
        outputs=[_sock("Color", "RGBA", (0.8, 0.8, 0.8, 1.0), linked=True),
                 _sock("Alpha", "VALUE", 0.0)],
        settings={"interpolation": "Closest", "extension": "EXTEND", "projection": "FLAT"})
    uv = sc.Node(name="UV Map", type="ShaderNodeUVMap",
                 outputs=[_sock("UV", "VECTOR", (0.0, 0.0, 0.0), linked=True)],
                 settings={"uv_map": "Detail uv", "from_instancer": False})
    group = sc.Node(name="Group", type="ShaderNodeGroup", group="Rough Group", label="Rough",
                    inputs=[_sock("Socket_0", "VALUE", 0.5, name="Amount")],
                    outputs=[_sock("Socket_1", "VALUE", None, linked=True, name="Result")])
    reroute = sc.Node(name="Reroute", type="NodeReroute",
                      inputs=[_sock("Input", "RGBA", None, linked=True)],
                      outputs=[_sock("Output", "RGBA", None, linked=True)], parent="Frame")
    frame = sc.Node(name="Frame", type="NodeFrame", label="Textures",
                    settings={"shrink": True, "label_size": 20})
    muted = sc.Node(name="Muted Math", type="ShaderNodeMath", mute=True,
                    inputs=[_sock("Value", "VALUE", 0.5), _sock("Value_001", "VALUE", -1e-30)],
                    outputs=[_sock("Value", "VALUE")], settings={"operation": "MULTIPLY",
                                                                  "use_clamp": False})
    out = sc.Node(name="Material Output", type="ShaderNodeOutputMaterial",
                  inputs=[_sock("Surface", "SHADER", linked=True), _sock("Volume", "SHADER"),
                          _sock("Displacement", "VECTOR", (0.0, 0.0, 0.0))],
                  settings={"is_active_output": True, "target": "ALL"})
    links = [
        sc.Link("UV Map", "UV", "Image Texture", "Vector"),
        sc.Link("Image Texture", "Color", "Reroute", "Input"),
        sc.Link("Reroute", "Output", "Principled BSDF", "Base Color"),
        sc.Link("Group", "Socket_1", "Principled BSDF", "Roughness"),
        sc.Link("Principled BSDF", "BSDF", "Material Output", "Surface"),
        sc.Link("Muted Math", "Value", "Material Output", "Displacement", muted=True,
                valid=False),
    ]
    return sc.NodeTree(name="Textured", nodes=[principled, image, uv, group, reroute, frame,
                                               muted, out], links=links)


def _group_tree() -> sc.NodeTree:
    gi = sc.Node(name="Group Input", type="NodeGroupInput",
                 outputs=[_sock("Socket_0", "VALUE", None, linked=True, name="Amount")])
    math_node = sc.Node(name="Math", type="ShaderNodeMath",
                        inputs=[_sock("Value", "VALUE", 0.5, linked=True),
                                _sock("Value_001", "VALUE", 0.5)],
                        outputs=[_sock("Value", "VALUE", linked=True)],
                        settings={"operation": "POWER", "use_clamp": True})
    go = sc.Node(name="Group Output", type="NodeGroupOutput",
                 inputs=[_sock("Socket_1", "VALUE", None, linked=True, name="Result")],
                 settings={"is_active_output": True})
    return sc.NodeTree(
        name="Rough Group", nodes=[gi, math_node, go],
        links=[sc.Link("Group Input", "Socket_0", "Math", "Value"),
               sc.Link("Math", "Value", "Group Output", "Socket_1")],
        interface=[sc.InterfaceSocket("Socket_0", "Amount", "INPUT", "VALUE", 0.5, 0.0, 1.0),
                   sc.InterfaceSocket("Socket_1", "Result", "OUTPUT", "VALUE")])


def _quad_mesh(rng: np.random.Generator) -> sc.Mesh:
    pos = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0.25]], np.float32)
    tris = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    t = len(tris)
    normals = rng.normal(size=(t, 3, 3)).astype(np.float32)
    uv = rng.random((t, 3, 2), dtype=np.float32)
    uv2 = rng.random((t, 3, 2), dtype=np.float32)
    tangent = np.concatenate([rng.normal(size=(t, 3, 3)),
                              np.sign(rng.normal(size=(t, 3, 1)))], axis=2).astype(np.float32)
    col = rng.random((t, 3, 4), dtype=np.float32)
    byte = np.round(rng.random((t, 3, 4)) * 255).astype(np.float32) / np.float32(255)
    weight = rng.random((t, 3, 1), dtype=np.float32)
    wide = rng.random((t, 3, 6), dtype=np.float32)
    return sc.Mesh(
        name="Quad", positions=pos, triangles=tris, corner_normals=normals,
        material_index=np.array([0, 1], np.int32),
        uv_maps={"UVMap": uv, "Detail uv": uv2}, active_uv="Detail uv", render_uv="UVMap",
        tangents={"UVMap": tangent},
        color_attributes={"Col": sc.Attribute("Col", "FLOAT_COLOR", "CORNER", col),
                          "Byte Col": sc.Attribute("Byte Col", "BYTE_COLOR", "POINT", byte)},
        active_color="Byte Col", render_color="Col",
        attributes={"weight": sc.Attribute("weight", "FLOAT", "POINT", weight),
                    "wide": sc.Attribute("wide", "FLOAT", "CORNER", wide)},
        texspace_location=(0.0, 0.0, 0.125), texspace_size=(1.0, 1.0, 0.125),
        orco=pos * np.float32(0.5))


def _tri_mesh() -> sc.Mesh:
    return sc.Mesh(
        name="Tri", positions=np.array([[0, 0, 0], [1, 0, 0], [0, 1, 1e-7]], np.float32),
        triangles=np.array([[0, 1, 2]], np.int32),
        corner_normals=np.tile(np.array([0, 0, 1], np.float32), (1, 3, 1)),
        material_index=np.zeros(1, np.int32))


def _motion(base: np.ndarray, times) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(times, dtype=np.float64)
    mats = np.stack([base @ _rot_z(0.1 * x, (0.3 * x, 0.0, 0.01 * x)) for x in t])
    return t, mats


def rich_snapshot() -> sc.SceneSnapshot:
    """Everything a snapshot can hold, with non-default values everywhere."""
    rng = np.random.default_rng(7)
    render = sc.RenderSettings(
        resolution_x=640, resolution_y=360, resolution_percentage=50, pixel_aspect_x=1.0,
        pixel_aspect_y=1.1, filter_type="GAUSSIAN", filter_width=2.25, film_transparent=True,
        view_transform="AgX", look="AgX - Punchy", exposure=0.5, gamma=1.1,
        display_device="Display P3", frame=7, fps=30.0, samples=16, use_motion_blur=True)
    cam_base = _rot_z(0.3, (0.0, -8.0, 2.0))
    cam_t, cam_m = _motion(cam_base, [-0.3, 0.0, 0.3])
    camera = sc.Camera(
        name="Shot Cam", matrix_world=cam_base, lens=42.0, sensor_width=30.0,
        sensor_height=20.0, sensor_fit="HORIZONTAL", shift_x=0.05, shift_y=-0.02,
        clip_start=0.05, clip_end=250.0,
        dof=sc.DepthOfField(use=True, focus_distance=3.5, fstop=1.8, blades=6, rotation=0.1,
                            ratio=1.2),
        shutter=0.6, shutter_position="CENTER", motion_times=cam_t, motion_matrices=cam_m)
    base_a = _rot_z(0.7, (1.0, 2.0, 0.5))
    mt, mm = _motion(base_a, [-0.3, 0.0, 0.3])
    instances = [
        sc.Instance(name="Quad.A", object_name="Quad", mesh="Quad", object_id=11,
                    matrix_world=base_a, motion_times=mt, motion_matrices=mm,
                    materials=["Textured", "Plain"], pass_index=3, color=(1, 0, 0, 1),
                    random=0.25, lightgroup="key", visible_glossy=False),
        sc.Instance(name="Quad.B", object_name="Quad Copy", mesh="Quad", object_id=12,
                    matrix_world=_rot_z(-0.2, (-3.0, 0.0, 0.0)), materials=["Plain", ""],
                    is_instance=True, parent="Instancer", holdout=True, cast_shadow=False,
                    visible_transmission=False),
        sc.Instance(name="Tri", object_name="Tri", mesh="Tri", object_id=13,
                    matrix_world=np.diag([2.0, 2.0, 2.0, 1.0]), materials=["Plain"],
                    visible_camera=False, visible_diffuse=False),
    ]
    packed = bytes(range(256)) * 3 + b"\x00PNG\x00"
    images = {
        "checker.png": sc.Image(name="checker.png", filepath="/textures/checker.png",
                                source="FILE", colorspace="sRGB", size=(4, 4),
                                file_format="PNG",
                                packed_data=packed),
        "Generated": sc.Image(name="Generated", source="GENERATED", colorspace="Non-Color",
                              alpha_mode="PREMUL", size=(3, 2),
                              pixels=rng.random((2, 3, 4), dtype=np.float32)),
    }
    materials = {
        "Textured": sc.Material(name="Textured", node_tree=_material_tree(),
                                diffuse_color=(0.8, 0.3, 0.1, 1.0), roughness=0.25,
                                metallic=0.1, pass_index=2, blend_method="BLENDED",
                                use_backface_culling=True),
        "Plain": sc.Material(name="Plain", node_tree=None, diffuse_color=(0.2, 0.4, 0.6, 1.0)),
    }
    every = sc.LinkSet(collection="Key Receivers", include=["Quad"], exclude=["Tri"])
    blockers = sc.LinkSet(collection="Blockers", include=[], exclude=["Quad Copy"])
    light_tree = sc.NodeTree(name="Lamp", nodes=[
        sc.Node(name="Emission", type="ShaderNodeEmission",
                inputs=[_sock("Color", "RGBA", (1.0, 0.9, 0.8, 1.0)),
                        _sock("Strength", "VALUE", 1.0)],
                outputs=[_sock("Emission", "SHADER", linked=True)]),
        sc.Node(name="Light Output", type="ShaderNodeOutputLight",
                inputs=[_sock("Surface", "SHADER", linked=True)])],
        links=[sc.Link("Emission", "Emission", "Light Output", "Surface")])
    lights = [
        sc.Light(name="Key", data_name="Key.data", type="POINT",
                 matrix_world=_rot_z(0.0, (0, 0, 5)), color=(1.0, 0.8, 0.6), energy=100.0,
                 radius=0.2, exposure=0.5, receivers=every, node_tree=light_tree,
                 lightgroup="key", use_temperature=True, temperature=3200.0,
                 temperature_color=blackbody_rgb(3200.0), transmission_factor=0.5,
                 visible_glossy=False),
        sc.Light(name="Spot", type="SPOT", matrix_world=_rot_z(1.0, (3, 0, 5)), energy=200.0,
                 spot_size=math.radians(60.0), spot_blend=0.3, radius=0.0,
                 use_soft_falloff=False, blockers=blockers, diffuse_factor=0.5,
                 specular_factor=0.25),
        sc.Light(name="Square", type="AREA", shape="SQUARE", size=1.5, energy=50.0,
                 normalize=False, spread=math.radians(90.0)),
        sc.Light(name="Rect", type="AREA", shape="RECTANGLE", size=2.0, size_y=0.5,
                 energy=75.0, cast_shadow=False),
        sc.Light(name="Disk", type="AREA", shape="DISK", size=0.8, energy=30.0),
        sc.Light(name="Ellipse", type="AREA", shape="ELLIPSE", size=0.8, size_y=0.3,
                 energy=30.0),
        sc.Light(name="Sun", type="SUN", matrix_world=_rot_z(0.5), energy=3.0,
                 angle=math.radians(2.0), color=(1.0, 1.0, 0.9)),
    ]
    world_tree = sc.NodeTree(name="World", nodes=[
        sc.Node(name="Background", type="ShaderNodeBackground",
                inputs=[_sock("Color", "RGBA", (0.05, 0.06, 0.07, 1.0)),
                        _sock("Strength", "VALUE", 0.8)],
                outputs=[_sock("Background", "SHADER", linked=True)]),
        sc.Node(name="World Output", type="ShaderNodeOutputWorld",
                inputs=[_sock("Surface", "SHADER", linked=True)],
                settings={"is_active_output": True, "target": "ALL"})],
        links=[sc.Link("Background", "Background", "World Output", "Surface")])
    return sc.SceneSnapshot(
        name="Rich Scene", source="/tmp/rich.blend", render=render, camera=camera,
        meshes={"Quad": _quad_mesh(rng), "Tri": _tri_mesh()}, instances=instances,
        materials=materials, node_groups={"Rough Group": _group_tree()}, images=images,
        lights=lights, world=sc.World(name="World", color=(0.05, 0.06, 0.07), strength=0.8,
                                      node_tree=world_tree),
        diagnostics=["material 'Plain': uses no nodes"])


def _arrays(obj, path="s"):
    """Every numpy array inside a snapshot, with where it is."""
    if dataclasses.is_dataclass(obj):
        for f in dataclasses.fields(obj):
            yield from _arrays(getattr(obj, f.name), f"{path}.{f.name}")
    elif isinstance(obj, np.ndarray):
        yield path, obj
    elif isinstance(obj, dict):
        for k, v in obj.items():
            yield from _arrays(v, f"{path}[{k}]")
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            yield from _arrays(v, f"{path}[{i}]")


def _assert_same(a: sc.SceneSnapshot, b: sc.SceneSnapshot) -> None:
    assert differences(a, b) == []
    left, right = dict(_arrays(a)), dict(_arrays(b))
    assert left.keys() == right.keys()
    for k in left:
        assert left[k].dtype == right[k].dtype, k
        assert left[k].shape == right[k].shape, k
    assert type(b.images["checker.png"].packed_data) is bytes


# --------------------------------------------------------------------------- round trip


@pytest.fixture(scope="module")
def rich() -> sc.SceneSnapshot:
    s = rich_snapshot()
    s.validate()
    return s


@pytest.mark.parametrize("ext", [".usda", ".usdc", ".usd"])
def test_round_trip_is_lossless(rich, tmp_path, ext):
    path = str(tmp_path / f"scene{ext}")
    write_usd(rich, path)
    back = read_usd(path)
    _assert_same(rich, back)
    assert back.content_hash() == rich.content_hash()
    assert os.listdir(tmp_path) == [f"scene{ext}"]  # no temporary files left


def test_usdc_is_binary_and_usda_is_text(rich, tmp_path):
    write_usd(rich, str(tmp_path / "a.usda"))
    write_usd(rich, str(tmp_path / "a.usd"))
    assert (tmp_path / "a.usda").read_bytes().startswith(b"#usda 1.0")
    assert (tmp_path / "a.usd").read_bytes().startswith(b"PXR-USDC")


def test_file_is_real_usd(rich, tmp_path):
    path = str(tmp_path / "scene.usda")
    write_usd(rich, path)
    stage = Usd.Stage.Open(path)
    assert UsdGeom.GetStageUpAxis(stage) == "Z" and UsdGeom.GetStageMetersPerUnit(stage) == 1
    proto = UsdGeom.Mesh(stage.GetPrimAtPath("/root/Meshes/Quad"))
    assert proto.GetPrim().IsAbstract()  # prototypes are not rendered themselves
    assert list(proto.GetFaceVertexCountsAttr().Get()) == [3, 3]
    # Both instances share the one prototype through internal references.
    for name in ("Quad_A", "Quad_B"):
        geom = stage.GetPrimAtPath(f"/root/Objects/{name}/{name}")
        assert geom.IsA(UsdGeom.Mesh)
        assert len(UsdGeom.Mesh(geom).GetPointsAttr().Get()) == 4
        spec = geom.GetAttribute("points").GetPropertyStack(Usd.TimeCode.Default())[0]
        assert spec.path == Sdf.Path("/root/Meshes/Quad.points")
    pvs = UsdGeom.PrimvarsAPI(proto.GetPrim())
    assert pvs.GetPrimvar("st").GetTypeName() == Sdf.ValueTypeNames.TexCoord2fArray
    assert pvs.GetPrimvar("st").GetInterpolation() == UsdGeom.Tokens.faceVarying
    assert pvs.GetPrimvar("normals").GetInterpolation() == UsdGeom.Tokens.faceVarying
    mi = pvs.GetPrimvar("lightspeed:materialIndex")
    assert mi.GetInterpolation() == UsdGeom.Tokens.uniform and list(mi.Get()) == [0, 1]
    assert pvs.GetPrimvar("Col").GetTypeName() == Sdf.ValueTypeNames.Color4fArray
    # Per-face materials: subsets bound per instance.
    sub = stage.GetPrimAtPath("/root/Objects/Quad_A/Quad_A/slot_1")
    mat, _ = UsdShade.MaterialBindingAPI(sub).ComputeBoundMaterial()
    assert mat.GetPath() == Sdf.Path("/root/Materials/Plain")
    # Motion: one time sample per motion time at frame + time, static matrix as default.
    op = UsdGeom.Xformable(stage.GetPrimAtPath("/root/Objects/Quad_A")).GetOrderedXformOps()[0]
    assert op.GetOpType() == UsdGeom.XformOp.TypeTransform
    assert op.GetTimeSamples() == pytest.approx([6.7, 7.0, 7.3])
    a = rich.instances[0]
    np.testing.assert_array_equal(np.array(op.Get(Usd.TimeCode(7.3))).T, a.motion_matrices[2])
    np.testing.assert_array_equal(np.array(op.Get(Usd.TimeCode.Default())).T, a.matrix_world)
    cam = UsdGeom.Camera(stage.GetPrimAtPath("/root/Camera"))
    assert cam.GetFocalLengthAttr().Get() == pytest.approx(0.42)
    assert cam.GetHorizontalApertureAttr().Get() == pytest.approx(0.30)
    assert cam.GetFStopAttr().Get() == pytest.approx(1.8)
    assert cam.GetShutterOpenAttr().Get() == pytest.approx(-0.3)
    spot = stage.GetPrimAtPath("/root/Lights/Spot")
    assert spot.IsA(UsdLux.SphereLight) and spot.HasAPI(UsdLux.ShapingAPI)
    assert UsdLux.ShapingAPI(spot).GetShapingConeAngleAttr().Get() == pytest.approx(30.0)
    assert UsdLux.SphereLight(spot).GetIntensityAttr().Get() == pytest.approx(200 / math.pi)
    rect = stage.GetPrimAtPath("/root/Lights/Rect")
    assert not UsdLux.ShadowAPI(rect).GetShadowEnableAttr().Get()
    assert stage.GetPrimAtPath("/root/Lights/Disk").IsA(UsdLux.DiskLight)
    assert stage.GetPrimAtPath("/root/Lights/Sun").IsA(UsdLux.DistantLight)
    assert stage.GetPrimAtPath("/root/World").IsA(UsdLux.DomeLight)
    ps = UsdShade.Shader(stage.GetPrimAtPath("/root/Materials/Textured/PreviewSurface"))
    assert ps.GetIdAttr().Get() == "UsdPreviewSurface"
    assert ps.GetInput("emissiveColor").Get() == Gf.Vec3f(2.0, 1.0, 0.0)
    tex = ps.GetInput("diffuseColor").GetValueProducingAttributes()[0].GetPrim()
    assert UsdShade.Shader(tex).GetIdAttr().Get() == "UsdUVTexture"
    reader = UsdShade.Shader(stage.GetPrimAtPath("/root/Materials/Textured/UV_0"))
    assert reader.GetInput("varname").Get() == "Detail_uv"
    assert "lightspeed:image:packed_data" in [
        a.GetName() for a in stage.GetPrimAtPath("/root/Images/checker_png").GetAttributes()]


def test_standard_only_read_of_our_file(rich, tmp_path):
    """What another tool sees in our file, read back through the standard schemas."""
    path = str(tmp_path / "scene.usdc")
    write_usd(rich, path)
    std = read_usd(path, standard_only=True)
    # the packed image's original file is not on this machine: said, not fatal
    assert std.diagnostics == ["camera </root/Camera>: shutter [-0.3, 0.3] ignored "
                               "(Blender's import leaves motion blur off, shutter 0.5 "
                               "frames)",
                               "material </root/Materials/Textured>: texture file "
                               "/textures/checker.png not found"]
    assert len(std.meshes) == 2  # the shared prototype is read once
    a, b = std.instance("Quad"), std.instance("Quad Copy")
    assert a.mesh == b.mesh == "Quad"
    assert a.materials == ["Textured", "Plain"]
    # motion samples over Blender's default shutter (the camera's 0.6 is not read)
    np.testing.assert_array_equal(a.motion_times, [-0.25, 0.0, 0.25])
    want = rich.instances[0].motion_matrices
    np.testing.assert_allclose(a.motion_matrices[1], want[1], atol=1e-12)
    np.testing.assert_allclose(a.motion_matrices[[0, 2], :3, 3],
                               want[1, :3, 3] + (want[[0, 2], :3, 3] - want[1, :3, 3]) * 5 / 6,
                               atol=1e-9)
    quad = std.meshes["Quad"]
    np.testing.assert_array_equal(quad.positions, rich.meshes["Quad"].positions)
    np.testing.assert_array_equal(quad.triangles, rich.meshes["Quad"].triangles)
    np.testing.assert_array_equal(quad.corner_normals, rich.meshes["Quad"].corner_normals)
    np.testing.assert_array_equal(quad.uv_maps["st"], rich.meshes["Quad"].uv_maps["UVMap"])
    np.testing.assert_array_equal(quad.material_index, [0, 1])
    for lt in rich.lights:
        got = std.light(lt.name)
        assert got.type == lt.type
        assert got.energy == pytest.approx(lt.energy, rel=1e-6)
        assert got.exposure == pytest.approx(lt.exposure)
        if lt.use_temperature:  # written as the colour Blender emits
            assert not got.use_temperature
            assert got.color == pytest.approx(np.multiply(lt.color, lt.temperature_color))
        else:
            assert got.color == pytest.approx(lt.color)
        assert got.cast_shadow == lt.cast_shadow
        np.testing.assert_allclose(got.matrix_world, lt.matrix_world, atol=1e-12)
    assert std.light("Spot").spot_size == pytest.approx(math.radians(60), rel=1e-6)
    assert std.light("Spot").spot_blend == pytest.approx(0.3)
    assert std.light("Sun").angle == pytest.approx(math.radians(2), rel=1e-6)
    assert std.light("Rect").shape == "RECTANGLE" and std.light("Rect").size_y == 0.5
    assert std.light("Square").normalize is False
    assert std.light("Key").receivers.contains("Quad")
    assert not std.light("Key").receivers.contains("Tri")
    assert not std.light("Spot").blockers.contains("Quad Copy")
    assert std.light("Spot").blockers.contains("Quad")
    cam = std.camera
    assert cam.lens == pytest.approx(42.0, rel=1e-6)
    assert (std.render.resolution_x, std.render.resolution_y) == (320, 180)
    w0, h0 = rich.camera.view_plane_size(640 / (360 * 1.1))
    w1, h1 = cam.view_plane_size(std.render.resolution_x * std.render.pixel_aspect_x /
                                 std.render.resolution_y)
    assert (w1, h1) == pytest.approx((w0, h0), rel=1e-5)
    assert cam.shift_x * w1 == pytest.approx(0.05 * w0, rel=1e-5)
    assert cam.dof.use and cam.dof.fstop == pytest.approx(1.8)
    # Blender's import reads no shutter and leaves motion blur off (issue 17)
    assert not std.render.use_motion_blur and cam.shutter == pytest.approx(0.5)
    assert any("shutter" in d and "ignored" in d for d in std.diagnostics)
    tree = std.materials["Textured"].node_tree
    p = tree.node("Principled BSDF")
    tex = tree.node(tree.links_to("Principled BSDF", "Base Color")[0].from_node)
    assert std.images[tex.image].filepath == "/textures/checker.png"
    assert tree.node(tree.links_to(tex.name, "Vector")[0].from_node).settings[
        "uv_map"] == "Detail_uv"
    assert p.input("Roughness").default == pytest.approx(0.25)
    assert p.input("Emission Color").default == pytest.approx((2.0, 1.0, 0.0, 1.0))
    assert std.world.strength == pytest.approx(0.8)
    assert std.world.color == pytest.approx((0.05, 0.06, 0.07))


def test_write_is_atomic(rich, tmp_path):
    path = tmp_path / "scene.usda"
    write_usd(rich, str(path))
    before = path.read_bytes()
    broken = rich_snapshot()
    broken.node_groups["Rough Group"].nodes[1].settings["bad"] = object()
    with pytest.raises(TypeError):
        write_usd(broken, str(path))
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["scene.usda"]
    with pytest.raises(ValueError, match="usd"):
        write_usd(rich, str(tmp_path / "scene.abc"))


def test_rewrite_in_place_reads_new_content(rich, tmp_path):
    path = str(tmp_path / "scene.usda")
    write_usd(rich, path)
    first = read_usd(path)
    changed = rich_snapshot()
    changed.lights[0].energy = 123.0
    stage = Usd.Stage.Open(path)  # keep the old layer registered while rewriting
    write_usd(changed, path)
    assert read_usd(path).light("Key").energy == 123.0
    assert first.light("Key").energy == 100.0
    del stage


def test_fields_added_later_round_trip(tmp_path):
    """New dataclass fields travel without changes to compiler.usd (plain-form based)."""

    @dataclasses.dataclass
    class Extended(sc.SceneSnapshot):
        extra_table: np.ndarray = dataclasses.field(
            default_factory=lambda: np.arange(6, dtype=np.int16).reshape(2, 3))
        extra_note: str = "x"

    s = Extended(extra_note="hello")
    path = str(tmp_path / "x.usda")
    write_usd(s, path)
    stage = Usd.Stage.Open(path)
    import json
    doc = json.loads(stage.GetPrimAtPath("/root").GetAttribute("lightspeed:scene").Get())
    assert doc["data"]["extra_note"] == "hello"
    assert doc["arrays"][doc["data"]["extra_table"]["__array__"]]["dtype"] == "<i2"


# --------------------------------------------------------------------------- property test

finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False, width=64)
positive = st.floats(1e-4, 1e4, allow_nan=False, allow_infinity=False)
unit = st.floats(0.0, 1.0, allow_nan=False)


@st.composite
def lights(draw):
    kind = draw(st.sampled_from(["POINT", "SPOT", "AREA", "SUN"]))
    m = np.eye(4)
    m[:3, :3] = np.array(draw(st.lists(st.floats(-3, 3, allow_nan=False), min_size=9,
                                       max_size=9))).reshape(3, 3)
    m[:3, 3] = draw(st.lists(finite, min_size=3, max_size=3))
    return sc.Light(
        name=draw(st.text(min_size=1, max_size=12)), type=kind, matrix_world=m,
        color=tuple(draw(st.lists(unit, min_size=3, max_size=3))),
        energy=draw(positive), exposure=draw(st.floats(-10, 10)),
        radius=draw(st.one_of(st.just(0.0), positive)),
        spot_size=draw(st.floats(0.01, math.pi)), spot_blend=draw(unit),
        shape=draw(st.sampled_from(sc.AREA_SHAPES)), size=draw(positive),
        size_y=draw(positive), angle=draw(st.floats(0.0, math.pi)),
        normalize=draw(st.booleans()), cast_shadow=draw(st.booleans()),
        diffuse_factor=draw(unit), specular_factor=draw(unit))


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ls=st.lists(lights(), min_size=1, max_size=3), frame=st.integers(-100, 100),
       times=st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=1, max_size=3,
                      unique=True))
def test_random_lights_and_transforms_round_trip(tmp_path, ls, frame, times):
    for i, lt in enumerate(ls):
        lt.name = f"{lt.name}{i}"  # light names are unique in Blender
    inst_t = np.array(sorted(times))
    base = ls[0].matrix_world
    snap = sc.SceneSnapshot(
        render=sc.RenderSettings(frame=frame), lights=ls, meshes={"Tri": _tri_mesh()},
        instances=[sc.Instance(name="I", object_name="I", mesh="Tri", object_id=1,
                               matrix_world=base, motion_times=inst_t,
                               motion_matrices=np.stack([base * (1 + t) for t in inst_t]))])
    path = str(tmp_path / "p.usdc")
    write_usd(snap, path)
    assert differences(snap, read_usd(path)) == []
    std = read_usd(path, standard_only=True)
    for a, b in zip(snap.lights, std.lights):
        assert b.type == a.type
        assert b.energy == pytest.approx(a.energy, rel=1e-6)
        np.testing.assert_allclose(b.matrix_world, a.matrix_world, rtol=0, atol=1e-9)
        if a.type == "SPOT":
            assert b.spot_size == pytest.approx(a.spot_size, rel=1e-5)
            assert b.spot_blend == pytest.approx(a.spot_blend, abs=1e-7)
        if a.type == "AREA":
            assert b.size == pytest.approx(a.size, rel=1e-6)
        if a.type in ("POINT", "SPOT"):
            assert b.radius == pytest.approx(a.radius, rel=1e-6)


# --------------------------------------------------------------------------- other tools


def _foreign_stage(path: str, up: str = "Z", mpu: float = 1.0) -> None:
    """A stage as another tool writes it: standard schemas only, no lightspeed data."""
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, up)
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(1)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    xf = UsdGeom.Xform.Define(stage, "/World/Floor")
    xf.AddTranslateOp().Set(Gf.Vec3d(0, 0, 1))
    mesh = UsdGeom.Mesh.Define(stage, "/World/Floor/Quad")
    mesh.CreatePointsAttr([(0, 0, 0), (2, 0, 0), (2, 1, 0), (0, 1, 0)])
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    st_pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
        "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
    st_pv.Set([(0, 0), (1, 0), (1, 1), (0, 1)])
    col = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
        "displayColor", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.constant)
    col.Set([(0.5, 0.25, 0.125)])
    # A pentagon, left-handed, with indexed UVs: fan triangulation and winding.
    pent = UsdGeom.Mesh.Define(stage, "/World/Pent")
    pent.CreatePointsAttr([(math.cos(a), math.sin(a), 0)
                           for a in np.linspace(0, 2 * math.pi, 5, endpoint=False)])
    pent.CreateFaceVertexCountsAttr([5])
    pent.CreateFaceVertexIndicesAttr([0, 1, 2, 3, 4])
    pent.CreateOrientationAttr(UsdGeom.Tokens.leftHanded)
    uv = UsdGeom.PrimvarsAPI(pent).CreatePrimvar(
        "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
    uv.Set([(0, 0), (1, 1)])
    uv.SetIndices(Vt.IntArray([0, 1, 0, 1, 0]))

    mat = UsdShade.Material.Define(stage, "/World/Looks/Red")
    ps = UsdShade.Shader.Define(stage, "/World/Looks/Red/Surface")
    ps.CreateIdAttr("UsdPreviewSurface")
    ps.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set((0.7, 0.1, 0.05))
    ps.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.35)
    ps.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.6)
    ps.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(1.33)
    ps.CreateInput("opacity", Sdf.ValueTypeNames.Float).Set(0.75)
    ps.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set((0.0, 0.5, 1.0))
    mat.CreateSurfaceOutput().ConnectToSource(ps.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mat)

    tmat = UsdShade.Material.Define(stage, "/World/Looks/Wood")
    tps = UsdShade.Shader.Define(stage, "/World/Looks/Wood/Surface")
    tps.CreateIdAttr("UsdPreviewSurface")
    tex = UsdShade.Shader.Define(stage, "/World/Looks/Wood/Tex")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set("textures/wood.png")
    tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("clamp")
    reader = UsdShade.Shader.Define(stage, "/World/Looks/Wood/Reader")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.Token).Set("uv2")
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(
        reader.ConnectableAPI(), "result")
    tps.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(
        tex.ConnectableAPI(), "rgb")
    tmat.CreateSurfaceOutput().ConnectToSource(tps.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(pent.GetPrim()).Bind(tmat)

    spot = UsdLux.SphereLight.Define(stage, "/World/Spot")
    spot.CreateIntensityAttr(300.0)
    spot.CreateExposureAttr(1.0)
    spot.CreateNormalizeAttr(True)
    spot.CreateRadiusAttr(0.25)
    spot.CreateColorAttr((1.0, 0.9, 0.8))
    spot.AddTranslateOp().Set(Gf.Vec3d(1, 2, 3))
    shaping = UsdLux.ShapingAPI.Apply(spot.GetPrim())
    shaping.CreateShapingConeAngleAttr(40.0)
    shaping.CreateShapingConeSoftnessAttr(0.2)
    UsdLux.ShadowAPI.Apply(spot.GetPrim()).CreateShadowEnableAttr(False)
    raw = UsdLux.SphereLight.Define(stage, "/World/Bulb")  # not normalized: radiance
    raw.CreateIntensityAttr(10.0)
    raw.CreateRadiusAttr(0.5)
    raw.CreateEnableColorTemperatureAttr(True)
    raw.CreateColorTemperatureAttr(3000.0)
    rect = UsdLux.RectLight.Define(stage, "/World/Panel")
    rect.CreateIntensityAttr(20.0)
    rect.CreateWidthAttr(2.0)
    rect.CreateHeightAttr(0.5)
    rect.CreateNormalizeAttr(True)
    rect.CreateEnableColorTemperatureAttr(True)  # at USD's 6500 K white point
    sun = UsdLux.DistantLight.Define(stage, "/World/Sun")
    sun.CreateIntensityAttr(2.5)
    sun.CreateAngleAttr(0.5)
    sun.AddRotateXOp().Set(30.0)
    dome = UsdLux.DomeLight.Define(stage, "/World/Sky")
    dome.CreateColorAttr((0.2, 0.3, 0.4))
    dome.CreateIntensityAttr(2.0)

    cam = UsdGeom.Camera.Define(stage, "/World/Cam")
    cam.AddTranslateOp().Set(Gf.Vec3d(0, -10, 2))
    cam.CreateFocalLengthAttr(0.5)  # tenths of a scene unit: 50 mm at 1 m per unit
    cam.CreateHorizontalApertureAttr(0.36)
    cam.CreateVerticalApertureAttr(0.24)
    cam.CreateClippingRangeAttr((0.5, 500.0))
    cam.CreateFStopAttr(4.0)
    cam.CreateFocusDistanceAttr(6.0)
    UsdGeom.Cube.Define(stage, "/World/Box")  # an unsupported gprim
    stage.GetRootLayer().Save()


def test_foreign_stage_reads_into_blender_conventions(tmp_path):
    path = str(tmp_path / "other.usda")
    _foreign_stage(path)
    s = read_usd(path)
    # issue 17: an implicit Cube is meshed as Blender's importer meshes it
    assert s.meshes[s.instance("Box").mesh].triangle_count == 12
    quad_inst = s.instance("Quad")
    quad = s.meshes[quad_inst.mesh]
    assert quad.triangle_count == 2
    np.testing.assert_array_equal(quad.triangles, [[0, 1, 2], [0, 2, 3]])
    np.testing.assert_allclose(quad.corner_normals, np.broadcast_to([0, 0, 1], (2, 3, 3)))
    np.testing.assert_allclose(quad.uv_maps["st"][1], [[0, 0], [1, 1], [0, 1]])
    assert quad.render_uv == "st"
    np.testing.assert_allclose(quad.color_attributes["displayColor"].data[0, 0],
                               [0.5, 0.25, 0.125, 1.0])
    np.testing.assert_allclose(quad_inst.matrix_world[:3, 3], [0, 0, 1])
    pent = s.meshes[s.instance("Pent").mesh]
    assert pent.triangle_count == 3
    # left-handed: the face's corners reversed (Blender's counter-clockwise front) and
    # fanned from the reversed first corner, as Blender triangulates it (issue 17)
    np.testing.assert_array_equal(pent.triangles, [[4, 3, 2], [4, 2, 1], [4, 1, 0]])
    np.testing.assert_allclose(pent.corner_normals[:, :, 2], -1.0, atol=1e-6)
    np.testing.assert_allclose(pent.uv_maps["st"][0], [[0, 0], [1, 1], [0, 0]])

    red = s.materials[quad_inst.materials[0]]
    p = red.node_tree.node("Principled BSDF")
    assert p.input("Base Color").default == pytest.approx((0.7, 0.1, 0.05, 1.0))
    assert p.input("Roughness").default == pytest.approx(0.35)
    assert p.input("Metallic").default == pytest.approx(0.6)
    assert p.input("IOR").default == pytest.approx(1.33)
    assert p.input("Alpha").default == pytest.approx(0.75)
    assert p.input("Emission Color").default == pytest.approx((0.0, 0.5, 1.0, 1.0))
    assert p.input("Emission Strength").default == 1.0
    assert red.node_tree.links_to("Material Output", "Surface")[0].from_node == "Principled BSDF"
    assert red.diffuse_color == pytest.approx((0.7, 0.1, 0.05, 1.0))
    wood = s.materials[s.instance("Pent").materials[0]].node_tree
    img_link = wood.links_to("Principled BSDF", "Base Color")[0]
    img_node = wood.node(img_link.from_node)
    assert img_node.type == "ShaderNodeTexImage" and img_link.from_socket == "Color"
    assert img_node.settings["extension"] == "EXTEND"
    assert wood.node(wood.links_to(img_node.name, "Vector")[0].from_node).settings[
        "uv_map"] == "uv2"
    image = s.images[img_node.image]
    assert image.filepath == str(tmp_path / "textures" / "wood.png")
    assert image.colorspace == "sRGB"
    assert any("wood.png not found" in d for d in s.diagnostics)

    spot = s.light("Spot")
    assert spot.type == "SPOT"
    assert spot.energy == pytest.approx(300.0 * math.pi)  # normalized: W = pi * intensity
    assert spot.exposure == 1.0
    assert spot.spot_size == pytest.approx(math.radians(80.0))
    assert spot.spot_blend == pytest.approx(0.2)
    assert spot.radius == pytest.approx(0.25)
    assert spot.color == pytest.approx((1.0, 0.9, 0.8))
    assert not spot.cast_shadow
    np.testing.assert_allclose(spot.location, [1, 2, 3])
    bulb = s.light("Bulb")
    assert bulb.type == "POINT"
    # not normalized: radiance over the sphere, power = pi * L * 4 pi r^2
    assert bulb.energy == pytest.approx(math.pi * 10.0 * 4 * math.pi * 0.25)
    assert bulb.use_temperature and bulb.temperature == 3000.0
    # Blender 5.0.1's temperature_color for 3000 K (bpy)
    assert bulb.temperature_color == pytest.approx((1.770841, 0.844285, 0.272223), abs=1e-5)
    panel = s.light("Panel")
    # enableColorTemperature at 6500 K: on, as Blender's importer sets it (issue 17)
    assert panel.use_temperature and panel.temperature == 6500.0
    assert (panel.type, panel.shape, panel.size, panel.size_y) == ("AREA", "RECTANGLE", 2, 0.5)
    assert panel.energy == pytest.approx(20.0 * math.pi) and panel.normalize
    sun = s.light("Sun")
    assert sun.type == "SUN"
    # strength = 4 * intensity, not normalized: Cycles' pi sin^2(angle / 2) (issue 17)
    assert sun.energy == pytest.approx(10.0 * math.pi * math.sin(math.radians(0.5)) ** 2)
    assert sun.angle == pytest.approx(math.radians(1.0))  # and half the angle
    np.testing.assert_allclose(sun.direction, [0, math.sin(math.radians(30)),
                                               -math.cos(math.radians(30))], atol=1e-12)
    assert s.world.strength == pytest.approx(2.0)
    assert s.world.color == pytest.approx((0.2, 0.3, 0.4))

    cam = s.camera
    assert cam.name == "Cam"
    assert cam.lens == pytest.approx(50.0)
    assert (cam.sensor_width, cam.sensor_height) == pytest.approx((36.0, 24.0))
    assert (s.render.resolution_x, s.render.resolution_y) == (1920, 1280)
    assert (cam.clip_start, cam.clip_end) == pytest.approx((0.5, 500.0))
    assert cam.dof.use and cam.dof.fstop == 4.0 and cam.dof.focus_distance == 6.0
    np.testing.assert_allclose(cam.matrix_world[:3, 3], [0, -10, 2])
    assert not s.render.use_motion_blur


def test_y_up_centimetre_stage_converts_to_z_up_metres(tmp_path):
    path = str(tmp_path / "yup.usda")
    _foreign_stage(path, up="Y", mpu=0.01)
    s = read_usd(path)
    inst = s.instance("Quad")
    world = inst.matrix_world @ np.array([2.0, 1.0, 0.0, 1.0])  # local corner (2, 1, 0)
    # USD (x, y, z) in cm with Y up, translated by (0, 0, 1): Blender (x, -z, y) in metres
    np.testing.assert_allclose(world[:3], [0.02, -0.01, 0.01], atol=1e-12)
    spot = s.light("Spot")
    np.testing.assert_allclose(spot.location, [0.01, -0.03, 0.02], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(spot.matrix_world[:3, :3], axis=0), 1.0)
    assert spot.radius == pytest.approx(0.25)  # scene units, as Blender and Cycles (issue 17)
    assert s.light("Panel").size == pytest.approx(0.02)
    # the camera looked down USD's -Z, which is Blender's +Y after the Y-up turn
    np.testing.assert_allclose(-s.camera.matrix_world[:3, 2], [0, 1, 0], atol=1e-12)
    assert s.camera.clip_start == pytest.approx(0.005)
    assert s.camera.lens == pytest.approx(0.5)  # 0.5 tenths of a cm


def test_time_samples_become_motion(tmp_path):
    path = str(tmp_path / "anim.usda")
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, "Z")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetStartTimeCode(10)
    stage.SetEndTimeCode(12)
    xf = UsdGeom.Xform.Define(stage, "/Mover")
    op = xf.AddTranslateOp()
    for t in (9, 10, 11):
        op.Set(Gf.Vec3d(t, 0, 0), t)
    m = UsdGeom.Mesh.Define(stage, "/Mover/Tri")
    m.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0)])
    m.CreateFaceVertexCountsAttr([3])
    m.CreateFaceVertexIndicesAttr([0, 1, 2])
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.CreateShutterOpenAttr(-0.25)
    cam.CreateShutterCloseAttr(0.25)
    stage.GetRootLayer().Save()
    s = read_usd(path)
    # Motion blur stays off as in Blender's import; the samples span Blender's shutter.
    assert s.render.frame == 10 and not s.render.use_motion_blur
    assert s.camera.shutter == 0.5 and s.camera.shutter_position == "CENTER"
    inst = s.instance("Tri")
    np.testing.assert_array_equal(inst.motion_times, [-0.25, 0.0, 0.25])
    np.testing.assert_allclose(inst.motion_matrices[:, 0, 3], [9.75, 10.0, 10.25])
    assert inst.has_motion


# --------------------------------------------------------------------------- bad input


def _bad_stage(path: str, points, counts, indices) -> None:
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, "Z")
    m = UsdGeom.Mesh.Define(stage, "/World/Bad")
    m.CreatePointsAttr(points)
    m.CreateFaceVertexCountsAttr(counts)
    m.CreateFaceVertexIndicesAttr(indices)
    stage.GetRootLayer().Save()


@pytest.mark.parametrize("points, counts, indices, message", [
    ([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [3], [0, 1, 7], "face vertex index 7 out of range"),
    ([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [3], [0, -1, 2], "face vertex index -1 out of range"),
    ([(0, 0, 0), (math.nan, 0, 0), (0, 1, 0)], [3], [0, 1, 2], "NaN or Inf"),
    ([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [4], [0, 1, 2], "add up to 4"),
    ([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [2, 1], [0, 1, 2], "face 0 has 2 vertices"),
])
def test_bad_meshes_raise_naming_the_prim(tmp_path, points, counts, indices, message):
    path = str(tmp_path / "bad.usda")
    _bad_stage(path, points, counts, indices)
    with pytest.raises(SnapshotError, match=re.escape("</World/Bad>") + ".*" + re.escape(
            message)):
        read_usd(path)


def test_bad_primvar_raises_naming_the_prim(tmp_path):
    path = str(tmp_path / "badpv.usda")
    _bad_stage(path, [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [3], [0, 1, 2])
    stage = Usd.Stage.Open(path)
    pv = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/World/Bad")).CreatePrimvar(
        "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
    pv.Set([(0, 0)])
    stage.GetRootLayer().Save()
    del stage
    with pytest.raises(SnapshotError, match=re.escape("</World/Bad>: primvar 'st'")):
        read_usd(path)


def test_unknown_prims_are_skipped_with_a_diagnostic(tmp_path):
    path = str(tmp_path / "odd.usda")
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.BasisCurves.Define(stage, "/World/Hair")
    UsdLux.CylinderLight.Define(stage, "/World/Tube")
    stage.GetRootLayer().Save()
    s = read_usd(path)
    for p, t in (("/World/Hair", "BasisCurves"), ("/World/Tube", "CylinderLight")):
        assert any(f"<{p}>" in d and t in d for d in s.diagnostics), s.diagnostics
    assert s.meshes == {} and s.lights == []


def test_damaged_lightspeed_data_names_the_prim(rich, tmp_path):
    path = str(tmp_path / "scene.usda")
    write_usd(rich, path)
    stage = Usd.Stage.Open(path)
    stage.GetPrimAtPath("/root/Meshes/Quad").GetAttribute("points").Set(
        Vt.Vec3fArray([(0, 0, 0)]))
    stage.GetRootLayer().Save()
    del stage
    with pytest.raises(SnapshotError, match=re.escape("</root/Meshes/Quad>")):
        read_usd(path)


def test_missing_file():
    with pytest.raises(FileNotFoundError):
        read_usd("/nonexistent/scene.usda")


def test_usd_does_not_import_bpy():
    import subprocess
    import sys
    code = ("import sys, lightspeed.compiler.usd; "
            "sys.exit(1 if 'bpy' in sys.modules else 0)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
