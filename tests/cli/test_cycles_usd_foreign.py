"""Stages as other tools write them (usd-core only: UsdPreviewSurface materials, implicit
prims, every UsdLux light type, textured preview surfaces; Y up in centimetres, and Z up
in metres), baked by the CLI and compared with `lightspeed cycles` of Blender's import
(issue 17), at the issue's bar (mean 0.5 %, p99 3 % 8-bit, level 3 against Cycles at 256
spp, 2048 where 256 is not converged: ``STAGE_SPP``; direct light).

Before issue 17 the issue's stage differed by 44 % mean 8-bit (implicit prims skipped,
light units read by the UsdLux spec rather than as Blender's importer builds them), then
by 0.31 % / 3.14 % p99: Blender renders the material-less meshes it makes of implicit
prims with a Principled BSDF at its defaults, not Cycles' grey diffuse (the sphere's
highlight was missing).  At 160x90 (96x54 until 2026-12-21: a micro-polygon covers
several pixels from 160x90 on), default options, every stage meets the bar (2026-12-21,
mean / p99 %: issue and motion 0.11 / 1.18, textures 0.26 / 1.57, scenegraph 0.16 /
1.96, normalmap 0.28 / 1.96, normalmap-grazing 0.39 / 2.35, lights 0.36 / 2.75).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade

from lightspeed.compiler.imageio import read_image, write_image
from lightspeed.compiler.metrics import heatmap, srgb_encode

pytestmark = pytest.mark.blender  # Blender runs in the Cycles child

RES = "160x90"
MEAN_BAR, P99_BAR = 0.5, 3.0


def _material(st: Usd.Stage, path: str, color: tuple[float, float, float],
              roughness: float) -> UsdShade.Material:
    mat = UsdShade.Material.Define(st, path)
    sh = UsdShade.Shader.Define(st, path + "/Surface")
    sh.CreateIdAttr("UsdPreviewSurface")
    sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*color))
    sh.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(roughness)
    sh.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    return mat


#: The two ways other tools write the stage: Y up in centimetres, and Z up in metres
#: (the same content in metres under a root turned +90 degrees about X).
VARIANTS = {"yup-cm": (UsdGeom.Tokens.y, 0.01), "zup-m": (UsdGeom.Tokens.z, 1.0)}


def foreign_stage(path: str, variant: str = "yup-cm") -> None:
    """The issue's stage, through usd-core alone (lengths below are centimetres, Y up)."""
    up, mpu = VARIANTS[variant]
    k = 0.01 / mpu  # scene units per centimetre

    def v(x: float, y: float, z: float) -> Gf.Vec3d:
        return Gf.Vec3d(x * k, y * k, z * k)

    st = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(st, up)
    UsdGeom.SetStageMetersPerUnit(st, mpu)
    world = UsdGeom.Xform.Define(st, "/World")
    if up == UsdGeom.Tokens.z:
        world.AddRotateXOp().Set(90.0)
    st.SetDefaultPrim(world.GetPrim())
    red = _material(st, "/World/Looks/Red", (0.7, 0.15, 0.1), 0.4)
    grey = _material(st, "/World/Looks/Grey", (0.5, 0.5, 0.5), 0.6)
    blue = _material(st, "/World/Looks/Blue", (0.1, 0.25, 0.7), 0.3)
    ball = UsdGeom.Sphere.Define(st, "/World/Ball")
    ball.CreateRadiusAttr(50.0 * k)
    ball.AddTranslateOp().Set(v(-60, 50, 0))
    box = UsdGeom.Cube.Define(st, "/World/Box")
    box.CreateSizeAttr(70.0 * k)
    box.AddTranslateOp().Set(v(70, 35, -20))
    box.AddRotateYOp().Set(30)
    ground = UsdGeom.Mesh.Define(st, "/World/Ground")
    ground.CreatePointsAttr([v(-400, 0, -400), v(400, 0, -400), v(400, 0, 400),
                             v(-400, 0, 400)])
    ground.CreateFaceVertexCountsAttr([4])
    ground.CreateFaceVertexIndicesAttr([0, 3, 2, 1])
    for prim, mat in ((ball, red), (box, blue), (ground, grey)):
        UsdShade.MaterialBindingAPI.Apply(prim.GetPrim()).Bind(mat)
    key = UsdLux.RectLight.Define(st, "/World/Key")
    key.CreateIntensityAttr(15.0)
    key.CreateWidthAttr(150.0 * k)
    key.CreateHeightAttr(100.0 * k)
    key.AddTranslateOp().Set(v(-150, 300, 200))
    key.AddRotateXYZOp().Set(Gf.Vec3d(-50, -30, 0))
    sun = UsdLux.DistantLight.Define(st, "/World/Sun")
    sun.CreateIntensityAttr(1.5)
    sun.CreateAngleAttr(1.0)
    sun.AddRotateXYZOp().Set(Gf.Vec3d(-60, 40, 0))
    cam = UsdGeom.Camera.Define(st, "/World/Cam")
    cam.CreateFocalLengthAttr(3.5 * k)
    cam.CreateHorizontalApertureAttr(3.6 * k)
    cam.CreateVerticalApertureAttr(2.025 * k)
    cam.CreateClippingRangeAttr(Gf.Vec2f(1 * k, 100000 * k))
    cam.AddTranslateOp().Set(v(0, 150, 450))
    cam.AddRotateXOp().Set(-15)
    st.GetRootLayer().Save()


def lights_stage(path: str, variant: str = "yup-cm") -> None:
    """The issue's stage lit instead by every other light type: an unnormalised sphere
    light, a normalised spot, a warm disk light with exposure, and a dome (light
    positions and sizes in centimetres: the Y-up centimetre variant only)."""
    foreign_stage(path, variant)
    st = Usd.Stage.Open(path)
    st.RemovePrim("/World/Key")
    st.RemovePrim("/World/Sun")
    bulb = UsdLux.SphereLight.Define(st, "/World/Bulb")
    bulb.CreateIntensityAttr(500.0)
    bulb.CreateRadiusAttr(0.1)
    bulb.AddTranslateOp().Set(Gf.Vec3d(-150, 120, 80))
    spot = UsdLux.SphereLight.Define(st, "/World/Spot")
    spot.CreateIntensityAttr(60.0)
    spot.CreateRadiusAttr(0.05)
    spot.CreateNormalizeAttr(True)
    spot.AddTranslateOp().Set(Gf.Vec3d(100, 250, 100))
    spot.AddRotateXOp().Set(-70)
    shaping = UsdLux.ShapingAPI.Apply(spot.GetPrim())
    shaping.CreateShapingConeAngleAttr(25.0)
    shaping.CreateShapingConeSoftnessAttr(0.3)
    disk = UsdLux.DiskLight.Define(st, "/World/Disk")
    disk.CreateIntensityAttr(2.0)
    disk.CreateRadiusAttr(40.0)
    disk.CreateExposureAttr(1.0)
    disk.CreateEnableColorTemperatureAttr(True)
    disk.CreateColorTemperatureAttr(4000.0)
    disk.AddTranslateOp().Set(Gf.Vec3d(0, 200, 250))
    disk.AddRotateXOp().Set(-40)
    sky = UsdLux.DomeLight.Define(st, "/World/Sky")
    sky.CreateIntensityAttr(0.2)
    sky.CreateColorAttr(Gf.Vec3f(0.4, 0.6, 1.0))
    st.GetRootLayer().Save()


def _image(path: str, kind: str) -> None:
    """A 16x16 8-bit PNG: a two-colour checker of 4-pixel cells, or a red-to-blue ramp."""
    import OpenImageIO as oiio

    y, x = np.mgrid[0:16, 0:16]
    if kind == "checker":
        on = ((x // 4 + y // 4) % 2 == 0)[..., None]
        img = np.where(on, (0.9, 0.8, 0.3), (0.15, 0.3, 0.6))
    else:
        t = (x / 15.0)[..., None]
        img = (1 - t) * np.array([0.8, 0.1, 0.1]) + t * np.array([0.1, 0.2, 0.9])
    buf = oiio.ImageBuf(np.ascontiguousarray(img, dtype=np.float32))
    buf.set_write_format(oiio.UINT8)
    buf.write(path)


def _textured(st: Usd.Stage, path: str, image: str, wrap: str, space: str,
              transform: tuple | None = None, scale: tuple | None = None,
              bias: tuple | None = None) -> UsdShade.Material:
    """A UsdPreviewSurface whose diffuseColor is a UsdUVTexture of ``image``."""
    mat = UsdShade.Material.Define(st, path)
    surf = UsdShade.Shader.Define(st, path + "/Surface")
    surf.CreateIdAttr("UsdPreviewSurface")
    surf.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.7)
    reader = UsdShade.Shader.Define(st, path + "/St")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.Token).Set("st")
    st_out = reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
    if transform is not None:
        xf = UsdShade.Shader.Define(st, path + "/Place")
        xf.CreateIdAttr("UsdTransform2d")
        xf.CreateInput("in", Sdf.ValueTypeNames.Float2).ConnectToSource(st_out)
        xf.CreateInput("scale", Sdf.ValueTypeNames.Float2).Set(Gf.Vec2f(*transform[0]))
        xf.CreateInput("rotation", Sdf.ValueTypeNames.Float).Set(transform[1])
        xf.CreateInput("translation", Sdf.ValueTypeNames.Float2).Set(Gf.Vec2f(*transform[2]))
        st_out = xf.CreateOutput("result", Sdf.ValueTypeNames.Float2)
    tex = UsdShade.Shader.Define(st, path + "/Tex")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(image)
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st_out)
    tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set(wrap)
    tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set(wrap)
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(space)
    if scale is not None:
        tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*scale))
    if bias is not None:
        tex.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*bias))
    rgb = tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(rgb)
    mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
    return mat


def _quad(st: Usd.Stage, path: str, corners: list, uv: list) -> UsdGeom.Mesh:
    mesh = UsdGeom.Mesh.Define(st, path)
    mesh.CreatePointsAttr([Gf.Vec3f(*c) for c in corners])
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                 UsdGeom.Tokens.faceVarying)
    pv.Set([Gf.Vec2f(*t) for t in uv])
    return mesh


def textured_stage(path: str, variant: str = "zup-m") -> None:
    """Textured preview surfaces, Z up in metres: a ground whose checker is placed by a
    UsdTransform2d (scale, rotation, translation) and tinted by the texture's scale and
    bias (sRGB, repeat), its roughness the red channel of a ramp, and a standing panel
    whose ramp is read raw and mirrored past its 0..1 st; a rect light and a sun."""
    d = os.path.dirname(os.path.abspath(path))
    _image(os.path.join(d, "checker.png"), "checker")
    _image(os.path.join(d, "ramp.png"), "ramp")
    st = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(st, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(st, 1.0)
    world = UsdGeom.Xform.Define(st, "/World")
    st.SetDefaultPrim(world.GetPrim())
    ground = _quad(st, "/World/Ground", [(-4, -4, 0), (4, -4, 0), (4, 4, 0), (-4, 4, 0)],
                   [(0, 0), (1, 0), (1, 1), (0, 1)])
    panel = _quad(st, "/World/Panel", [(-1.2, 0.5, 0.1), (1.2, 0.5, 0.1), (1.2, 0.5, 1.6),
                                       (-1.2, 0.5, 1.6)],
                  [(-0.5, 0), (1.5, 0), (1.5, 1), (-0.5, 1)])
    floor = _textured(st, "/World/Looks/Floor", "checker.png", "repeat", "sRGB",
                      transform=((3.0, 3.0), 20.0, (0.1, 0.3)),
                      scale=(0.8, 0.9, 1.0, 1.0), bias=(0.05, 0.0, 0.02, 0.0))
    # the floor's roughness from the ramp's red channel (a Separate Color in Blender)
    rough = UsdShade.Shader.Define(st, "/World/Looks/Floor/Rough")
    rough.CreateIdAttr("UsdUVTexture")
    rough.CreateInput("file", Sdf.ValueTypeNames.Asset).Set("ramp.png")
    rough.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(
        UsdShade.Shader(st.GetPrimAtPath("/World/Looks/Floor/St")).GetOutput("result"))
    UsdShade.Shader(st.GetPrimAtPath("/World/Looks/Floor/Surface")).GetInput(
        "roughness").ConnectToSource(rough.CreateOutput("r", Sdf.ValueTypeNames.Float))
    ramp = _textured(st, "/World/Looks/Ramp", "ramp.png", "mirror", "raw")
    for prim, mat in ((ground, floor), (panel, ramp)):
        UsdShade.MaterialBindingAPI.Apply(prim.GetPrim()).Bind(mat)
    key = UsdLux.RectLight.Define(st, "/World/Key")
    key.CreateIntensityAttr(8.0)
    key.CreateWidthAttr(2.0)
    key.CreateHeightAttr(1.5)
    key.AddTranslateOp().Set(Gf.Vec3d(-1.0, -2.5, 3.0))
    key.AddRotateXYZOp().Set(Gf.Vec3d(40, 0, -20))
    sun = UsdLux.DistantLight.Define(st, "/World/Sun")
    sun.CreateIntensityAttr(1.0)
    sun.AddRotateXYZOp().Set(Gf.Vec3d(30, 20, 0))
    cam = UsdGeom.Camera.Define(st, "/World/Cam")
    cam.CreateFocalLengthAttr(0.35)
    cam.CreateHorizontalApertureAttr(0.36)
    cam.CreateVerticalApertureAttr(0.2025)
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.01, 1000))
    cam.AddTranslateOp().Set(Gf.Vec3d(0, -5.0, 1.6))
    cam.AddRotateXOp().Set(78)
    st.GetRootLayer().Save()


def normal_image(path: str, size: int = 64, cells: int = 4) -> None:
    """A tangent-space normal map (8-bit PNG, ``n * 0.5 + 0.5``): ``cells`` x ``cells``
    round bumps per tile, the normals of the height field ``h = 0.5 - 0.5 cos(2 pi r)``
    in each cell (x along u, y along v, z out)."""
    import OpenImageIO as oiio

    y, x = (np.mgrid[0:size, 0:size] + 0.5) / size * cells
    fx, fy = x % 1.0 - 0.5, y % 1.0 - 0.5
    r = np.hypot(fx, fy)
    slope = np.where(r < 0.5, 0.35 * np.pi * np.sin(2.0 * np.pi * r), 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        gx, gy = (np.where(r > 0, slope * f / r, 0.0) for f in (fx, fy))
    n = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    # image rows run top to bottom, v bottom to top
    buf = oiio.ImageBuf(np.ascontiguousarray(n[::-1] * 0.5 + 0.5, dtype=np.float32))
    buf.set_write_format(oiio.UINT8)
    buf.write(path)


def _normal_mapped(st: Usd.Stage, path: str, image: str, color: tuple[float, float, float],
                   scale: tuple | None = None, bias: tuple | None = None,
                   tiles: float = 1.0) -> UsdShade.Material:
    """A UsdPreviewSurface whose ``normal`` is a UsdUVTexture of ``image`` (raw), with
    ``tiles`` repeats of it over the st square (a UsdTransform2d)."""
    mat = _material(st, path, color, 0.35)
    surf = UsdShade.Shader(st.GetPrimAtPath(path + "/Surface"))
    reader = UsdShade.Shader.Define(st, path + "/St")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.Token).Set("st")
    st_out = reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
    if tiles != 1.0:
        xf = UsdShade.Shader.Define(st, path + "/Place")
        xf.CreateIdAttr("UsdTransform2d")
        xf.CreateInput("in", Sdf.ValueTypeNames.Float2).ConnectToSource(st_out)
        xf.CreateInput("scale", Sdf.ValueTypeNames.Float2).Set(Gf.Vec2f(tiles, tiles))
        st_out = xf.CreateOutput("result", Sdf.ValueTypeNames.Float2)
    tex = UsdShade.Shader.Define(st, path + "/Bumps")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(image)
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st_out)
    tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("repeat")
    tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("repeat")
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("raw")
    if scale is not None:
        tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*scale))
        tex.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*bias))
    surf.CreateInput("normal", Sdf.ValueTypeNames.Normal3f).ConnectToSource(
        tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3))
    return mat


def normalmap_stage(path: str, variant: str = "zup-m", grazing: bool = False) -> None:
    """Tangent-space normal maps, Z up in metres: a ground quad of round bumps (the
    usual encoding: scale 2 and bias -1 authored), and a turned box with UV seams and
    face normals whose bumps are written with green flipped (scale (2, -2, 2), bias
    (-1, 1, -1): Blender's Multiply Add pair); a rect light raking from the left (about
    70 degrees up) and a sun.  ``grazing=True``: the key 10 degrees up, where Cycles'
    bump-map correction darkens the bumped diffuse (``closures.bump_shadowing``; without
    it Cycles was 10 % darker there, mean 1.44 %, p99 7.8 %)."""
    normal_image(os.path.join(os.path.dirname(os.path.abspath(path)), "bumps.png"))
    st = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(st, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(st, 1.0)
    world = UsdGeom.Xform.Define(st, "/World")
    st.SetDefaultPrim(world.GetPrim())
    ground = _quad(st, "/World/Ground", [(-3, -2, 0), (3, -2, 0), (3, 4, 0), (-3, 4, 0)],
                   [(0, 0), (1, 0), (1, 1), (0, 1)])
    floor = _normal_mapped(st, "/World/Looks/Floor", "bumps.png", (0.6, 0.55, 0.5),
                           scale=(2, 2, 2, 2), bias=(-1, -1, -1, -1), tiles=3.0)
    box = _box_mesh(st, "/World/Box", (1.0, 1.0, 1.0), hard=True)
    box.AddTranslateOp().Set(Gf.Vec3d(0.9, 0.6, 0.5))
    box.AddRotateZOp().Set(35.0)
    UsdGeom.PrimvarsAPI(box).CreatePrimvar(
        "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying).Set(
        [Gf.Vec2f(*t) for i in range(6) for t in
         ((i / 6, 0), ((i + 1) / 6, 0), ((i + 1) / 6, 1), (i / 6, 1))])
    crate = _normal_mapped(st, "/World/Looks/Crate", "bumps.png", (0.2, 0.35, 0.6),
                           scale=(2, -2, 2, 1), bias=(-1, 1, -1, 0))
    for prim, mat in ((ground, floor), (box, crate)):
        UsdShade.MaterialBindingAPI.Apply(prim.GetPrim()).Bind(mat)
    key = UsdLux.RectLight.Define(st, "/World/Key")
    key.CreateIntensityAttr(12.0)
    key.CreateWidthAttr(1.5)
    key.CreateHeightAttr(1.0)
    key.AddTranslateOp().Set(Gf.Vec3d(-3.5, 1.0, 0.8) if grazing else Gf.Vec3d(-1.0, 0.5, 3.0))
    key.AddRotateXYZOp().Set(Gf.Vec3d(0, -75 if grazing else -20, 0))
    sun = UsdLux.DistantLight.Define(st, "/World/Sun")
    sun.CreateIntensityAttr(0.5)
    sun.AddRotateXYZOp().Set(Gf.Vec3d(40, 30, 0))
    cam = UsdGeom.Camera.Define(st, "/World/Cam")
    cam.CreateFocalLengthAttr(0.35)
    cam.CreateHorizontalApertureAttr(0.36)
    cam.CreateVerticalApertureAttr(0.2025)
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.01, 1000))
    cam.AddTranslateOp().Set(Gf.Vec3d(0, -3.5, 2.2))
    cam.AddRotateXOp().Set(62)
    st.GetRootLayer().Save()


def _box_mesh(st: Usd.Stage, path: str, size: tuple[float, float, float],
              hard: bool = False) -> UsdGeom.Mesh:
    """An explicit box mesh centred on its origin: without normals (Blender shades it
    smooth), or ``hard`` with face-varying face normals authored."""
    sx, sy, sz = (0.5 * v for v in size)
    mesh = UsdGeom.Mesh.Define(st, path)
    mesh.CreatePointsAttr([Gf.Vec3f(x, y, z) for z in (-sz, sz) for y in (-sy, sy)
                           for x in (-sx, sx)])
    mesh.CreateFaceVertexCountsAttr([4] * 6)
    mesh.CreateFaceVertexIndicesAttr([0, 2, 3, 1, 4, 5, 7, 6, 0, 1, 5, 4, 2, 6, 7, 3,
                                      0, 4, 6, 2, 1, 3, 7, 5])
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    if hard:
        axes = [(0, 0, -1), (0, 0, 1), (0, -1, 0), (0, 1, 0), (-1, 0, 0), (1, 0, 0)]
        mesh.CreateNormalsAttr([Gf.Vec3f(*n) for n in axes for _ in range(4)])
        mesh.SetNormalsInterpolation(UsdGeom.Tokens.faceVarying)
    return mesh


def scenegraph_stage(path: str, variant: str = "yup-cm") -> None:
    """Material binding purposes and a collection binding, purposes and visibility,
    scenegraph instances and a point instancer, Y up in centimetres: a crate bound
    ``full`` red and ``preview`` green (Blender takes full), a panel bound ``preview``
    only, a block bound through a collection on /World; a proxy, a guide and an
    invisible wall in front of the camera (none of them rendered); two instanceable
    references to one post; a point instancer scattering a sphere and a box with
    orientations and scales, its prototypes under an invisible scope."""
    st = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(st, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(st, 0.01)
    world = UsdGeom.Xform.Define(st, "/World")
    st.SetDefaultPrim(world.GetPrim())
    red = _material(st, "/World/Looks/Red", (0.7, 0.15, 0.1), 0.5)
    green = _material(st, "/World/Looks/Green", (0.15, 0.6, 0.2), 0.5)
    grey = _material(st, "/World/Looks/Grey", (0.5, 0.5, 0.5), 0.6)
    yellow = _material(st, "/World/Looks/Yellow", (0.8, 0.7, 0.1), 0.4)
    ground = UsdGeom.Mesh.Define(st, "/World/Ground")
    ground.CreatePointsAttr([(-400, 0, -400), (400, 0, -400), (400, 0, 400), (-400, 0, 400)])
    ground.CreateFaceVertexCountsAttr([4])
    ground.CreateFaceVertexIndicesAttr([0, 3, 2, 1])
    UsdShade.MaterialBindingAPI.Apply(ground.GetPrim()).Bind(grey)
    crate = _box_mesh(st, "/World/Crate", (60, 60, 60), hard=True)
    crate.AddTranslateOp().Set(Gf.Vec3d(-110, 30, -40))
    crate.AddRotateYOp().Set(25)
    api = UsdShade.MaterialBindingAPI.Apply(crate.GetPrim())
    api.Bind(red, materialPurpose=UsdShade.Tokens.full)
    api.Bind(green, materialPurpose=UsdShade.Tokens.preview)
    panel = _box_mesh(st, "/World/Panel", (80, 50, 5), hard=True)
    panel.AddTranslateOp().Set(Gf.Vec3d(0, 25, -120))
    UsdShade.MaterialBindingAPI.Apply(panel.GetPrim()).Bind(
        green, materialPurpose=UsdShade.Tokens.preview)
    block = _box_mesh(st, "/World/Block", (40, 30, 40), hard=True)
    block.AddTranslateOp().Set(Gf.Vec3d(110, 15, -60))
    targets = Usd.CollectionAPI.Apply(world.GetPrim(), "yellowThings")
    targets.CreateIncludesRel().AddTarget(block.GetPath())
    UsdShade.MaterialBindingAPI.Apply(world.GetPrim()).Bind(targets, yellow, "yellowThings")
    for name, purpose in (("Proxy", UsdGeom.Tokens.proxy), ("Guide", UsdGeom.Tokens.guide),
                          ("Hidden", None)):
        wall = _box_mesh(st, f"/World/{name}", (600, 300, 2))
        wall.AddTranslateOp().Set(Gf.Vec3d(0, 100, 300))
        if purpose:
            wall.CreatePurposeAttr(purpose)
        else:
            wall.CreateVisibilityAttr(UsdGeom.Tokens.invisible)
    st.CreateClassPrim("/Protos")
    UsdGeom.Xform.Define(st, "/Protos/Post")
    pole = _box_mesh(st, "/Protos/Post/Pole", (10, 80, 10), hard=True)
    pole.AddTranslateOp().Set(Gf.Vec3d(0, 40, 0))
    UsdGeom.Sphere.Define(st, "/Protos/Post/Knob").CreateRadiusAttr(12)
    UsdGeom.Xformable(st.GetPrimAtPath("/Protos/Post/Knob")).AddTranslateOp().Set(
        Gf.Vec3d(0, 95, 0))
    for name, x in (("PostA", -40.0), ("PostB", 40.0)):
        p = UsdGeom.Xform.Define(st, f"/World/{name}")
        p.GetPrim().GetReferences().AddInternalReference("/Protos/Post")
        p.GetPrim().SetInstanceable(True)
        p.AddTranslateOp().Set(Gf.Vec3d(x, 0, 60))
    pi = UsdGeom.PointInstancer.Define(st, "/World/Scatter")
    pi.AddTranslateOp().Set(Gf.Vec3d(0, 0, 120))
    # The prototypes under a hidden scope, as Houdini writes them: still instanced.
    UsdGeom.Scope.Define(st, "/World/Scatter/Protos").CreateVisibilityAttr(
        UsdGeom.Tokens.invisible)
    UsdGeom.Sphere.Define(st, "/World/Scatter/Protos/Ball").CreateRadiusAttr(15)
    cube = _box_mesh(st, "/World/Scatter/Protos/Cube", (20, 20, 20), hard=True)
    UsdShade.MaterialBindingAPI.Apply(cube.GetPrim()).Bind(red)
    pi.CreatePrototypesRel().SetTargets([Sdf.Path("/World/Scatter/Protos/Ball"),
                                         Sdf.Path("/World/Scatter/Protos/Cube")])
    pi.CreateProtoIndicesAttr([0, 1, 0, 1, 1])
    pi.CreatePositionsAttr([(-150, 15, 0), (-80, 10, 20), (80, 15, 0), (150, 10, 20),
                            (0, 30, -20)])
    pi.CreateOrientationsAttr([Gf.Quath(1, 0, 0, 0), Gf.Quath(0.9239, 0, 0.3827, 0),
                               Gf.Quath(1, 0, 0, 0), Gf.Quath(0.9659, 0.2588, 0, 0),
                               Gf.Quath(0.7071, 0, 0.7071, 0)])
    pi.CreateScalesAttr([(1, 1, 1), (1, 1, 1), (1.5, 1, 1), (1, 2, 1), (0.8, 0.8, 0.8)])
    key = UsdLux.RectLight.Define(st, "/World/Key")
    key.CreateIntensityAttr(15.0)
    key.CreateWidthAttr(150.0)
    key.CreateHeightAttr(100.0)
    key.AddTranslateOp().Set(Gf.Vec3d(-150, 300, 200))
    key.AddRotateXYZOp().Set(Gf.Vec3d(-50, -30, 0))
    sun = UsdLux.DistantLight.Define(st, "/World/Sun")
    sun.CreateIntensityAttr(1.5)
    sun.AddRotateXYZOp().Set(Gf.Vec3d(-60, 40, 0))
    cam = UsdGeom.Camera.Define(st, "/World/Cam")
    cam.CreateFocalLengthAttr(3.5)
    cam.CreateHorizontalApertureAttr(3.6)
    cam.CreateVerticalApertureAttr(2.025)
    cam.CreateClippingRangeAttr(Gf.Vec2f(1, 100000))
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 180, 480))
    cam.AddRotateXOp().Set(-18)
    st.GetRootLayer().Save()


def motion_stage(path: str, variant: str = "zup-m") -> None:
    """The issue's stage in metres, Z up, with time samples: the sphere and the box move
    (translate samples at time codes 9, 10, 11, the box's rotation too), the stage's
    range starts at 10 and the camera authors a shutter.  Blender's import renders the
    stage's first frame without motion blur (it reads no shutter): so must the reader."""
    foreign_stage(path, variant)
    st = Usd.Stage.Open(path)
    st.SetStartTimeCode(10)
    st.SetEndTimeCode(12)
    ball = UsdGeom.Xformable(st.GetPrimAtPath("/World/Ball"))
    move = ball.GetOrderedXformOps()[0]
    move.GetAttr().Clear()
    for t, x in ((9, -1.2), (10, -0.6), (11, 0.2)):
        move.Set(Gf.Vec3d(x, 0.5, 0.0), t)
    box = UsdGeom.Xformable(st.GetPrimAtPath("/World/Box"))
    turn = box.GetOrderedXformOps()[1]
    turn.GetAttr().Clear()
    for t, a in ((9, 0.0), (10, 30.0), (11, 60.0)):
        turn.Set(a, t)
    cam = UsdGeom.Camera(st.GetPrimAtPath("/World/Cam"))
    cam.CreateShutterOpenAttr(-0.25)
    cam.CreateShutterCloseAttr(0.25)
    st.GetRootLayer().Save()


def grazing_normalmap_stage(path: str, variant: str = "zup-m") -> None:
    """:func:`normalmap_stage` under a key 10 degrees up: Cycles' bump-map correction."""
    normalmap_stage(path, variant, grazing=True)


#: The stages of the set: builder and variant.
STAGES = {"issue-yup-cm": (foreign_stage, "yup-cm"), "issue-zup-m": (foreign_stage, "zup-m"),
          "lights-yup-cm": (lights_stage, "yup-cm"), "textures-zup-m": (textured_stage, "zup-m"),
          "scenegraph-yup-cm": (scenegraph_stage, "yup-cm"),
          "motion-zup-m": (motion_stage, "zup-m"),
          "normalmap-zup-m": (normalmap_stage, "zup-m"),
          "normalmap-grazing-zup-m": (grazing_normalmap_stage, "zup-m")}


def _cli(*args: str) -> dict:
    proc = subprocess.run([sys.executable, "-m", "lightspeed.cli", *args, "--json"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


#: Stages whose figures miss the bar, with the measured figures (strict xfails).  None
#: since 2026-12-21: the lights stage measured 0.52 % / 4.7 % at 160x90 while point and
#: spot lights had one sample over their radius (a 10 cm sphere light's penumbra on the
#: cube was one random sample per shading sample); with 16 (``lights.SOFT_LIGHT_SAMPLES``)
#: it measures 0.36 % / 2.75 %.
KNOWN_MISSES: dict[str, str] = {}

#: Cycles' samples per stage (default :data:`CYCLES_SPP`): where 256 is not converged.
#: The grazing normal-map stage: at 96x54 256 spp against 2048 differ by 0.39 % / 2.75 %
#: (1024: 0.23 % / 1.57 %), so against 256 the stage measured 0.55 % / 3.53 % and against
#: 2048 0.42 % / 1.96-2.35 %; at 160x90 1024 spp are within 0.18 % / 1.18 % of 2048 and
#: the stage measures 0.40 % / 2.35 % against 1024 (0.39 % / 2.35 % against 2048, which
#: takes 81 s of Cycles here, 1024 42 s).  The other stages' 256 spp are within 0.17 % /
#: 1.57 % of 2048 at 96x54 (lights; normalmap 0.15 % / 1.18 %, the issue's 0.05 % /
#: 0.78 %), lights' 0.14 % / 1.18 % at 160x90.
CYCLES_SPP = 256
STAGE_SPP = {"normalmap-grazing-zup-m": 1024}


def _stage_params(with_misses: bool) -> list:
    return [pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=KNOWN_MISSES[n]))
            if with_misses and n in KNOWN_MISSES else n for n in sorted(STAGES)]


@pytest.fixture(scope="module")
def figures(request, tmp_path_factory) -> dict:
    d = tmp_path_factory.mktemp("foreign")
    stage = str(d / "stage.usda")
    build, variant = STAGES[request.param]
    build(stage, variant)
    _cli("bake", stage, "-o", str(d / "cache"), "--res", RES)
    _cli("render", str(d / "cache"), "-o", str(d / "ls.exr"), "--level", "3")
    spp = STAGE_SPP.get(request.param, CYCLES_SPP)
    cycles = _cli("cycles", stage, "-o", str(d / "cy.exr"), "--res", RES, "--spp", str(spp))
    assert cycles["camera"] == "/World/Cam"
    report = _cli("compare", str(d / "ls.exr"), str(d / "cy.exr"))
    ours, theirs = (read_image(str(d / n))[..., :3] for n in ("ls.exr", "cy.exr"))
    report["brightness_ratio"] = float(ours.mean() / theirs.mean())
    report["dir"] = str(d)
    print(f"foreign stage {request.param}, level 3 vs Cycles {spp} spp at {RES}: mean "
          f"{report['mean_8bit_pct']:.3f} %, p99 {report['p99_8bit_pct']:.3f} %, "
          f"brightness ratio {report['brightness_ratio']:.4f}")
    return report


def _write_failure_images(d: str) -> None:
    """New, reference and diff images beside the caches of a stage that failed."""
    ours, theirs = (read_image(os.path.join(d, n)) for n in ("ls.exr", "cy.exr"))
    write_image(os.path.join(d, "lightspeed.png"), srgb_encode(ours))
    write_image(os.path.join(d, "cycles.png"), srgb_encode(theirs))
    write_image(os.path.join(d, "heat.png"), heatmap(ours, theirs, 10.0))


@pytest.mark.parametrize("figures", _stage_params(False), indirect=True)
def test_foreign_stage_light_units_match_cycles(figures) -> None:
    """The light-unit error is gone (before issue 17: 44 % mean on the issue's stage):
    the image's mean brightness within 2 % of Cycles' and the mean 8-bit error within
    twice its bar on every stage."""
    ok = (figures["finite"] and abs(figures["brightness_ratio"] - 1.0) <= 0.02
          and figures["mean_8bit_pct"] <= 2 * MEAN_BAR)
    if not ok:
        _write_failure_images(figures["dir"])
    assert ok, (f"brightness ratio {figures['brightness_ratio']:.4f}, mean "
                f"{figures['mean_8bit_pct']:.3f} %, images in {figures['dir']}")


@pytest.mark.parametrize("figures", _stage_params(True), indirect=True)
def test_foreign_stage_meets_the_cycles_bar(figures) -> None:
    ok = figures["mean_8bit_pct"] <= MEAN_BAR and figures["p99_8bit_pct"] <= P99_BAR
    if not ok:
        _write_failure_images(figures["dir"])
    assert ok, (f"mean {figures['mean_8bit_pct']:.3f} %, p99 {figures['p99_8bit_pct']:.3f} % "
                f"(bar {MEAN_BAR} / {P99_BAR}), images in {figures['dir']}")
