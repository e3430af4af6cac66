"""``lightspeed bench``: a tiny real run (bpy scene, Cycles plain and denoised, bake, GL
session) and its equal-error arithmetic."""

from __future__ import annotations

import functools
import json
import math
import subprocess
import sys

import numpy as np
import OpenImageIO as oiio
import pytest

from lightspeed.cli import common, main as cli
from lightspeed.cli.bench import (EDIT_KINDS, cycles_time_at, kind_edit, markdown,
                                  pareto_front, parse_edit_kinds, ratio_at)
from lightspeed.compiler.cycles import render_cycles
from lightspeed.compiler.imageio import read_image
from lightspeed.compiler.metrics import compare_images

from tests.compiler.test_translucency import few_points  # noqa: F401

#: What ``render_cycles(..., denoise=True)`` reports it set (the viewport's denoiser).
DENOISER = {"denoiser": "OPENIMAGEDENOISE", "denoising_input_passes": "RGB_ALBEDO_NORMAL",
            "denoising_prefilter": "FAST", "denoising_quality": "BALANCED",
            "denoising_use_gpu": False}


@functools.cache
def oidn_in_build() -> bool:
    """Whether this bpy build's Cycles has OpenImageDenoise (asked in a child process)."""
    proc = subprocess.run([sys.executable, "-c", "import bpy, _cycles; "
                           "print(bool(_cycles.with_openimagedenoise))"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.strip().splitlines()[-1] == "True"


def _series(*pts: tuple[int, float, float]) -> list[dict]:
    return [{"spp": s, "render_s": t, "rmse": e} for s, t, e in pts]


def test_equal_error_interpolates_log_log_and_bounds() -> None:
    """Between points: log-log; below every point: a lower bound; above: an upper one."""
    s = _series((1, 0.1, 0.4), (4, 0.4, 0.2), (16, 1.6, 0.1))
    mid = cycles_time_at(s, 0.2 / math.sqrt(2), "rmse")
    assert mid["kind"] == "interpolated"
    assert mid["time_s"] == pytest.approx(0.8, rel=1e-9)
    assert mid["spp"] == pytest.approx(8.0, rel=1e-9)
    low = ratio_at(s, 0.05, "rmse", 0.01)
    assert low["kind"] == "lower_bound" and low["text"].startswith(">= ")
    assert low["ratio"] == pytest.approx(160.0)
    assert low["estimate_ratio"] == pytest.approx(640.0, rel=1e-9)  # error ~ time^-1/2
    high = ratio_at(s, 0.5, "rmse", 0.01)
    assert high["kind"] == "upper_bound" and high["text"].startswith("<= ")
    # A noisier later point does not undo an earlier one's error (best error so far).
    noisy = _series((1, 0.1, 0.4), (4, 0.4, 0.1), (16, 1.6, 0.15))
    assert cycles_time_at(noisy, 0.12, "rmse")["time_s"] < 0.4


def test_pareto_front_keeps_only_undominated_points() -> None:
    pts = [{"time_s": t, "rmse": e} for t, e in
           [(1.0, 0.5), (2.0, 0.3), (1.5, 0.6), (3.0, 0.3), (0.5, 0.9), (4.0, 0.1)]]
    assert pareto_front(pts, "rmse") == [4, 0, 1, 5]


def test_bench_tiny_run(tmp_path, capsys) -> None:
    """The basic scene at 48x27: JSON fields, the Markdown table and the plot; every
    edit kind (basic has a point, a spot, an area light and a sun)."""
    out = tmp_path / "bench"
    rc = cli.main(["bench", "basic", "-o", str(out), "--res", "48x27", "--cycles-spp", "1,4",
                   "--converged-spp", "16", "--spp", "2", "--edits", "1",
                   "--sweep", "light-samples=4", "--edit-kinds", "all", "--json", "--quiet"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    report = json.loads(captured.out)
    assert report == json.loads((out / "bench.json").read_text())
    assert report["resolution"] == [48, 27]

    series = report["cycles"]["series"]
    assert [c["spp"] for c in series] == [1, 4]
    assert all(c["render_s"] > 0 for c in series)
    # More samples, closer to converged (display error: rmse can rise with one firefly).
    assert series[1]["mean_8bit_pct"] < series[0]["mean_8bit_pct"]
    assert report["cycles"]["converged"]["spp"] == 16

    # The second curve: denoised Cycles (--cycles-denoise auto: when the build has OIDN).
    den = report["cycles"]["denoised"]
    assert den["mode"] == "auto"
    curves = {"plain", "denoised"} if oidn_in_build() else {"plain"}
    if oidn_in_build():
        assert den["available"] is True and den["used"] is True and den["note"] is None
        assert den["settings"] == DENOISER
        dseries = den["series"]
        assert [c["spp"] for c in dseries] == [1, 4]
        assert all(c["render_s"] > 0 and math.isfinite(c["mean_8bit_pct"]) for c in dseries)
        # Denoised, not a copy of the plain render: at 1 spp it is much closer to converged.
        assert dseries[0]["mean_8bit_pct"] < 0.8 * series[0]["mean_8bit_pct"]
        assert (out / "cycles" / "cycles_denoised_4.exr").exists()
    else:
        assert den["available"] is False and not den["used"] and den["series"] == []
        assert "not available" in den["note"]
        assert any("OpenImageDenoise" in n for n in report["notes"])

    ls = report["lightspeed"]
    assert ls["bake"]["bake_s"] > 0 and ls["bake"]["cache_bytes"] > 0
    for kind in ("one_light", "all_lights"):
        for lv in (0, 1, 2, 3):
            rec = ls["edits"][kind][f"level{lv}"]
            assert rec["median_ms"] > 0
            assert rec["cumulative_median_ms"] >= rec["median_ms"]
            assert math.isfinite(rec["vs_cycles"]["rmse"])
            sr = rec["speed_ratio"]
            assert sr["kind"] in ("interpolated", "lower_bound", "upper_bound")
            # Against the faster curve: both curves' ratios beside it, the one used named.
            assert set(sr["by_curve"]) == curves and sr["curve"] in curves
            assert sr["time_s"] <= max(r["time_s"] for r in sr["by_curve"].values())
            assert set(rec["speed_ratio_by_metric"]["rmse"]["by_curve"]) == curves
    top = ls["edits"]["one_light"]["level3"]
    # The preview equals the in-house reference at the same settings (DESIGN.md bar).
    assert top["vs_reference"]["max_rel"] <= 1e-4
    # Lightspeed is after the truth, not noise: it does better than 1 spp Cycles.
    assert top["vs_cycles"]["mean_8bit_pct"] < series[0]["mean_8bit_pct"]

    head = report["headline"]
    assert head["level"] == 3
    assert head["curve"] in curves and set(head["by_curve"]) == curves
    assert head["ratio"] == pytest.approx(
        ls["edits"]["one_light"]["level3"]["speed_ratio"]["ratio"])
    assert set(ls["bake_vs_cycles"]["by_curve"]) == curves
    assert head["ratio"] is not None and math.isfinite(head["ratio"]) and head["ratio"] > 0
    assert head["kind"] in ("interpolated", "lower_bound", "upper_bound")
    assert ls["bake_vs_cycles"]["ratio"] > 0

    (row,) = report["sweep"]
    assert row["label"] == "light-samples=4" and row["available"]
    assert row["full_level_ms"] > 0 and math.isfinite(row["vs_cycles"]["rmse"])

    pts, front, metric = report["points"], report["pareto_front"], report["metric"]
    assert metric == "mean_8bit_pct"  # the default
    assert front and all(0 <= i < len(pts) for i in front)
    for i in front:  # nothing on the front is beaten in both time and error
        p = pts[i]
        assert not any(q["time_s"] < p["time_s"] and q[metric] < p[metric] for q in pts)

    kinds = ls["edits"]["kinds"]
    lit = set(EDIT_KINDS) - {"subsurface_scale"}  # the tiny scene has no subsurface
    assert set(kinds) == lit
    assert ls["edits"]["kinds_skipped"] == {
        "subsurface_scale": "the scene has no subsurface material"}
    assert kinds["color_energy"]["same_as"] == "one_light"  # not timed twice
    assert [kinds[k]["light"] for k in ("specular", "spot_blend", "move_point", "move_area",
                                        "size_area")] == ["Key", "Spot", "Key", "Area", "Area"]
    for kind in lit:
        rec = ls["edits"]["one_light"] if kind == "color_energy" else kinds[kind]
        for lv in (0, 1, 2, 3):
            r = rec[f"level{lv}"]
            assert math.isfinite(r["median_ms"]) and r["median_ms"] > 0
            assert math.isfinite(r["vs_cycles"]["mean_8bit_pct"])
            ratio = r["speed_ratio"]
            assert ratio["ratio"] is not None and math.isfinite(ratio["ratio"]), (kind, lv)
            assert ratio["ratio"] > 0
        # Restored: the scene's own lights, so the full level equals the reference.
        assert rec["level3"]["vs_reference"]["max_rel"] <= 1e-4, kind
    # Moves retrace the moved light's shadows on every edit; a specular edit never does.
    assert all(n > 0 for n in kinds["move_area"]["shadow_passes_per_edit"])
    assert all(n == 0 for n in kinds["specular"]["shadow_passes_per_edit"])
    # Shadow work per kind, from Session.stats' counters around each timed edit.
    samples = ls["bake"]["shading_samples"]
    area = kinds["move_area"]
    assert area["shading_samples"] == samples
    assert area["rays_per_shading_sample"] == pytest.approx(
        sum(area["shadow_rays_per_edit"]) / len(area["shadow_rays_per_edit"]) / samples)
    assert area["rays_per_shading_sample"] > 0 and 0 <= area["uncertain_share"] <= 1
    assert area["uncertain_share"] == pytest.approx(
        sum(area["shadow_uncertain_per_edit"]) / sum(area["shadow_points_per_edit"]))
    spec = kinds["specular"]
    assert spec["rays_per_shading_sample"] == 0 and spec["uncertain_share"] is None
    summary = report["edit_kind_summary"]
    assert len(summary) == len(EDIT_KINDS) and all(
        line.startswith(f"speed ratio at equal error, {k} at full refinement: ")
        and (line.split(": ", 1)[1][0] in "<>0123456789" if k in lit else
             line.endswith("skipped (the scene has no subsurface material)"))
        for line, k in zip(summary, EDIT_KINDS))

    md = (out / "bench.md").read_text()
    assert "## One-light edits by kind" in md
    assert "| curve | speed ratio (mean_8bit_pct) | vs plain | vs denoised |" in md
    assert ("## Cycles denoised" in md) == oidn_in_build()
    assert ("| edit | light | shadow passes per edit | rays per shading sample | "
            "uncertain share |") in md
    assert (f"| move_area | Area | {sum(area['shadow_passes_per_edit']) / 2:.3g} | "
            f"{area['rays_per_shading_sample']:.3g} | {area['uncertain_share']:.3g} |") in md
    assert "| specular | Key | 0 | 0 | - |" in md
    # Without the denoised curve the table says why (what a build without OIDN records).
    alt = json.loads(json.dumps(report))
    alt["cycles"]["denoised"] = {"mode": "auto", "available": False, "used": False,
                                 "settings": None, "series": [],
                                 "note": "not available: no OpenImageDenoise"}
    assert "Cycles with a denoiser: not available: no OpenImageDenoise." in markdown(alt)
    assert any(p["group"] == "cycles_denoised" for p in report["points"]) == oidn_in_build()
    assert md.count("| move_area (Area) |") == 4 and md.count("| specular (Key) |") == 4
    assert all(line in md for line in summary)
    assert "| spp | render s | rmse |" in md and "speed ratio" in md
    assert "light-samples=4" in md and "bar >= 100x" in md
    assert ls["edits"]["light"] == "Key"  # basic has a light named Key: it is the one edited
    assert md.count("| one light (Key) |") == 4 and md.count("| all lights |") == 4
    # What the scene paid for: basic has shadows and one camera time, no transparency.
    pays = report["lightspeed"]["bake"]["pays_for"]
    assert set(pays) >= {"passes", "channels", "shader_variants", "sample_sets"}
    assert pays["passes"]["shadow_geometry"]["needed"]
    assert not pays["passes"]["opacity_evaluation"]["needed"]
    assert not pays["sample_sets"]["time"]["needed"] and not pays["sample_sets"]["lens"]["needed"]
    assert "What the scene pays for" in md

    buf = oiio.ImageBuf(str(out / "bench.png"))
    assert not buf.has_error, buf.geterror()
    spec = buf.spec()
    assert spec.width > 300 and spec.height > 200
    pixels = np.asarray(buf.get_pixels(oiio.FLOAT))
    assert pixels.std() > 0.01  # something was drawn
    for name in ("converged_16.exr", "cycles_1.exr", "cycles_4.exr"):
        assert (out / "cycles" / name).exists()
    assert (out / "images" / "one_light_L3.exr").exists()
    assert (out / "images" / "reference.exr").exists()
    assert not (out / "sweep").exists()  # sweep caches are removed


def test_bench_bad_scene_is_a_clear_error(tmp_path, capsys) -> None:
    rc = cli.main(["bench", "no_such_scene", "-o", str(tmp_path / "b"), "--quick"])
    err = capsys.readouterr().err
    assert rc == common.EXIT_ERROR
    assert "no_such_scene" in err and "bundled" in err and "demo" in err


def test_edit_kinds_flag_and_a_kind_the_scene_lacks() -> None:
    """Default: only the colour/energy edit; ``all``: every kind; no spot: skipped."""
    from lightspeed.cli.common import CommandError
    from lightspeed.compiler.scene import Light

    assert parse_edit_kinds(None) == ["color_energy"]
    assert parse_edit_kinds("all") == list(EDIT_KINDS)
    assert parse_edit_kinds("move_area,specular") == ["specular", "move_area"]
    with pytest.raises(CommandError, match="unknown kind 'spin'"):
        parse_edit_kinds("spin")

    class Lights:  # what kind_edit reads of a session
        lights = ["Key", "Fill"]

        @staticmethod
        def light(name: str) -> Light:
            return Light(name, type="POINT")

    light, edit, note = kind_edit(Lights(), "spot_blend", "Key")
    assert light is None and edit is None and note == "the scene has no spot light"


def test_subsurface_scale_edit_on_a_scattering_material(gl_ctx, tmp_path,
                                                        few_points) -> None:
    """The bench bakes the scale of every scattering node as editable and its
    ``subsurface_scale`` kind changes the first one, then restores the baked image."""
    from lightspeed.cli.bench.edits import scattering_scale_inputs
    from lightspeed.compiler.bake.baker import BakeOptions, bake
    from lightspeed.compiler.bake.cache_io import write_bake
    from lightspeed.runtime.session import Session

    from tests.compiler.test_translucency import SCALE, sss_scene

    scene = sss_scene()
    assert scattering_scale_inputs(scene) == (SCALE,)
    assert scattering_scale_inputs(sss_scene(weight=0.0)) == ()
    path = str(tmp_path / "sss")
    write_bake(bake(scene, BakeOptions(spp=4, resolution=(48, 32),
                                       dynamic=scattering_scale_inputs(scene)),
                    ctx=gl_ctx), path)
    s = Session(path, backend="gl", ctx=gl_ctx)
    try:
        before = s.render(3).image
        light, edit, note = kind_edit(s, "subsurface_scale", "Key")
        assert light == SCALE and edit is not None
        edit(0)
        changed = s.render(3).image
        edit(1)
        back = s.render(3).image
        assert np.abs(changed - before).max() > 1e-4 * before.max()  # 9e-4 measured
        assert np.abs(back - before).max() <= 1e-6 * before.max()
    finally:
        s.release()


def test_denoised_cycles_render_is_the_viewport_denoiser(tmp_path) -> None:
    """``render_cycles(denoise=True)`` at 32x18, 4 spp: OpenImageDenoise with albedo and
    normal passes, closer to converged than the same samples undenoised."""
    if not oidn_in_build():
        pytest.skip("this bpy build has no OpenImageDenoise (the bench records the "
                    "denoised curve as unavailable)")
    from lightspeed.cli.demo import build_bundled_scene

    blend = str(build_bundled_scene("basic", tmp_path))
    conv = render_cycles(blend, str(tmp_path / "conv.exr"), spp=64, res=(32, 18), seed=1)
    plain = render_cycles(blend, str(tmp_path / "p4.exr"), spp=4, res=(32, 18), seed=2)
    den = render_cycles(blend, str(tmp_path / "d4.exr"), spp=4, res=(32, 18), seed=2,
                        denoise=True)
    assert plain["denoise"] is None and den["denoise"] == DENOISER
    assert den["resolution"] == [32, 18] and den["render_s"] > 0
    ref, p, d = (read_image(str(tmp_path / f"{n}.exr"))[..., :3]
                 for n in ("conv", "p4", "d4"))
    assert conv["spp"] == 64 and np.isfinite(d).all()
    assert np.abs(d - p).max() > 0.01  # the same samples, denoised
    assert compare_images(d, ref)["mean_8bit_pct"] < compare_images(p, ref)["mean_8bit_pct"]
