"""`lightspeed export` and `lightspeed demo` on files they have never seen."""

from __future__ import annotations

import json
import subprocess
import sys

import bpy
from lightspeed.compiler.scene import SceneSnapshot
from lightspeed.compiler.usd_io import read_usd


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "lightspeed.compiler.cli", *args],
                          capture_output=True, text=True, timeout=300)


def test_export_blenders_default_startup_scene(tmp_path) -> None:
    # Blender's own factory startup file: a cube, a light and a camera.
    bpy.ops.wm.read_factory_settings(use_empty=False)
    blend = tmp_path / "startup.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    cube = bpy.data.objects["Cube"]
    light = bpy.data.objects["Light"]
    for ext in ("usda", "usdc", "lssnap"):
        out = tmp_path / f"startup.{ext}"
        proc = _run("export", str(blend), "-o", str(out), "--json")
        assert proc.returncode == 0, proc.stderr
        report = json.loads(proc.stdout)
        assert report["summary"]["triangles"] == 12
        snap = SceneSnapshot.load(out) if ext == "lssnap" else read_usd(str(out))
        assert [i.object_name for i in snap.instances] == ["Cube"]
        inst = snap.instances[0]
        assert abs(inst.matrix_world - [list(r) for r in cube.matrix_world]).max() < 1e-6
        lt = snap.light("Light")
        assert lt.type == light.data.type and abs(lt.energy - light.data.energy) < 1e-4


def test_export_of_a_corrupt_blend_is_one_clear_line(tmp_path) -> None:
    bad = tmp_path / "broken.blend"
    bad.write_bytes(b"BLENDER-v500" + bytes(range(256)) * 8)
    proc = _run("export", str(bad), "-o", str(tmp_path / "x.usda"))
    assert proc.returncode == 1
    assert "broken.blend" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "x.usda").exists()


def test_demo_writes_usd_snapshot_and_summary(tmp_path) -> None:
    proc = _run("demo", "-o", str(tmp_path / "demo"), "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "demo" / "summary.json").read_text())
    assert summary["summary"]["lights"] == 3
    snap = read_usd(str(tmp_path / "demo" / "demo.usda"))
    assert sorted(lt.name for lt in snap.lights) == ["Fill", "Key", "Rim"]
