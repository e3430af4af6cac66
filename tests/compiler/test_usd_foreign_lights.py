"""UsdLux lights of stages from other tools read by read_usd as Blender's own USD import
builds them (issue 17): for every light type and the attributes that change the light
(intensity, exposure, normalize, colour, colour temperature, size, treatAsPoint, shaping
cone, distant angle, dome), the snapshot light renders as the Blender light does in
Cycles.  Compared in Cycles' terms: world-space sizes (Cycles scales an area light by its
object's transform, never a point light's radius) and the power a point light without
normalize emits."""

from __future__ import annotations

import math

import bpy
import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, UsdLux

from lightspeed.compiler.usd import read_usd

REL = 1e-4


def _stage(path: str, mpu: float, up: str) -> None:
    """Every light type and attribute variant, one metre apart along X."""
    st = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(st, up)
    UsdGeom.SetStageMetersPerUnit(st, mpu)
    k = 1.0 / mpu  # one metre in stage units
    n = [0]

    def place(light, intensity: float = 10.0):
        light.CreateIntensityAttr(intensity + n[0])
        light.AddTranslateOp().Set(Gf.Vec3d(n[0] * k, 0.3 * k, 0.0))
        light.AddRotateXYZOp().Set(Gf.Vec3d(10.0 * n[0], -20.0, 5.0))
        n[0] += 1
        return light

    r = place(UsdLux.RectLight.Define(st, "/Rect"))
    r.CreateWidthAttr(2 * k)
    r.CreateHeightAttr(0.5 * k)
    r = place(UsdLux.RectLight.Define(st, "/RectNormalized"))
    r.CreateWidthAttr(2 * k)
    r.CreateHeightAttr(0.5 * k)
    r.CreateNormalizeAttr(True)
    r.CreateExposureAttr(1.5)
    r = place(UsdLux.RectLight.Define(st, "/RectWarm"))
    r.CreateEnableColorTemperatureAttr(True)
    r.CreateColorTemperatureAttr(3000.0)
    r.CreateColorAttr(Gf.Vec3f(0.5, 0.8, 1.0))
    place(UsdLux.RectLight.Define(st, "/RectDefault"))
    r = place(UsdLux.RectLight.Define(st, "/RectWhite6500"))
    r.CreateEnableColorTemperatureAttr(True)
    r = place(UsdLux.RectLight.Define(st, "/RectTempOff"))
    r.CreateColorTemperatureAttr(3000.0)
    d = place(UsdLux.DiskLight.Define(st, "/Disk"))
    d.CreateRadiusAttr(0.3 * k)
    d = place(UsdLux.DiskLight.Define(st, "/DiskNormalized"))
    d.CreateRadiusAttr(0.3 * k)
    d.CreateNormalizeAttr(True)
    place(UsdLux.DiskLight.Define(st, "/DiskDefault"))
    s = place(UsdLux.SphereLight.Define(st, "/Sphere"))
    s.CreateRadiusAttr(0.2 * k)
    s = place(UsdLux.SphereLight.Define(st, "/SphereNormalized"))
    s.CreateRadiusAttr(0.2 * k)
    s.CreateNormalizeAttr(True)
    s.CreateColorAttr(Gf.Vec3f(1.0, 0.5, 0.25))
    s = place(UsdLux.SphereLight.Define(st, "/SpherePoint"))
    s.CreateRadiusAttr(0.2 * k)
    s.CreateTreatAsPointAttr(True)
    s = place(UsdLux.SphereLight.Define(st, "/SpherePointNormalized"))
    s.CreateTreatAsPointAttr(True)
    s.CreateNormalizeAttr(True)
    place(UsdLux.SphereLight.Define(st, "/SphereDefault"))
    s = place(UsdLux.SphereLight.Define(st, "/Spot"))
    s.CreateRadiusAttr(0.1 * k)
    sh = UsdLux.ShapingAPI.Apply(s.GetPrim())
    sh.CreateShapingConeAngleAttr(30.0)
    sh.CreateShapingConeSoftnessAttr(0.2)
    s = place(UsdLux.SphereLight.Define(st, "/SpotWide"))
    s.CreateRadiusAttr(0.1 * k)
    UsdLux.ShapingAPI.Apply(s.GetPrim()).CreateShapingConeAngleAttr(120.0)
    s = place(UsdLux.SphereLight.Define(st, "/ShapedNoCone"))
    UsdLux.ShapingAPI.Apply(s.GetPrim())
    s = place(UsdLux.DistantLight.Define(st, "/Sun"))
    s.CreateAngleAttr(3.0)
    s.CreateExposureAttr(-1.0)
    place(UsdLux.DistantLight.Define(st, "/SunDefault"))
    s = place(UsdLux.DistantLight.Define(st, "/SunNormalized"))
    s.CreateNormalizeAttr(True)
    s = place(UsdLux.DistantLight.Define(st, "/SunSharp"))
    s.CreateAngleAttr(0.0)
    dome = UsdLux.DomeLight.Define(st, "/Dome")
    dome.CreateIntensityAttr(0.7)
    dome.CreateExposureAttr(0.5)
    dome.CreateColorAttr(Gf.Vec3f(0.2, 0.3, 0.4))
    st.GetRootLayer().Save()


def _cycles_power(data) -> float:
    """What Cycles emits for a Blender light, in the snapshot's (normalised) units."""
    e = float(data.energy) * 2.0 ** float(data.exposure)
    if data.type in ("POINT", "SPOT") and not data.normalize:
        r = float(data.shadow_soft_size)
        e *= 4.0 * math.pi * r * r if r > 0 else 4.0  # measured with Cycles 5.0.1
    if data.type == "SUN" and not data.normalize and data.angle > 0:
        e *= math.pi * math.sin(0.5 * float(data.angle)) ** 2  # measured with Cycles 5.0.1
    return e


def _color(data) -> np.ndarray:
    c = np.array(data.color, np.float64)
    if data.use_temperature:
        c = c * np.array(data.temperature_color, np.float64)
    return c


def _ours_color(lt) -> np.ndarray:
    c = np.array(lt.color, np.float64)
    if lt.use_temperature:
        c = c * np.array(lt.temperature_color, np.float64)
    return c


@pytest.fixture(scope="module", params=[(1.0, "Z"), (0.01, "Y")], ids=["m-Zup", "cm-Yup"])
def both(request, tmp_path_factory):
    mpu, up = request.param
    path = str(tmp_path_factory.mktemp("lights") / "lights.usda")
    _stage(path, mpu, up)
    snap = read_usd(path)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.context.scene.world = bpy.data.worlds.new("World")  # the importer fills it in
    assert bpy.ops.wm.usd_import(filepath=path) == {"FINISHED"}
    lights = {o.name: o for o in bpy.data.objects if o.type == "LIGHT"}
    return snap, lights, bpy.context.scene.world


NAMES = ["Rect", "RectNormalized", "RectWarm", "RectDefault", "RectWhite6500", "RectTempOff",
         "Disk", "DiskNormalized", "DiskDefault", "Sphere", "SphereNormalized", "SpherePoint",
         "SpherePointNormalized", "SphereDefault", "Spot", "SpotWide", "ShapedNoCone", "Sun",
         "SunDefault", "SunNormalized", "SunSharp"]


@pytest.mark.parametrize("name", NAMES)
def test_light_matches_blender_import(both, name):
    snap, lights, _ = both
    obj = lights[name]
    data = obj.data
    lt = snap.light(name)
    assert lt.type == data.type
    ours_power = float(lt.energy) * 2.0 ** float(lt.exposure)
    assert ours_power == pytest.approx(_cycles_power(data), rel=REL)
    assert np.allclose(_ours_color(lt), _color(data), rtol=REL, atol=1e-6)
    assert lt.use_temperature == data.use_temperature
    if data.use_temperature:
        assert lt.temperature == pytest.approx(data.temperature, rel=REL)
    mw = np.array(obj.matrix_world, np.float64)
    ours = np.asarray(lt.matrix_world, np.float64)
    assert np.allclose(ours[:3, 3], mw[:3, 3], atol=1e-5)
    if data.type != "POINT":
        assert np.allclose(lt.direction, -mw[:3, 2] / np.linalg.norm(mw[:3, 2]), atol=1e-5)
    if data.type == "AREA":
        # Cycles sizes an area light by its object's transform: compare world sizes.
        su, sv = np.linalg.norm(mw[:3, 0]), np.linalg.norm(mw[:3, 1])
        ou, ov = np.linalg.norm(ours[:3, 0]), np.linalg.norm(ours[:3, 1])
        square = data.shape in ("SQUARE", "DISK")
        our_square = lt.shape in ("SQUARE", "DISK")
        assert lt.size * ou == pytest.approx(data.size * su, rel=REL)
        assert (lt.size if our_square else lt.size_y) * ov == pytest.approx(
            (data.size if square else data.size_y) * sv, rel=REL)
        assert (lt.shape in ("DISK", "ELLIPSE")) == (data.shape in ("DISK", "ELLIPSE"))
        assert lt.normalize == data.normalize
    if data.type in ("POINT", "SPOT"):
        # Cycles applies no object scale to a point light's radius.
        assert lt.radius == pytest.approx(data.shadow_soft_size, rel=REL)
        assert lt.use_soft_falloff == data.use_soft_falloff
    if data.type == "SPOT":
        assert lt.spot_size == pytest.approx(data.spot_size, rel=REL)
        assert lt.spot_blend == pytest.approx(data.spot_blend, rel=REL, abs=1e-7)
    if data.type == "SUN":
        assert lt.angle == pytest.approx(data.angle, rel=REL)


def test_dome_matches_blender_world(both):
    snap, _, world = both
    bg = next(n for n in world.node_tree.nodes if n.bl_idname == "ShaderNodeBackground")
    assert snap.world is not None
    assert snap.world.strength == pytest.approx(bg.inputs["Strength"].default_value, rel=REL)
    assert np.allclose(snap.world.color, tuple(bg.inputs["Color"].default_value)[:3], rtol=REL)
    assert any("exposure ignored" in d for d in snap.diagnostics)
