"""`lightspeed export` and `lightspeed demo` on files they have never seen."""

from __future__ import annotations

import json
import subprocess
import sys

import bpy
import pytest
from lightspeed.compiler.scene import SceneSnapshot
from lightspeed.compiler.usd import read_usd


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "lightspeed.cli", *args],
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


# The demo end to end at a small size (the defaults take about a minute on 2 cores).
DEMO_FLAGS = ("--res", "160x90", "--spp", "1", "--frames", "4")


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "demo"
    proc = _run("demo", "-o", str(out), *DEMO_FLAGS, "--json")
    assert proc.returncode == 0, proc.stderr
    return out, json.loads(proc.stdout)


def test_demo_writes_usd_snapshot_and_summary(demo_run) -> None:
    out, _ = demo_run
    summary = json.loads((out / "summary.json").read_text())
    assert summary["summary"]["lights"] == 3
    snap = read_usd(str(out / "demo.usda"))
    assert sorted(lt.name for lt in snap.lights) == ["Fill", "Key", "Rim"]


def test_demo_writes_frames_latency_and_error(demo_run) -> None:
    from lightspeed.compiler.imageio import read_image

    out, printed = demo_run
    summary = json.loads((out / "summary.json").read_text())
    assert printed["latency"] == summary["latency"]
    frames = summary["frames"]
    assert len(frames) == 4
    # The sequence: the key light orbits (shadows traced again), the rim ramps (shading
    # only), a light is added and removed.
    assert frames[0]["edit"].startswith("Key orbit") and frames[0]["shadows_traced"] == 1
    assert frames[1]["edit"].startswith("Rim energy") and frames[1]["shadows_traced"] == 0
    assert "add" in frames[2]["edit"] and "remove" in frames[3]["edit"]
    for fr in frames:
        img = read_image(fr["png"])
        assert img.shape[:2] == (90, 160)
        for lv in ("level0", "level3"):
            assert 0 < fr[lv]["wall_s"] < 60 and fr[lv]["total_s"] <= fr[lv]["wall_s"]
    assert sorted(p.name for p in (out / "frames").glob("frame_*.png")) == [
        f"frame_{k:03d}.png" for k in range(4)]
    lat = summary["latency"]
    for key in ("level0", "level3"):
        assert lat[key]["frames"] == 4
        assert 0 < lat[key]["median_ms"] <= lat[key]["max_ms"]
    assert lat["level0_shading_only"]["frames"] == 2
    assert summary["bake"]["bake_s"] > 0 and summary["bake"]["resolution"] == [160, 90]
    # The last frame's final level against the reference with the same edits.
    err = summary["error"]
    assert err["finite"] and err["within_bar"] and err["max_rel"] <= 1e-4
    assert (out / "final.exr").exists() and (out / "reference.exr").exists()
