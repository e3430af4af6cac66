"""``lightspeed bench``: run time against error, Lightspeed against Cycles, in one run.

On one machine and in one process (Cycles in Blender subprocesses):

* **Cycles** (direct lighting, matched settings: :mod:`lightspeed.compiler.cycles`) at a
  series of sample counts and a converged render; each timed (``render_s``: Blender's
  render call, without process start and file load) and measured against the converged
  image.  Two time-against-error curves (:mod:`.curves`): ``plain`` and ``denoised``
  (the viewport's denoiser: OpenImageDenoise with albedo and normal passes;
  ``--cycles-denoise auto|on|off``, by default measured when the Blender build has it);
* **Lightspeed**: the bake (timed, cache bytes), then through one
  :class:`lightspeed.runtime.session.Session`, per refinement level, the time of a
  *one-light edit* (colour and energy of one light: the light cache holds the others) and
  of an *all-lights edit* (every light changes), each image measured against the
  converged Cycles image and against the in-house reference (``lightspeed reference``
  with the session's sampling: the two must agree to float precision) (:mod:`.edits`);
* with ``--edit-kinds``, the same rows for other kinds of one-light edit
  (:data:`EDIT_KINDS`: the key light's specular factor, a spot's blend, a point or an
  area light moved, an area light's size), each with its speed ratio at equal error;
  every edit kind also has its shadow work: rays per shading sample and the share of
  shading points adaptive sampling found uncertain;
* a **sweep** of the quality knobs (:mod:`.sweep`), one at a time from the base settings:
  shading rate, subpixel samples, shadow mode, shadow quality (light samples), half- vs
  single-precision cache channels; for each the bake time, cache bytes, full-level
  one-light edit time and error against converged Cycles.

Edits alternate between a changed light and the scene's own values; timings are the
median over every edit, errors are those of the images rendered after the edits that
restore the scene's values (what Cycles rendered).

The **speed ratio at equal error** of a Lightspeed point is the time Cycles needs to reach
the same error divided by the Lightspeed time, on the faster of the two Cycles curves at
that error (``curve`` in the JSON; each curve's own ratio in ``by_curve``).  On one
curve the time is interpolated log-log, taking Cycles' best error so far at each time.
Below a curve's lowest error (other than the converged render's, which is zero by
definition) it is a bound (``>= X``); above its highest (worse than one sample per pixel)
it is ``<= X``; the faster curve's bound combines both curves' (:func:`faster_time_at`).

Output in ``-o DIR`` (:mod:`.report`): ``bench.json``, ``bench.md`` (the tables),
``bench.png`` (log-log time against error, Pareto front marked; matplotlib, the ``bench``
extra), the Cycles and Lightspeed images and a heat map.  Progress goes to stderr.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..common import add_bake_arguments, add_light_samples_argument, emit
from ..demo import build_bundled_scene
from ..render import add_shadow_device_argument, add_shadow_sampling_argument
from .bakes import BakeRun, dir_bytes, shadow_modes_supported
from .curves import (CURVES, DENOISE_MODES, METRICS, curve_set, cycles_series,
                     cycles_time_at, denoised_series, faster_time_at, image_metrics,
                     ratio_at, speed_ratio)
from .edits import (EDIT_KINDS, MOVE_OFFSET, SHADOW_COUNTERS, add_speed_ratios,
                    edit_kind_summary, kind_edit, kind_record, measure_edits,
                    parse_edit_kinds, shadow_work, time_levels)
from .progress import Progress
from .report import (ONE_LIGHT_BAR, markdown, pareto_front, plot_points, verdicts,
                     write_outputs, write_plot)
from .run import PRESETS, resolve_scene, run_bench, settings
from .sweep import KNOBS, parse_sweep, run_sweep

__all__ = [
    "BakeRun", "CURVES", "DENOISE_MODES", "EDIT_KINDS", "KNOBS", "METRICS", "MOVE_OFFSET",
    "ONE_LIGHT_BAR", "PRESETS", "Progress", "SHADOW_COUNTERS", "add_arguments",
    "add_parser", "add_speed_ratios", "build_bundled_scene", "cmd_bench", "curve_set",
    "cycles_series", "cycles_time_at", "denoised_series", "dir_bytes", "edit_kind_summary",
    "faster_time_at", "image_metrics", "kind_edit", "kind_record", "markdown",
    "measure_edits", "pareto_front", "parse_edit_kinds", "parse_sweep", "plot_points",
    "ratio_at", "resolve_scene", "run_bench", "run_sweep", "settings",
    "shadow_modes_supported", "shadow_work", "speed_ratio", "time_levels", "verdicts",
    "write_outputs", "write_plot"]


def cmd_bench(args: argparse.Namespace) -> int:
    """``lightspeed bench SCENE``: run time against error (module docstring)."""
    progress = Progress(quiet=args.quiet)
    report = run_bench(args, progress)
    report["total_s"] = progress.elapsed()
    out_dir = Path(report["output"])
    text = write_outputs(report, out_dir)
    progress(f"wrote {out_dir / 'bench.json'}, {out_dir / 'bench.md'}"
             + (f", {report['plot']}" if report.get("plot") else ""))
    summary = "".join(f"\n{line}" for line in report.get("edit_kind_summary", []))
    emit(args, report, text + f"\n{report['verdicts'][0]}{summary}\n"
                               f"run time {report['total_s']:.1f} s")
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``lightspeed bench`` flags (every size is a flag; ``--quick`` presets them)."""
    full, quick = PRESETS["full"], PRESETS["quick"]
    p.add_argument("scene", help=".blend, USD, .lssnap, or a bundled scene name (demo, basic,"
                                 " ...)")
    p.add_argument("-o", "--output", help="output directory (default out/bench/<scene>)")
    p.add_argument("--quick", action="store_true",
                   help=f"a run that fits in about a minute: --res {quick['res']}, "
                        f"--cycles-spp {quick['cycles_spp']}, --converged-spp "
                        f"{quick['converged_spp']}, --spp {quick['spp']}, --edits "
                        f"{quick['edits']}, a small sweep (explicit flags win)")
    # The bake's flags from the schema (the preset fills in what is left None).
    add_bake_arguments(p, only=("resolution", "spp", "shading_rate", "half_channels"),
                       defaults={"spp": None},
                       shown={"spp": f"{full['spp']}, --quick {quick['spp']}",
                              "resolution": f"the scene's, --quick {quick['res']}"})
    p.add_argument("--cycles-spp", default=None,
                   help=f"Cycles sample counts (default {full['cycles_spp']})")
    p.add_argument("--cycles-denoise", choices=DENOISE_MODES, default="auto",
                   help="the second Cycles curve, denoised as the viewport does "
                        "(OpenImageDenoise, albedo and normal passes) at the same sample "
                        "counts: auto (default) when this Blender build has "
                        "OpenImageDenoise, on (an error without it), off")
    p.add_argument("--converged-spp", type=int, default=None,
                   help=f"samples of the converged Cycles render (default "
                        f"{full['converged_spp']})")
    p.add_argument("--converged-time-limit", type=float, default=None,
                   help=f"seconds: stop the converged render early (default "
                        f"{full['converged_time_limit']:g}; 0: none)")
    add_light_samples_argument(p)
    p.add_argument("--edits", type=int, default=None,
                   help=f"timed edit pairs (change, restore) per measurement, median "
                        f"(default {full['edits']})")
    p.add_argument("--levels", default="0,1,2,3", help="refinement levels, in order")
    p.add_argument("--sweep", action="append", default=None, metavar="KNOB[=V1,V2]",
                   help=f"knobs to sweep, one at a time (repeatable; {', '.join(KNOBS)}, all;"
                        f" default: all, with the preset's values)")
    p.add_argument("--no-sweep", action="store_true", help="no sweep")
    p.add_argument("--edit-kinds", default=None, metavar="KIND[,KIND]",
                   help=f"one-light edit kinds to time per level, each with its speed ratio "
                        f"at equal error ({', '.join(EDIT_KINDS)}, all; default "
                        f"color_energy, the one-light row)")
    p.add_argument("--metric", choices=METRICS, default="mean_8bit_pct",
                   help="error for the plot and the headline speed ratios (both are in the "
                        "JSON and the table); default mean_8bit_pct: rmse is dominated by "
                        "the few over-range highlight pixels")
    p.add_argument("--backend", choices=("gl", "numpy"), default="gl",
                   help="relighting backend")
    add_shadow_device_argument(p)
    add_shadow_sampling_argument(p)
    p.add_argument("--cycles-scene", default=None,
                   help="the .blend/USD Cycles renders (needed for a .lssnap SCENE)")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def add_parser(sub: argparse._SubParsersAction, parents: list[argparse.ArgumentParser]) -> None:
    """Register ``lightspeed bench``."""
    s = sub.add_parser("bench", parents=parents, help="run time against error")
    add_arguments(s)
    s.set_defaults(func=cmd_bench)
