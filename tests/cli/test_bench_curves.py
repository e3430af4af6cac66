"""``lightspeed bench``'s two Cycles curves (plain and denoised) and the shadow work per
edit: the arithmetic and the bookkeeping, without rendering."""

from __future__ import annotations

import math
import subprocess
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from lightspeed.cli import main as cli
from lightspeed.cli.bench import (DENOISE_MODES, curve_set, denoised_series, faster_time_at,
                                  settings, shadow_work, speed_ratio, time_levels)
from lightspeed.cli.common import CommandError
from lightspeed.compiler import cycles


def _at(kind: str, t: float | None, spp: float | None = 4, **extra: Any) -> dict[str, Any]:
    return {"kind": kind, "time_s": t, "spp": spp, **extra}


def _series(*pts: tuple[int, float, float]) -> list[dict]:
    return [{"spp": s, "render_s": t, "mean_8bit_pct": e} for s, t, e in pts]


@pytest.mark.parametrize(("plain", "denoised", "curve", "kind", "time_s"), [
    # Both known: the smaller time.
    (_at("interpolated", 2.0), _at("interpolated", 3.0), "plain", "interpolated", 2.0),
    (_at("interpolated", 3.0), _at("interpolated", 2.0), "denoised", "interpolated", 2.0),
    # A bound above a known time: the known time is the faster curve's, exactly.
    (_at("interpolated", 2.0), _at("lower_bound", 2.5), "plain", "interpolated", 2.0),
    # A lower bound below a known time: the faster time is at least the bound.
    (_at("lower_bound", 1.0), _at("interpolated", 3.0), "plain", "lower_bound", 1.0),
    # An upper bound: the faster time is at most the smallest upper end.
    (_at("interpolated", 2.0), _at("upper_bound", 3.0), "plain", "upper_bound", 2.0),
    (_at("lower_bound", 1.0), _at("upper_bound", 3.0), "denoised", "upper_bound", 3.0),
    (_at("upper_bound", 0.5), _at("upper_bound", 0.2), "denoised", "upper_bound", 0.2),
    # A tie goes to plain; a curve without points does not count.
    (_at("interpolated", 2.0), _at("interpolated", 2.0), "plain", "interpolated", 2.0),
    (_at("none", None, None), _at("interpolated", 2.0), "denoised", "interpolated", 2.0),
])
def test_faster_curve_combines_each_curves_interval(plain, denoised, curve, kind,
                                                     time_s) -> None:
    name, at = faster_time_at({"plain": plain, "denoised": denoised})
    assert (name, at["kind"], at["time_s"]) == (curve, kind, time_s)


def test_faster_curve_without_points_and_its_estimate() -> None:
    assert faster_time_at({"plain": _at("none", None, None)}) == (
        None, {"kind": "none", "time_s": None, "spp": None})
    # Both below their lowest error: the smaller of the two extrapolations.
    _, at = faster_time_at({"plain": _at("lower_bound", 1.0, estimate_s=8.0),
                            "denoised": _at("lower_bound", 2.0, estimate_s=5.0)})
    assert at["kind"] == "lower_bound" and at["estimate_s"] == 5.0
    _, at = faster_time_at({"plain": _at("lower_bound", 1.0, estimate_s=None),
                            "denoised": _at("lower_bound", 2.0, estimate_s=5.0)})
    assert at["estimate_s"] is None  # plain's time is unknown above 1 s


def test_speed_ratio_is_against_the_faster_curve_with_both_beside_it() -> None:
    """Denoised wins at high error (few samples), plain near convergence (issue 15)."""
    plain = _series((1, 0.1, 8.0), (4, 0.4, 4.0), (16, 1.6, 2.0), (64, 6.4, 1.0))
    den = _series((1, 0.3, 3.0), (4, 0.6, 2.2), (16, 1.8, 1.6), (64, 8.0, 1.4))
    curves = {"plain": plain, "denoised": den}
    for err, winner in ((2.8, "denoised"), (1.5, "plain")):
        r = speed_ratio(curves, err, "mean_8bit_pct", 0.01)
        assert set(r["by_curve"]) == {"plain", "denoised"}
        assert all(b["kind"] == "interpolated" for b in r["by_curve"].values())
        assert r["curve"] == winner and r["kind"] == "interpolated"
        assert r["ratio"] == pytest.approx(min(b["ratio"] for b in r["by_curve"].values()))
        assert r["time_s"] == pytest.approx(r["by_curve"][winner]["time_s"])
        assert r["text"] == f"{r['ratio']:.3g}"
    assert 0.3 < speed_ratio(curves, 2.8, "mean_8bit_pct", 0.01)["time_s"] < 0.4
    # Only the plain curve: the ratio is plain's.
    solo = speed_ratio({"plain": plain}, 2.8, "mean_8bit_pct", 0.01)
    assert solo["curve"] == "plain" and set(solo["by_curve"]) == {"plain"}
    assert solo["ratio"] == pytest.approx(solo["by_curve"]["plain"]["ratio"])
    assert solo["ratio"] > speed_ratio(curves, 2.8, "mean_8bit_pct", 0.01)["ratio"]
    assert curve_set(plain, {"used": False, "series": []}) == {"plain": plain}
    assert curve_set(plain, {"used": True, "series": den}) == curves


def _fake_render(calls: list[dict], missing: bool = False):
    def render(scene: str, output: str, spp: int = 64, res=None, seed: int = 0,
               time_limit: float = 0.0, timeout: float = 3600.0,
               denoise: bool = False) -> dict:
        calls.append({"spp": spp, "denoise": denoise, "seed": seed})
        if denoise and missing:
            raise cycles.DenoiserUnavailable(f"{scene}: no OpenImageDenoise in this build")
        return {"render_s": 0.1 * spp, "resolution": [4, 2],
                "denoise": {"denoiser": "OPENIMAGEDENOISE"} if denoise else None}

    return render


def test_denoised_curve_modes(tmp_path, monkeypatch) -> None:
    """auto without the denoiser: recorded unavailable, never faked; on: an error; off:
    nothing rendered; with it: the same sample counts and seed, denoised."""
    calls: list[dict] = []
    monkeypatch.setattr(cycles, "render_cycles", _fake_render(calls, missing=True))
    conv = np.ones((2, 4, 4), np.float32)
    out = denoised_series(Path("s.blend"), [1, 4], (4, 2), tmp_path, conv, "auto")
    assert out["available"] is False and out["used"] is False and out["series"] == []
    assert "not available" in out["note"] and "OpenImageDenoise" in out["note"]
    with pytest.raises(CommandError, match="--cycles-denoise on"):
        denoised_series(Path("s.blend"), [1, 4], (4, 2), tmp_path, conv, "on")
    calls.clear()
    off = denoised_series(Path("s.blend"), [1, 4], (4, 2), tmp_path, conv, "off")
    assert calls == [] and off["available"] is None and not off["used"]

    monkeypatch.setattr(cycles, "render_cycles", _fake_render(calls))
    monkeypatch.setattr("lightspeed.compiler.imageio.read_image",
                        lambda path: np.full((2, 4, 4), 0.9, np.float32))
    got = denoised_series(Path("s.blend"), [1, 4], (4, 2), tmp_path, conv, "on", seed=2)
    assert got["available"] is True and got["used"] is True
    assert got["settings"] == {"denoiser": "OPENIMAGEDENOISE"}
    assert [c["spp"] for c in got["series"]] == [1, 4] and "denoise" not in got["series"][0]
    assert calls == [{"spp": 1, "denoise": True, "seed": 2},
                     {"spp": 4, "denoise": True, "seed": 2}]
    assert got["series"][0]["mean_8bit_pct"] > 0


def test_render_cycles_reports_a_missing_denoiser(tmp_path, monkeypatch) -> None:
    """The child's exit status 4 (no OpenImageDenoise) is :class:`DenoiserUnavailable`."""
    scene = tmp_path / "s.blend"
    scene.write_bytes(b"")
    seen: list[list[str]] = []

    def run(cmd, **kw):
        seen.append(cmd)
        return subprocess.CompletedProcess(cmd, 4, "", "OpenImageDenoise is not in this "
                                                       "Blender build\n")

    monkeypatch.setattr(cycles.subprocess, "run", run)
    with pytest.raises(cycles.DenoiserUnavailable, match="not in this Blender build"):
        cycles.render_cycles(str(scene), str(tmp_path / "o.exr"), spp=4, denoise=True)
    assert "--denoise" in seen[-1]
    with pytest.raises(cycles.CyclesError) as err:  # without denoise: an ordinary failure
        cycles.render_cycles(str(scene), str(tmp_path / "o.exr"), spp=4)
    assert not isinstance(err.value, cycles.DenoiserUnavailable)
    assert "--denoise" not in seen[-1]


def test_cycles_denoise_flag() -> None:
    parser = cli.build_parser()
    args = parser.parse_args(["bench", "demo", "--quick"])
    assert args.cycles_denoise == "auto" and settings(args)["cycles_denoise"] == "auto"
    for mode in DENOISE_MODES:
        args = parser.parse_args(["bench", "demo", "--cycles-denoise", mode])
        assert settings(args)["cycles_denoise"] == mode
    with pytest.raises(SystemExit):
        parser.parse_args(["bench", "demo", "--cycles-denoise", "maybe"])


class _CountingSession:
    """What time_levels reads of a session, counting shadow work per render."""

    def __init__(self, rays_per_render: int, uncertain: int, with_uncertain: bool = True):
        self.stats: dict[str, int] = {"shadow_passes": 0, "shadow_rays": 0,
                                      "shadow_points": 0}
        if with_uncertain:
            self.stats["shadow_uncertain"] = 0
        self.rays, self.uncertain = rays_per_render, uncertain

    def render(self, level: int) -> SimpleNamespace:
        self.stats["shadow_passes"] += 1
        self.stats["shadow_rays"] += self.rays
        self.stats["shadow_points"] += 10
        if "shadow_uncertain" in self.stats:
            self.stats["shadow_uncertain"] += self.uncertain
        return SimpleNamespace(timings={"shade_s": 0.0}, image=np.zeros((1, 1, 4)))


def test_shadow_work_is_read_around_each_timed_edit() -> None:
    """Deltas of Session.stats per timed edit (the warm-up not counted): rays per shading
    sample and uncertain share."""
    s = _CountingSession(rays_per_render=40, uncertain=3)
    t = time_levels(s, lambda r: None, [0, 3], 4, True)
    assert t["shadow_rays_per_edit"] == [80] * 4 and t["shadow_points_per_edit"] == [20] * 4
    assert t["shadow_uncertain_per_edit"] == [6] * 4
    work = shadow_work(t, 20)
    assert work == {"shading_samples": 20, "rays_per_shading_sample": 4.0,
                    "uncertain_share": pytest.approx(0.3)}
    assert shadow_work(t, None)["rays_per_shading_sample"] is None
    # No point evaluated (a colour edit): no share; a session without the counter: 0.
    idle = time_levels(_CountingSession(0, 0), lambda r: None, [0], 2, False)
    idle["shadow_points_per_edit"] = [0, 0]
    assert shadow_work(idle, 20) == {"shading_samples": 20, "rays_per_shading_sample": 0.0,
                                     "uncertain_share": None}
    old = time_levels(_CountingSession(5, 1, with_uncertain=False), lambda r: None, [0], 2,
                      False)
    assert old["shadow_uncertain_per_edit"] == [0, 0]
    assert math.isclose(shadow_work(old, 5)["rays_per_shading_sample"], 1.0)
