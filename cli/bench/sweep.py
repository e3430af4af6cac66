"""The sweep of the quality knobs, one at a time from the base settings.

Shading rate, subpixel samples, shadow mode, shadow quality (light samples), half- vs
single-precision cache channels; for each value the bake time, cache bytes, full-level
one-light edit time and error against converged Cycles, with its speed ratio at equal
error against the faster Cycles curve.
"""

from __future__ import annotations

import copy
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..common import CommandError
from .bakes import BakeRun, bake_run, first_render, open_session, shadow_modes_supported
from .curves import METRICS, speed_ratio
from .edits import measure_edits
from .progress import Progress

if TYPE_CHECKING:  # numpy is imported where it is used: building the CLI parser stays light
    import numpy as np

#: The knobs ``--sweep`` takes, in the order they are swept.
KNOBS = ("shading-rate", "spp", "shadow-mode", "light-samples", "half")


def parse_sweep(specs: list[str] | None, no_sweep: bool, preset: dict[str, str]
                ) -> dict[str, list[str]]:
    """``--sweep KNOB[=V1,V2]`` (repeatable; ``all``) -> {knob: [values]} in KNOBS order."""
    if no_sweep:
        return {}
    if not specs:
        specs = list(preset)
    out: dict[str, list[str]] = {}
    for spec in specs:
        for part in ([spec] if "=" in spec else spec.split(",")):
            knob, _, vals = part.partition("=")
            knob = knob.strip().replace("_", "-")
            if knob == "all":
                out.update({k: preset[k].split(",") for k in KNOBS})
                continue
            if knob not in KNOBS:
                raise CommandError(f"--sweep {spec!r}: unknown knob '{knob}' (knobs: "
                                   f"{', '.join(KNOBS)}, all)")
            values = [v.strip() for v in (vals or preset[knob]).split(",") if v.strip()]
            if not values:
                raise CommandError(f"--sweep {spec!r}: no values")
            out[knob] = values
    return {k: out[k] for k in KNOBS if k in out}


def variant(base: BakeRun, knob: str, value: str) -> BakeRun | None:
    """The base run with one knob changed (None: the value is the base's own)."""
    v = copy.copy(base)
    try:
        if knob == "shading-rate":
            v.shading_rate = float(value)
        elif knob == "spp":
            v.spp = int(value)
        elif knob == "light-samples":
            v.light_samples = int(value)
        elif knob == "half":
            v.half = value.lower() in ("1", "true", "yes", "half", "on")
        elif knob == "shadow-mode":
            v.shadow_mode = None if value == "rays" else value
    except ValueError:
        raise CommandError(f"--sweep {knob}={value}: not a valid value") from None
    if (knob == "shading-rate" and v.shading_rate < 0) or (knob == "spp" and v.spp < 1) or \
            (knob == "light-samples" and v.light_samples < 1):
        raise CommandError(f"--sweep {knob}={value}: out of range")
    same = (v.spp, v.shading_rate, v.half, v.light_samples, v.shadow_mode) == \
           (base.spp, base.shading_rate, base.half, base.light_samples, base.shadow_mode)
    if knob == "light-samples" and base.light_samples is None:
        same = False  # the default (per light: lights.default_light_samples) is no single count
    v.label = f"{knob}={value}"
    return None if same else v


def run_sweep(knobs: dict[str, list[str]], base: BakeRun, base_info: dict[str, Any],
              snap: Any, res: tuple[int, int] | None, ctx: Any, backend: str,
              base_cache: Path, work: Path, levels_full: int, edits: int,
              converged: np.ndarray, curves: dict[str, list[dict]], metric: str,
              progress: Progress) -> list[dict[str, Any]]:
    """Each knob value from the base settings: bake, cache bytes, full-level time, error.

    ``curves``: the Cycles curves (:func:`lightspeed.cli.bench.curves.curve_set`) the
    speed ratios are taken against.
    """
    rows: list[dict[str, Any]] = []
    maps_ok = shadow_modes_supported()
    counts = ("bake_s", "cache_bytes", "shading_samples", "ifb_entries", "subpixel_samples")
    for knob, values in knobs.items():
        for value in values:
            v = variant(base, knob, value)
            if v is None:
                continue
            row: dict[str, Any] = {"knob": knob, "value": value, "label": v.label,
                                   "available": True}
            if knob == "shadow-mode" and v.shadow_mode is not None and not maps_ok:
                row.update(available=False, note="not available: this runtime's Session has "
                           "no shadow_mode parameter (shadow maps not built yet)")
                rows.append(row)
                progress(f"sweep {v.label}: {row['note']}")
                continue
            rebake = knob in ("shading-rate", "spp", "half")
            cache = base_cache
            if rebake:
                cache = work / v.label.replace("=", "_")
                _, info = bake_run(snap, v, res, ctx, cache, progress)
                row.update({k: info[k] for k in counts})
            else:
                row.update({k: base_info[k] for k in counts})
                row["bake_reused"] = True
            session = None
            try:
                session = open_session(cache, backend, ctx, v)
                row["first_render_s"] = first_render(session, [levels_full])
                meas = measure_edits(session, [levels_full], edits, converged, None, None,
                                     progress, kinds=("one_light",),
                                     shading_samples=row["shading_samples"])
            except Exception as exc:  # a knob value the runtime refuses: report it
                from lightspeed.runtime.session import NeedsRebake, SessionError

                # ImportError: a runtime part still being built (e.g. shadow maps)
                if not isinstance(exc, (SessionError, NeedsRebake, CommandError, TypeError,
                                        ValueError, ImportError, NotImplementedError)):
                    raise
                row.update(available=False, note=f"not available: {type(exc).__name__}: "
                                                 f"{exc}")
                progress(f"sweep {v.label}: {row['note']}")
                rows.append(row)
                continue
            finally:
                if session is not None:
                    session.release()
                if rebake:
                    shutil.rmtree(cache, ignore_errors=True)
            lv = meas["one_light"][f"level{levels_full}"]
            row["full_level_ms"] = lv["median_ms"]
            row["vs_cycles"] = lv["vs_cycles"]
            row.update({k: meas["one_light"][k] for k in ("rays_per_shading_sample",
                                                          "uncertain_share")})
            row["speed_ratio"] = speed_ratio(curves, lv["vs_cycles"][metric], metric,
                                             lv["median_ms"] / 1e3)
            row["speed_ratio_by_metric"] = {
                m: speed_ratio(curves, lv["vs_cycles"][m], m, lv["median_ms"] / 1e3)
                for m in METRICS}
            rows.append(row)
            progress(f"sweep {v.label}: full level {lv['median_ms']:.1f} ms, "
                     f"{metric} {lv['vs_cycles'][metric]:.4g}, speed ratio "
                     f"{row['speed_ratio']['text']} (vs {row['speed_ratio']['curve']})")
    return rows
