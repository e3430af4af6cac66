"""`lightspeed cycles` on USD stages written by usd-core alone (issue 17): the stage's
camera becomes the scene camera after Blender's import; a stage without one is refused."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, UsdLux

from lightspeed.compiler.imageio import read_image

pytestmark = pytest.mark.blender  # Blender runs in the Cycles child


def _stage(path: str, cameras: int = 1) -> None:
    """A Y-up centimetre stage: a sphere on a plane, a rect light, ``cameras`` cameras
    (the first looks at the sphere, a second looks away from everything)."""
    st = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(st, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(st, 0.01)
    root = UsdGeom.Xform.Define(st, "/World")
    st.SetDefaultPrim(root.GetPrim())
    UsdGeom.Sphere.Define(st, "/World/Ball").CreateRadiusAttr(50.0)
    UsdGeom.Plane.Define(st, "/World/Floor").CreateAxisAttr(UsdGeom.Tokens.y)
    light = UsdLux.RectLight.Define(st, "/World/Key")
    light.CreateIntensityAttr(20.0)
    light.CreateWidthAttr(200.0)
    light.CreateHeightAttr(200.0)
    light.AddTranslateOp().Set(Gf.Vec3d(0.0, 300.0, 300.0))
    light.AddRotateXOp().Set(-45.0)
    for i in range(cameras):
        cam = UsdGeom.Camera.Define(st, f"/World/Cam{i}")
        cam.CreateFocalLengthAttr(3.5)
        cam.CreateHorizontalApertureAttr(3.6)
        cam.CreateVerticalApertureAttr(2.025)
        cam.AddTranslateOp().Set(Gf.Vec3d(0.0, 50.0, 500.0) if i == 0 else
                                 Gf.Vec3d(0.0, 5000.0, 0.0))
        if i:
            cam.AddRotateXOp().Set(90.0)  # looks up, at nothing
    st.GetRootLayer().Save()


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=300)


def test_cycles_renders_a_usd_stage_through_its_camera(tmp_path) -> None:
    stage = tmp_path / "stage.usda"
    _stage(str(stage), cameras=2)
    out = tmp_path / "c.exr"
    proc = _run("-m", "lightspeed.cli", "cycles", str(stage), "-o", str(out), "--spp", "4",
                "--res", "64x36", "--json")
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["camera"] == "/World/Cam0" and report["resolution"] == [64, 36]
    img = read_image(str(out))
    assert img.shape == (36, 64, 4) and np.all(np.isfinite(img))
    assert img[..., :3].mean() > 0.01  # the lit sphere and floor are in view


def test_camera_option_picks_another_camera(tmp_path) -> None:
    stage = tmp_path / "stage.usda"
    _stage(str(stage), cameras=2)
    out = tmp_path / "c.exr"
    proc = _run("-m", "lightspeed.addon.engine.cycles_batch", str(stage), str(out),
                "--spp", "2", "--res", "32x18", "--camera", "/World/Cam1")
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["camera"] == "/World/Cam1"
    assert read_image(str(out))[..., :3].max() == 0.0  # it looks at nothing
    proc = _run("-m", "lightspeed.addon.engine.cycles_batch", str(stage), str(out),
                "--camera", "/World/Ball")
    assert proc.returncode == 5
    assert "/World/Ball is not a camera" in proc.stderr and "/World/Cam0" in proc.stderr


def test_stage_without_a_camera_is_refused(tmp_path) -> None:
    stage = tmp_path / "nocam.usda"
    _stage(str(stage), cameras=0)
    proc = _run("-m", "lightspeed.cli", "cycles", str(stage), "-o", str(tmp_path / "c.exr"),
                "--spp", "2", "--res", "32x18")
    assert proc.returncode == 1
    assert str(stage) in proc.stderr and "no camera" in proc.stderr
    assert "add a UsdGeom.Camera" in proc.stderr
    assert not (tmp_path / "c.exr").exists()


def test_bake_takes_the_same_camera_option(tmp_path) -> None:
    """``lightspeed bake --camera PRIM`` bakes the stage through the camera that
    ``lightspeed cycles --camera PRIM`` renders (one option, one choice of camera); a
    prim that is not a camera is refused by name and no cache is written."""
    from lightspeed.compiler.usd.foreign import stage_camera

    stage = tmp_path / "stage.usda"
    _stage(str(stage), cameras=1)
    st = Usd.Stage.Open(str(stage))
    side = UsdGeom.Camera.Define(st, "/World/Side")
    side.CreateFocalLengthAttr(3.5)
    side.CreateHorizontalApertureAttr(3.6)
    side.CreateVerticalApertureAttr(2.025)
    side.AddTranslateOp().Set(Gf.Vec3d(500.0, 60.0, 0.0))
    side.AddRotateYOp().Set(90.0)  # looks along -X, at the sphere
    st.GetRootLayer().Save()
    cache = tmp_path / "cache"
    proc = _run("-m", "lightspeed.cli", "bake", str(stage), "-o", str(cache), "--res", "32x18",
                "--camera", "/World/Side", "--json")
    assert proc.returncode == 0, proc.stderr
    manifest = json.loads((cache / "manifest.json").read_text())
    want = stage_camera(str(stage), "/World/Side").matrix_world
    assert np.allclose(np.array(manifest["camera"]["matrix_world"]), want, atol=1e-6)
    assert not np.allclose(stage_camera(str(stage)).matrix_world, want, atol=1e-3)
    bad = tmp_path / "bad"
    proc = _run("-m", "lightspeed.cli", "bake", str(stage), "-o", str(bad), "--res", "32x18",
                "--camera", "/World/Ball")
    assert proc.returncode == 1
    assert "/World/Ball is not a camera" in proc.stderr and "/World/Side" in proc.stderr
    assert not bad.exists()


def test_bake_refuses_a_stage_without_a_camera(tmp_path) -> None:
    stage = tmp_path / "nocam.usda"
    _stage(str(stage), cameras=0)
    cache = tmp_path / "cache"
    proc = _run("-m", "lightspeed.cli", "bake", str(stage), "-o", str(cache), "--res", "32x18")
    assert proc.returncode == 1
    assert str(stage) in proc.stderr and "no camera" in proc.stderr
    assert "add a UsdGeom.Camera" in proc.stderr
    assert not cache.exists()
