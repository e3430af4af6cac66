"""The command line: every command exists and takes --json."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest

from lightspeed.cli import main as cli


def test_console_script_is_installed() -> None:
    exe = shutil.which("lightspeed") or str(__import__("pathlib").Path(sys.executable).parent
                                            / "lightspeed")
    proc = subprocess.run([exe, "--help"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0
    for name in ("demo", "bake", "render", "reference", "cycles", "compare", "bench",
                 "serve", "info", "export"):
        assert name in proc.stdout


def test_export_of_a_missing_file_is_a_clear_error(tmp_path, capsys) -> None:
    code = cli.main(["export", str(tmp_path / "nope.blend"), "-o", str(tmp_path / "x.usda"),
                     "--json"])
    assert code == 1
    err = json.loads(capsys.readouterr().out)["error"]
    assert "nope.blend" in err


def test_compare_reports_metrics_and_writes_heatmap(tmp_path, capsys) -> None:
    import numpy as np

    from lightspeed.compiler.imageio import read_image, write_image

    ref = np.full((8, 12, 3), 0.5, np.float32)
    img = ref.copy()
    img[2, 3] = [0.6, 0.5, 0.5]
    write_image(str(tmp_path / "a.exr"), img)
    write_image(str(tmp_path / "b.exr"), ref)
    heat = tmp_path / "heat.png"
    assert cli.main(["compare", str(tmp_path / "a.exr"), str(tmp_path / "b.exr"),
                     "--heatmap", str(heat), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert abs(out["max_abs"] - 0.1) < 1e-6
    assert abs(out["rmse"] - 0.1 / np.sqrt(8 * 12 * 3)) < 1e-6
    assert out["p99_8bit_pct"] >= 0 and out["mean_8bit_pct"] > 0
    hm = read_image(str(heat))
    assert hm.shape == (8, 12, 3) and hm[2, 3].max() > 0 and hm[0, 0].max() == 0


def test_compare_size_mismatch_is_a_clear_error(tmp_path, capsys) -> None:
    import numpy as np

    from lightspeed.compiler.imageio import write_image

    write_image(str(tmp_path / "a.exr"), np.zeros((4, 4, 3), np.float32))
    write_image(str(tmp_path / "b.exr"), np.zeros((4, 5, 3), np.float32))
    assert cli.main(["compare", str(tmp_path / "a.exr"), str(tmp_path / "b.exr")]) == 1
    assert "differ in size" in capsys.readouterr().err
