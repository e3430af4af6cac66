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


@pytest.mark.parametrize("argv,message", [
    (["--spp", "-3"], "argument --spp: -3 is outside 1..4096"),
    (["--shading-rate", "-1"], "argument --shading-rate: -1 is outside [0, 64]"),
    (["--res", "100000x100000"], "argument --res: 100000 is outside 1..65536"),
    (["--res", "64"], "argument --res: expected WxH"),
    (["--ifb-min-weight", "0.5"], "argument --ifb-min-weight: 0.5 is outside [0, 0.1]"),
    (["--dynamic", "Roughness"], "argument --dynamic: 'Roughness' is not"),
])
def test_bake_flags_out_of_range_exit_2_naming_the_option(tmp_path, capsys, argv,
                                                          message) -> None:
    """Refused before anything is loaded or baked: exit 2, the option and its range."""
    scene = str(tmp_path / "missing.lssnap")  # never read: the flags fail first
    for command in ("bake", "reference"):
        with pytest.raises(SystemExit) as exit_:
            cli.main([command, scene, "-o", str(tmp_path / "out"), *argv])
        assert exit_.value.code == 2
        err = capsys.readouterr().err
        assert f"lightspeed {command}: error: {message}" in err, err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("command", ["demo", "bench"])
def test_demo_and_bench_take_the_same_bake_flags(tmp_path, capsys, command) -> None:
    """Their own presets, the schema's flags and ranges: the same message and exit 2."""
    argv = [command, "-o", str(tmp_path / "out")] + (["demo"] if command == "bench" else [])
    for flag, value, message in (("--spp", "-3", "-3 is outside 1..4096"),
                                 ("--shading-rate", "-1", "-1 is outside [0, 64]")):
        with pytest.raises(SystemExit) as exit_:
            cli.main([*argv, flag, value])
        assert exit_.value.code == 2
        assert f"argument {flag}: {message}" in capsys.readouterr().err
    demo = cli.build_parser().parse_args(["demo"])
    assert (demo.spp, demo.res, demo.shading_rate) == (4, (480, 270), 1.0)


def test_a_resolution_beyond_the_gl_device_is_exit_1_not_a_traceback(tmp_path, capsys,
                                                                      gl_ctx) -> None:
    from lightspeed.compiler.bake.raster import target_size_limits

    from tests.support.synthetic import scene

    (max_w, name), _ = target_size_limits(gl_ctx)
    snap = tmp_path / "s.lssnap"
    scene().save(snap)
    if max_w + 1 <= 65536:
        argv = ["--res", f"{max_w + 1}x8"]
        code = cli.main(["bake", str(snap), "-o", str(tmp_path / "c"), *argv])
        err = capsys.readouterr().err
        assert code == 1 and "Traceback" not in err, err
        assert (f"error: resolution {max_w + 1}x8 " in err and
                f"exceeds this GL device's limit of {max_w} pixels per side ({name})" in err)
    else:  # the device holds the schema's largest image: the schema's range refuses more
        with pytest.raises(SystemExit) as exit_:
            cli.main(["bake", str(snap), "-o", str(tmp_path / "c"), "--res", "65537x8"])
        assert exit_.value.code == 2
    assert not (tmp_path / "c").exists()


@pytest.mark.parametrize("command", ["render", "bench", "demo"])
def test_relighting_commands_take_shadow_device(command, capsys) -> None:
    """``--shadow-device auto|cpu|gpu`` on every relighting command, default auto."""
    argv = {"render": ["render", "cache", "-o", "x.exr"], "bench": ["bench", "demo"],
            "demo": ["demo"]}[command]
    parser = cli.build_parser()
    assert parser.parse_args(argv).shadow_device == "auto"
    for device in ("cpu", "gpu"):
        assert parser.parse_args([*argv, "--shadow-device", device]).shadow_device == device
    with pytest.raises(SystemExit) as exit_:
        parser.parse_args([*argv, "--shadow-device", "embree"])
    assert exit_.value.code == 2
    assert "argument --shadow-device: invalid choice" in capsys.readouterr().err


def test_render_reports_its_shadow_device(tmp_path, capsys, gl_ctx) -> None:
    from lightspeed.compiler.bake.baker import BakeOptions, bake
    from lightspeed.compiler.bake.cache_io import write_bake

    from tests.support.synthetic import scene

    cache, out = str(tmp_path / "c"), str(tmp_path / "r.exr")
    write_bake(bake(scene(), BakeOptions(spp=1), ctx=gl_ctx), cache)
    assert cli.main(["render", cache, "-o", out, "--backend", "numpy", "--level", "0",
                     "--shadow-device", "cpu", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["shadow_device"] == "cpu" and "shadow rays on the CPU" in rep["backend_note"]
    assert cli.main(["render", cache, "-o", out, "--backend", "numpy", "--level", "0"]) == 0
    assert "shadow rays on the CPU" in capsys.readouterr().out
    code = cli.main(["render", cache, "-o", out, "--backend", "numpy",
                     "--shadow-device", "gpu", "--json"])
    assert code == 1 and "needs the GL backend" in json.loads(capsys.readouterr().out)["error"]
