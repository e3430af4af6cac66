"""One bench run: the sizes (``--quick`` or full, flags win), the scene, and the run
itself, from the Cycles curves to the report."""

from __future__ import annotations

import argparse
import os
import platform
import shutil
from pathlib import Path
from typing import Any

from ..common import CommandError, parse_res
from ..demo import build_bundled_scene, bundled_scenes
from .bakes import (BakeRun, bake_run, first_render, open_session, reference_fn,
                    shadow_modes_supported)
from .curves import (cycles_series, cycles_time_at, curve_set, denoised_series,
                     faster_time_at)
from .edits import add_speed_ratios, edit_kind_summary, measure_edits, parse_edit_kinds
from .progress import Progress
from .report import pareto_front, plot_points, verdicts
from .sweep import parse_sweep, run_sweep

SCENE_SUFFIXES = (".blend", ".usd", ".usda", ".usdc", ".lssnap")
CYCLES_SUFFIXES = (".blend", ".usd", ".usda", ".usdc")

#: Sizes of a full run and of ``--quick`` (fits in a minute on 2 cores for the demo).
PRESETS: dict[str, dict[str, Any]] = {
    "full": {"res": None, "cycles_spp": "1,4,16,64,256,1024", "converged_spp": 4096,
             "converged_time_limit": 300.0, "spp": 16, "edits": 5,
             "sweep": {"shading-rate": "0.5,1,2", "spp": "4,16", "shadow-mode": "rays,maps",
                       "light-samples": "1,4,16", "half": "0,1"}},
    "quick": {"res": "160x90", "cycles_spp": "1,4,16,64", "converged_spp": 256,
              "converged_time_limit": 0.0, "spp": 4, "edits": 3,
              "sweep": {"shading-rate": "2", "spp": "16", "shadow-mode": "maps",
                        "light-samples": "4", "half": "1"}},
}


def resolve_scene(spec: str, out_dir: Path, cycles_scene: str | None = None
                  ) -> tuple[str, Path, Path]:
    """SCENE argument -> (name, file the snapshot is read from, file Cycles renders).

    A file (``.blend``, USD, ``.lssnap``) or the name of a bundled scene (built into
    ``out_dir``).  A snapshot file holds no Blender scene, so Cycles needs
    ``--cycles-scene``.
    """
    path = Path(spec)
    if path.is_file():
        if path.suffix.lower() not in SCENE_SUFFIXES:
            raise CommandError(f"{spec}: unknown scene type '{path.suffix}' (use "
                               f"{', '.join(SCENE_SUFFIXES)} or a bundled scene name)")
        name, scene = path.stem, path
    elif path.suffix == "" and spec in bundled_scenes():
        name, scene = spec, build_bundled_scene(spec, out_dir)
    else:
        raise CommandError(f"{spec}: no such file, and not a bundled scene (bundled: "
                           f"{', '.join(bundled_scenes())})")
    cyc = Path(cycles_scene) if cycles_scene else scene
    if cycles_scene and not cyc.exists():
        raise CommandError(f"--cycles-scene {cycles_scene}: no such file")
    if cyc.suffix.lower() not in CYCLES_SUFFIXES:
        raise CommandError(f"{cyc}: Cycles cannot render a '{cyc.suffix}' file; pass the "
                           f".blend or USD it came from with --cycles-scene FILE")
    return name, scene, cyc


def _int_list(text: str, flag: str) -> list[int]:
    try:
        vals = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise CommandError(f"{flag} {text!r}: expected comma-separated integers") from None
    if not vals:
        raise CommandError(f"{flag} {text!r}: empty")
    return vals


def settings(args: argparse.Namespace) -> dict[str, Any]:
    """The run's sizes: the preset (``--quick`` or full) overridden by explicit flags."""
    p = PRESETS["quick" if args.quick else "full"]
    s = {k: getattr(args, k) if getattr(args, k) is not None else p[k]
         for k in ("res", "cycles_spp", "converged_spp", "converged_time_limit", "spp",
                   "edits")}
    s["res"] = parse_res(s["res"])
    s["cycles_spp"] = sorted(set(_int_list(str(s["cycles_spp"]), "--cycles-spp")))
    s["levels"] = sorted(set(_int_list(args.levels, "--levels")))
    if any(not 0 <= lv <= 3 for lv in s["levels"]):
        raise CommandError(f"--levels {args.levels!r}: levels are 0..3")
    if min(s["cycles_spp"]) < 1 or s["converged_spp"] < 1 or s["spp"] < 1 or s["edits"] < 1:
        raise CommandError("--cycles-spp, --converged-spp, --spp and --edits must be >= 1")
    if args.shading_rate < 0:
        raise CommandError("--shading-rate must not be negative")
    if args.light_samples is not None and args.light_samples < 1:
        raise CommandError("--light-samples must be at least 1")
    s["sweep"] = parse_sweep(args.sweep, args.no_sweep, p["sweep"])
    s["edit_kinds"] = parse_edit_kinds(getattr(args, "edit_kinds", None))
    s["cycles_denoise"] = getattr(args, "cycles_denoise", "auto")
    return s


def bake_vs_cycles(curves: dict[str, list[dict]], err: float, metric: str, bake_s: float,
                   first_s: float) -> dict[str, Any]:
    """The bake's time over one Cycles render at error ``err`` (the full level's), on the
    faster curve (:func:`lightspeed.cli.bench.curves.faster_time_at`); ``by_curve``: each
    curve's time and ratio."""
    def ratio(at: dict[str, Any], seconds: float) -> float | None:
        return seconds / at["time_s"] if at["time_s"] else None

    ats = {n: cycles_time_at(s, err, metric) for n, s in curves.items()}
    name, at = faster_time_at(ats)
    return {**at, "curve": name, "cycles_time_s": at["time_s"], "ratio": ratio(at, bake_s),
            "with_first_render_ratio": ratio(at, bake_s + first_s),
            "by_curve": {n: {**a, "ratio": ratio(a, bake_s)} for n, a in ats.items()}}


def run_bench(args: argparse.Namespace, progress: Progress) -> dict[str, Any]:
    """The whole benchmark (see :mod:`lightspeed.cli.bench`); returns the report."""
    from lightspeed.compiler.gl_context import GLError, create_context
    from lightspeed.compiler.blendfile import load_scene
    from lightspeed.compiler.imageio import write_image
    from lightspeed.compiler.metrics import heatmap

    st = settings(args)
    spec_name = Path(args.scene).stem if Path(args.scene).suffix else args.scene
    out_dir = Path(args.output or Path("out") / "bench" / spec_name)
    out_dir.mkdir(parents=True, exist_ok=True)
    load_before = os.getloadavg()
    name, scene_path, cycles_path = resolve_scene(args.scene, out_dir, args.cycles_scene)
    progress(f"scene {name}: {scene_path}")
    snap = load_scene(str(scene_path))
    notes: list[str] = []
    # None: the scene's own resolution, for Cycles and the bake alike (checked below).
    converged, conv, series = cycles_series(
        cycles_path, st["cycles_spp"], st["res"], out_dir / "cycles", st["converged_spp"],
        st["converged_time_limit"], progress)
    denoised = denoised_series(cycles_path, st["cycles_spp"], st["res"], out_dir / "cycles",
                               converged, st["cycles_denoise"], progress)
    if denoised["available"] is False:
        notes.append(f"Cycles with OpenImageDenoise: {denoised['note']}; speed ratios are "
                     f"against plain Cycles only")
    curves = curve_set(series, denoised)
    res = (converged.shape[1], converged.shape[0])
    try:
        ctx = create_context()
    except GLError as exc:
        raise CommandError(f"{exc}: the bench relights with GL, which needs OpenGL 4.3 "
                           f"(Mesa llvmpipe through EGL works)") from exc
    gl_renderer = ctx.info.get("GL_RENDERER")
    metric = args.metric
    levels = st["levels"]
    full = max(levels)
    base = BakeRun("base", st["spp"], args.shading_rate, args.half, args.light_samples,
                   shadow_device=getattr(args, "shadow_device", "auto"),
                   shadow_sampling=getattr(args, "shadow_sampling", "adaptive"))
    images = out_dir / "images"
    images.mkdir(exist_ok=True)
    session = None
    try:
        result, binfo = bake_run(snap, base, res, ctx, out_dir / "cache", progress)
        if (result.width, result.height) != res:
            raise CommandError(f"the bake is {result.width}x{result.height} but Cycles "
                               f"rendered {res[0]}x{res[1]}: pass --res WxH")
        session = open_session(out_dir / "cache", args.backend, ctx, base)
        shadow_device, shadow_note = session.shadow_device, session.backend_note
        first_s = first_render(session, levels)
        progress(f"session ({args.backend}, shadow rays on the {shadow_device.upper()}): "
                 f"first render of every level {first_s:.2f} s (traces every light's shadows)")
        edits = measure_edits(session, levels, st["edits"], converged,
                              reference_fn(result, session, ctx), images, progress,
                              edit_kinds=tuple(st["edit_kinds"]),
                              shading_samples=binfo["shading_samples"])
        session.release()
        session = None
        del result
        for rec in [edits[k] for k in ("one_light", "all_lights")] + [
                r for r in edits.get("kinds", {}).values() if not r.get("same_as")]:
            add_speed_ratios(rec, levels, curves, metric)
        notes += [f"edit kind {k}: skipped: {why}"
                  for k, why in edits.get("kinds_skipped", {}).items()]
        top = edits["one_light"][f"level{full}"]
        bake_vs = bake_vs_cycles(curves, top["vs_cycles"][metric], metric, binfo["bake_s"],
                                 first_s)
        from lightspeed.compiler.imageio import read_image

        write_image(str(images / f"heatmap_one_light_L{full}_vs_cycles.png"),
                    heatmap(read_image(str(images / f"one_light_L{full}.exr")), converged))
        sweep = run_sweep(st["sweep"], base, binfo, snap, res, ctx, args.backend,
                          out_dir / "cache", out_dir / "sweep", full, st["edits"], converged,
                          curves, metric, progress) if st["sweep"] else []
    finally:
        if session is not None:
            session.release()
        ctx.release()
    shutil.rmtree(out_dir / "sweep", ignore_errors=True)
    if not shadow_modes_supported() and "shadow-mode" in st["sweep"]:
        notes.append("shadow maps: Session has no shadow_mode yet; only ray-traced shadows "
                     "were measured")
    sr = top["speed_ratio"]
    headline = {"level": full, "time_s": top["median_ms"] / 1e3,
                "error": top["vs_cycles"][metric], "kind": sr["kind"], "ratio": sr["ratio"],
                "text": sr["text"], "cycles_time_s": sr["time_s"],
                "cycles_spp": sr["spp"], "estimate_ratio": sr.get("estimate_ratio"),
                "curve": sr["curve"], "by_curve": sr["by_curve"]}
    report: dict[str, Any] = {
        "command": "bench", "output": str(out_dir),
        "scene": {"name": name, "path": str(scene_path), "cycles_scene": str(cycles_path),
                  "summary": snap.summary()},
        "resolution": list(res), "metric": metric, "levels": levels, "backend": args.backend,
        "shadow_device": shadow_device, "backend_note": shadow_note,
        "shadow_sampling": base.shadow_sampling,
        "quick": bool(args.quick), "settings": {k: (list(v) if isinstance(v, tuple) else v)
                                                 for k, v in st.items()},
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                    "gl_renderer": gl_renderer, "load_before": list(load_before),
                    "load_after": list(os.getloadavg())},
        "cycles": {"converged": conv, "series": series, "denoised": denoised},
        "lightspeed": {"base": {"spp": base.spp, "shading_rate": base.shading_rate,
                                "half": base.half, "light_samples": base.light_samples},
                       "bake": binfo, "first_render_s": first_s, "edits": edits,
                       "bake_vs_cycles": bake_vs},
        "sweep": sweep, "headline": headline, "notes": notes,
        "total_s": progress.elapsed()}
    report["points"] = plot_points(report)
    report["pareto_front"] = pareto_front(report["points"], metric)
    report["pareto_labels"] = [f"{report['points'][i]['group']}:{report['points'][i]['label']}"
                               for i in report["pareto_front"]]
    report["verdicts"] = verdicts(report)
    report["edit_kind_summary"] = edit_kind_summary(report)
    return report
