"""`lightspeed cycles`: a matched Cycles render of a test scene, written as linear EXR."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

import blender_scenes
from lightspeed.compiler.imageio import read_image


def test_cycles_command_renders_a_scene(tmp_path) -> None:
    blend = tmp_path / "basic.blend"
    proc = subprocess.run([sys.executable, "-c",
                           f"import blender_scenes; blender_scenes.save('basic', {str(blend)!r})"],
                          capture_output=True, text=True, timeout=120,
                          cwd=str(blender_scenes.__path__[0] + "/.."))
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "c.exr"
    proc = subprocess.run([sys.executable, "-m", "lightspeed.cli", "cycles", str(blend),
                           "-o", str(out), "--spp", "4", "--res", "48x27", "--json"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["resolution"] == [48, 27] and report["spp"] == 4
    img = read_image(str(out))
    assert img.shape == (27, 48, 4)
    assert np.all(np.isfinite(img)) and img[..., :3].mean() > 0.01
