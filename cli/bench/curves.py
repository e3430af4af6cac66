"""Cycles' time-against-error curves and the speed ratio at equal error.

Two curves, each a series of Cycles renders (direct lighting, matched settings:
:mod:`lightspeed.compiler.cycles`) at the ``--cycles-spp`` sample counts, each timed
(``render_s``: Blender's render call, without process start and file load) and measured
against the converged plain render:

* ``plain``: no denoiser, what the fidelity tests compare with;
* ``denoised``: the viewport's denoiser, what an artist previews with: OpenImageDenoise
  with albedo and normal passes and the viewport's prefilter (``render_cycles(...,
  denoise=True)``; ``render_s`` includes the denoising).  ``--cycles-denoise``
  (:data:`DENOISE_MODES`) chooses it: ``auto`` measures it when this Blender build has
  OpenImageDenoise and records it as unavailable otherwise, ``on`` requires it, ``off``
  skips it.

The time Cycles needs to reach an error on one curve is interpolated log-log
(:func:`cycles_time_at`); a speed ratio at equal error is taken against the faster of
the curves at that error (:func:`speed_ratio`), with each curve's own ratio beside it.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

from ..common import CommandError

if TYPE_CHECKING:  # numpy is imported where it is used: building the CLI parser stays light
    import numpy as np

#: The error metrics every speed ratio is given in (``--metric`` picks the headline's).
METRICS = ("rmse", "mean_8bit_pct")
#: The Cycles curves, in the order ties between them are broken.
CURVES = ("plain", "denoised")
#: ``--cycles-denoise``: measure the denoised curve when available, always, or never.
DENOISE_MODES = ("auto", "on", "off")


def image_metrics(img: np.ndarray, ref: np.ndarray) -> dict[str, float]:
    """The error metrics of ``img`` against ``ref`` (RGB; alpha ignored)."""
    from lightspeed.compiler.metrics import compare_images

    m = compare_images(img[..., :3], ref[..., :3])
    return {k: m[k] for k in ("rmse", "mean_8bit_pct", "p99_8bit_pct", "max_abs", "max_rel")}


def _render(scene: Path, path: Path, spp: int, seed: int, res: tuple[int, int] | None,
            limit: float = 0.0, denoise: bool = False) -> dict[str, Any]:
    """One timed Cycles render: ``spp, render_s, wall_s, output, resolution`` (and, with
    ``denoise``, ``denoise``: the denoiser settings the render reports).

    A failed render is a :class:`CommandError`, except a missing denoiser, which stays a
    :class:`lightspeed.compiler.cycles.DenoiserUnavailable` for the caller to record.
    """
    from lightspeed.compiler.cycles import CyclesError, DenoiserUnavailable, render_cycles

    t0 = time.perf_counter()
    try:
        rep = render_cycles(str(scene), str(path), spp=spp, res=res, seed=seed,
                            time_limit=limit, denoise=denoise)
    except DenoiserUnavailable:
        raise
    except CyclesError as exc:
        raise CommandError(str(exc)) from exc
    out = {"spp": spp, "render_s": float(rep["render_s"]),
           "wall_s": time.perf_counter() - t0, "output": str(path),
           "resolution": rep.get("resolution")}
    if denoise:
        out["denoise"] = rep.get("denoise")
    return out


def cycles_series(scene: Path, spps: list[int], res: tuple[int, int] | None, out_dir: Path,
                  converged_spp: int, converged_time_limit: float = 0.0,
                  progress: Callable[[str], None] = lambda m: None, seed: int = 2,
                  converged_seed: int = 1) -> tuple[np.ndarray, dict, list[dict]]:
    """The converged Cycles render and a series of sample counts measured against it.

    Returns ``(converged RGBA image, converged record, [record per spp])``; a record has
    ``spp, render_s, wall_s, output`` and (series) the error metrics against the converged
    image.  Different seeds keep the series' noise independent of the converged image's.
    """
    from lightspeed.compiler.imageio import read_image

    out_dir.mkdir(parents=True, exist_ok=True)
    limit = f" (time limit {converged_time_limit:g} s)" if converged_time_limit else ""
    progress(f"cycles: converged render, {converged_spp} spp{limit} ...")
    conv = _render(scene, out_dir / f"converged_{converged_spp}.exr", converged_spp,
                   converged_seed, res, converged_time_limit)
    conv["time_limit_s"] = converged_time_limit
    converged = read_image(conv["output"])
    progress(f"cycles: converged in {conv['render_s']:.2f} s")
    series = []
    for spp in spps:
        rec = _render(scene, out_dir / f"cycles_{spp}.exr", spp, seed, res)
        rec.update(image_metrics(read_image(rec["output"]), converged))
        series.append(rec)
        progress(f"cycles: {spp} spp in {rec['render_s']:.3f} s: rmse {rec['rmse']:.4g}, "
                 f"mean_8bit_pct {rec['mean_8bit_pct']:.3g}")
    return converged, conv, series


def denoised_series(scene: Path, spps: list[int], res: tuple[int, int] | None, out_dir: Path,
                    converged: np.ndarray, mode: str = "auto",
                    progress: Callable[[str], None] = lambda m: None, seed: int = 2
                    ) -> dict[str, Any]:
    """The denoised curve: the same sample counts and seed as the plain series, denoised.

    Returns ``{"mode", "available", "used", "settings", "series", "note"}``: ``available``
    is whether this Blender build has OpenImageDenoise (None when ``mode`` is ``off``, which
    does not ask), ``used`` whether the curve was measured, ``settings`` the denoiser's
    (from the render's report), ``series`` records as :func:`cycles_series`'s.  ``on``
    without OpenImageDenoise is a :class:`CommandError`; ``auto`` records the reason.
    """
    from lightspeed.compiler.cycles import DenoiserUnavailable
    from lightspeed.compiler.imageio import read_image

    if mode not in DENOISE_MODES:
        raise CommandError(f"--cycles-denoise {mode!r}: expected one of "
                           f"{', '.join(DENOISE_MODES)}")
    out: dict[str, Any] = {"mode": mode, "available": None, "used": False, "settings": None,
                           "series": [], "note": None}
    if mode == "off":
        out["note"] = "not measured (--cycles-denoise off)"
        return out
    out_dir.mkdir(parents=True, exist_ok=True)
    for spp in spps:
        try:
            rec = _render(scene, out_dir / f"cycles_denoised_{spp}.exr", spp, seed, res,
                          denoise=True)
        except DenoiserUnavailable as exc:
            if mode == "on":
                raise CommandError(f"--cycles-denoise on: {exc}") from exc
            out.update(available=False, series=[], note=f"not available: {exc}")
            progress(f"cycles denoised: {out['note']}")
            return out
        out["settings"] = rec.pop("denoise")
        rec.update(image_metrics(read_image(rec["output"]), converged))
        out["series"].append(rec)
        progress(f"cycles denoised: {spp} spp in {rec['render_s']:.3f} s: rmse "
                 f"{rec['rmse']:.4g}, mean_8bit_pct {rec['mean_8bit_pct']:.3g}")
    out.update(available=True, used=True)
    return out


def curve_set(series: list[dict], denoised: dict[str, Any] | None) -> dict[str, list[dict]]:
    """``{curve: series}`` of the measured curves (:data:`CURVES` order)."""
    curves = {"plain": series}
    if denoised and denoised.get("used"):
        curves["denoised"] = denoised["series"]
    return curves


def cycles_time_at(series: list[dict], err: float, metric: str) -> dict[str, Any]:
    """The time (and spp) Cycles needs to reach error ``err`` in ``metric``.

    Points are taken in order of time with Cycles' best error so far (a noisier later
    point does not undo an earlier one); between two points time and spp are
    interpolated linearly in log-log.  ``kind``: ``interpolated``; ``lower_bound`` when
    ``err`` is below every point (Cycles needs more than its last render: ``time_s`` is that
    render's time, and ``estimate_s`` extrapolates the last two points' slope);
    ``upper_bound`` when ``err`` is above every point (its first render already does
    better); ``none`` without usable points.
    """
    pts = sorted((p for p in series if p.get(metric, 0) > 0 and p["render_s"] > 0),
                 key=lambda p: p["render_s"])
    if not pts or not math.isfinite(err) or err <= 0:
        return {"kind": "none", "time_s": None, "spp": None}
    env, best = [], math.inf
    for p in pts:
        best = min(best, p[metric])
        env.append((p["render_s"], best, p["spp"]))
    if err >= env[0][1]:
        return {"kind": "upper_bound", "time_s": env[0][0], "spp": env[0][2]}
    for (t0, e0, s0), (t1, e1, s1) in zip(env, env[1:]):
        if e1 <= err:  # e0 > err >= e1, so e0 > e1
            f = math.log(e0 / err) / math.log(e0 / e1)
            return {"kind": "interpolated", "time_s": t0 * (t1 / t0) ** f,
                    "spp": s0 * (s1 / s0) ** f}
    t1, e1, s1 = env[-1]
    out: dict[str, Any] = {"kind": "lower_bound", "time_s": t1, "spp": s1, "estimate_s": None}
    distinct = [(t, e) for t, e, _ in env if e > e1]
    if distinct:  # slope of log error against log time over the last decrease
        t0, e0 = distinct[-1]
        slope = math.log(e1 / e0) / math.log(t1 / t0) if t1 > t0 else 0.0
        if slope < 0:
            out["estimate_s"] = t1 * (err / e1) ** (1.0 / slope)
    return out


def _with_ratio(at: dict[str, Any], seconds: float) -> dict[str, Any]:
    """``at`` (a :func:`cycles_time_at` result) with its ratio over ``seconds``."""
    if at["time_s"] is None or seconds <= 0:
        return {**at, "ratio": None, "text": "n/a"}
    r = at["time_s"] / seconds
    sign = {"interpolated": "", "lower_bound": ">= ", "upper_bound": "<= "}[at["kind"]]
    out = {**at, "ratio": r, "text": f"{sign}{r:.3g}"}
    if at.get("estimate_s"):
        out["estimate_ratio"] = at["estimate_s"] / seconds
    return out


def ratio_at(series: list[dict], err: float, metric: str, seconds: float) -> dict[str, Any]:
    """Speed ratio at equal error: Cycles' time to reach ``err`` over ``seconds``."""
    return _with_ratio(cycles_time_at(series, err, metric), seconds)


def faster_time_at(ats: dict[str, dict[str, Any]]) -> tuple[str | None, dict[str, Any]]:
    """The faster curve's time at one error, from each curve's :func:`cycles_time_at`.

    Each curve's answer is an interval of times: ``[t, t]`` (interpolated), ``[t, inf)``
    (lower bound), ``(0, t]`` (upper bound).  The faster curve's time lies in
    ``[min lo, min hi]``: one value when the two ends meet (``interpolated``), else an
    upper bound ``min hi`` when ``min lo`` is 0 and a lower bound ``min lo`` otherwise.
    Returns ``(curve whose time that is, result)``; ties go to the first of
    :data:`CURVES`; ``(None, kind none)`` when no curve has points.
    """
    spans: dict[str, tuple[float, float]] = {}
    for name, at in ats.items():
        t = at["time_s"]
        if t is None:
            continue
        spans[name] = {"interpolated": (t, t), "lower_bound": (t, math.inf),
                       "upper_bound": (0.0, t)}[at["kind"]]
    if not spans:
        return None, {"kind": "none", "time_s": None, "spp": None}
    order = sorted(spans, key=lambda n: CURVES.index(n) if n in CURVES else len(CURVES))
    lo = min(spans[n][0] for n in order)
    hi = min(spans[n][1] for n in order)
    if lo == hi:
        kind, t, end = "interpolated", hi, 1
    elif lo == 0.0:
        kind, t, end = "upper_bound", hi, 1
    else:
        kind, t, end = "lower_bound", lo, 0
    name = next(n for n in order if spans[n][end] == t)
    out: dict[str, Any] = {"kind": kind, "time_s": t, "spp": ats[name]["spp"]}
    if kind == "lower_bound":  # the smallest of the curves' best guesses, if each has one
        guesses = [ats[n].get("estimate_s") if ats[n]["kind"] == "lower_bound"
                   else ats[n]["time_s"] for n in order]
        out["estimate_s"] = min(guesses) if all(g for g in guesses) else None
    return name, out


def speed_ratio(curves: dict[str, list[dict]], err: float, metric: str, seconds: float
                ) -> dict[str, Any]:
    """Speed ratio at equal error against the faster Cycles curve (:func:`faster_time_at`).

    As :func:`ratio_at`, plus ``curve`` (the curve it is taken against) and ``by_curve``
    (``{curve: ratio_at(...)}`` for every measured curve).
    """
    by_curve = {name: ratio_at(series, err, metric, seconds)
                for name, series in curves.items()}
    name, at = faster_time_at({n: cycles_time_at(s, err, metric) for n, s in curves.items()})
    return {**_with_ratio(at, seconds), "curve": name, "by_curve": by_curve}
