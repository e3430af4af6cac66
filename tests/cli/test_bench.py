"""``lightspeed bench``: a tiny real run (bpy scene, Cycles, bake, GL session) and its
equal-error arithmetic."""

from __future__ import annotations

import json
import math

import numpy as np
import OpenImageIO as oiio
import pytest

from lightspeed.cli import common, main as cli
from lightspeed.cli.bench import (EDIT_KINDS, cycles_time_at, kind_edit,
                                           pareto_front, parse_edit_kinds, ratio_at)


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

    ls = report["lightspeed"]
    assert ls["bake"]["bake_s"] > 0 and ls["bake"]["cache_bytes"] > 0
    for kind in ("one_light", "all_lights"):
        for lv in (0, 1, 2, 3):
            rec = ls["edits"][kind][f"level{lv}"]
            assert rec["median_ms"] > 0
            assert rec["cumulative_median_ms"] >= rec["median_ms"]
            assert math.isfinite(rec["vs_cycles"]["rmse"])
            assert rec["speed_ratio"]["kind"] in ("interpolated", "lower_bound",
                                                  "upper_bound")
    top = ls["edits"]["one_light"]["level3"]
    # The preview equals the in-house reference at the same settings (DESIGN.md bar).
    assert top["vs_reference"]["max_rel"] <= 1e-4
    # Lightspeed is after the truth, not noise: it does better than 1 spp Cycles.
    assert top["vs_cycles"]["mean_8bit_pct"] < series[0]["mean_8bit_pct"]

    head = report["headline"]
    assert head["level"] == 3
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
    assert set(kinds) == set(EDIT_KINDS) and ls["edits"]["kinds_skipped"] == {}
    assert kinds["color_energy"]["same_as"] == "one_light"  # not timed twice
    assert [kinds[k]["light"] for k in ("specular", "spot_blend", "move_point", "move_area",
                                        "size_area")] == ["Key", "Spot", "Key", "Area", "Area"]
    for kind in EDIT_KINDS:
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
    summary = report["edit_kind_summary"]
    assert len(summary) == len(EDIT_KINDS) and all(
        line.startswith(f"speed ratio at equal error, {k} at full refinement: ")
        and line.split(": ", 1)[1][0] in "<>0123456789" for line, k in zip(summary, EDIT_KINDS))

    md = (out / "bench.md").read_text()
    assert "## One-light edits by kind" in md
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
