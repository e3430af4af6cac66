"""The bench's outputs: time-against-error points and Pareto front, the bars' verdicts,
the Markdown tables, the log-log plot and ``bench.json``."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

from .curves import CURVES, METRICS
from .edits import ratio_words

ONE_LIGHT_BAR = 100.0  # DESIGN.md section 5: full refinement >= 100x faster than Cycles
#: Plot style per point group: colour, marker, legend.
_STYLE = {"cycles": ("C0", "o", "Cycles (spp)"),
          "cycles_denoised": ("C4", "v", "Cycles + OpenImageDenoise (spp)"),
          "one_light": ("C3", "s", "one-light edit"),
          "all_lights": ("C1", "^", "all-lights edit"), "sweep": ("C2", "D", "sweep (full)"),
          "reference": ("C7", "x", "in-house reference")}
#: Groups drawn as lines (curves), the others as points.
_LINES = ("cycles", "cycles_denoised", "one_light", "all_lights")


def pareto_front(points: list[dict[str, Any]], metric: str) -> list[int]:
    """Indices of the points no other point beats in both time and error (by time)."""
    idx = sorted((i for i, p in enumerate(points) if p["time_s"] > 0 and p[metric] > 0),
                 key=lambda i: (points[i]["time_s"], points[i][metric]))
    front, best = [], math.inf
    for i in idx:
        if points[i][metric] < best:
            front.append(i)
            best = points[i][metric]
    return front


def plot_points(report: dict[str, Any]) -> list[dict[str, Any]]:
    """Every (time, error) point of the run: both Cycles curves, Lightspeed levels, sweep,
    reference."""
    pts: list[dict[str, Any]] = []
    for c in report["cycles"]["series"]:
        pts.append({"group": "cycles", "label": f"{c['spp']} spp", "time_s": c["render_s"],
                    **{m: c[m] for m in METRICS}})
    for c in report["cycles"].get("denoised", {}).get("series", []):
        pts.append({"group": "cycles_denoised", "label": f"{c['spp']} spp dn",
                    "time_s": c["render_s"], **{m: c[m] for m in METRICS}})
    ls = report["lightspeed"]
    for kind in ("one_light", "all_lights"):
        for lv in report["levels"]:
            rec = ls["edits"][kind][f"level{lv}"]
            pts.append({"group": kind, "label": f"L{lv}", "time_s": rec["median_ms"] / 1e3,
                        **{m: rec["vs_cycles"][m] for m in METRICS}})
    for row in report.get("sweep", []):
        if row.get("available") and "vs_cycles" in row:
            pts.append({"group": "sweep", "label": row["label"],
                        "time_s": row["full_level_ms"] / 1e3,
                        **{m: row["vs_cycles"][m] for m in METRICS}})
    if "reference_s" in ls["edits"]:
        e = ls["edits"]
        pts.append({"group": "reference", "label": "reference", "time_s": e["reference_s"],
                    **{m: e["reference_vs_cycles"][m] for m in METRICS}})
    return pts


def write_plot(report: dict[str, Any], path: Path) -> str | None:
    """The log-log plot of time against error; returns a note when it cannot be drawn."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return "matplotlib is not installed (pip install 'lightspeed[bench]'): no plot"
    metric = report["metric"]
    pts = report["points"]
    front = set(report["pareto_front"])
    fig, ax = plt.subplots(figsize=(8, 5.5), dpi=110)
    for group, (col, mk, name) in _STYLE.items():
        g = [p for p in pts if p["group"] == group and p["time_s"] > 0 and p[metric] > 0]
        if not g:
            continue
        ax.plot([p["time_s"] for p in g], [p[metric] for p in g], marker=mk, color=col,
                linestyle="-" if group in _LINES else "none", label=name, alpha=0.85)
        for p in g:
            ax.annotate(p["label"], (p["time_s"], p[metric]), fontsize=7,
                        xytext=(4, 3), textcoords="offset points")
    fp = [pts[i] for i in report["pareto_front"]]
    if fp:
        xs = [p["time_s"] for p in fp]
        ys = [p[metric] for p in fp]
        ax.step(xs, ys, where="post", color="k", linestyle="--", linewidth=1,
                label="Pareto front")
        ax.scatter(xs, ys, s=140, facecolors="none", edgecolors="k", linewidths=1.2)
    full = report["headline"]
    if full.get("ratio"):
        t_ls, e = full["time_s"], full["error"]
        t_c = full["cycles_time_s"]
        ax.annotate("", xy=(t_ls, e), xytext=(t_c, e),
                    arrowprops={"arrowstyle": "<->", "color": "C3", "lw": 1})
        ax.text(math.sqrt(t_ls * t_c), e * 0.94,
                f"{full['text']}x at equal error (vs {full.get('curve')} Cycles)",
                color="C3", ha="center", va="top", fontsize=8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("time (s): Cycles render / Lightspeed edit-to-image")
    ax.set_ylabel(f"{metric} vs converged Cycles")
    ax.set_title(f"{report['scene']['name']} {report['resolution'][0]}x"
                 f"{report['resolution'][1]}: time against error ({len(front)} on the front)",
                 fontsize=10)
    ax.grid(True, which="both", alpha=0.25)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, format="png")
    plt.close(fig)
    os.replace(tmp, path)
    return None


def _f(x: Any, fmt: str = ".3g") -> str:
    return "-" if x is None else format(x, fmt)


def _by_curve(ratio: dict[str, Any], curve: str) -> str:
    """One curve's ratio text of a speed ratio (``n/a`` when that curve is not measured)."""
    return ratio.get("by_curve", {}).get(curve, {}).get("text", "n/a")


def _ratio_cells(ratio: dict[str, Any], other: dict[str, Any]) -> str:
    """``curve | ratio | vs plain | vs denoised | ratio (other metric)`` cells."""
    return (f"{ratio.get('curve') or '-'} | {ratio['text']} | "
            + " | ".join(_by_curve(ratio, c) for c in CURVES) + f" | {other['text']}")


def _ratio_head(metric: str, other: str) -> tuple[str, str]:
    """Header cells (and their alignment) of :func:`_ratio_cells`."""
    return (f"curve | speed ratio ({metric}) | vs plain | vs denoised | "
            f"speed ratio ({other})", "--- | ---: | ---: | ---: | ---:")


def _edit_head(metric: str, other: str) -> list[str]:
    """The header of a Markdown table of edit rows (:func:`_edit_row`)."""
    head, align = _ratio_head(metric, other)
    return ["| edit | level | ms | cumulative ms | rmse | mean_8bit_pct | p99_8bit_pct | "
            f"max_rel vs reference | Cycles s at equal {metric} | Cycles spp | {head} |",
            f"| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | {align} |"]


def _edit_row(name: str, lv: int, rec: dict[str, Any], other: str) -> str:
    """One Markdown row of an edit measurement at one level."""
    sr = rec["speed_ratio"]
    vr = rec.get("vs_reference", {})
    return (f"| {name} | {lv} | {rec['median_ms']:.2f} | "
            f"{rec['cumulative_median_ms']:.2f} | {rec['vs_cycles']['rmse']:.4g} | "
            f"{rec['vs_cycles']['mean_8bit_pct']:.3g} | "
            f"{rec['vs_cycles']['p99_8bit_pct']:.3g} | {_f(vr.get('max_rel'))} | "
            f"{_f(sr['time_s'])} | {_f(sr['spp'], '.0f')} | "
            f"{_ratio_cells(sr, rec['speed_ratio_by_metric'][other])} |")


def _series_table(series: list[dict[str, Any]]) -> list[str]:
    """A Markdown table of one Cycles curve."""
    lines = ["| spp | render s | rmse | mean_8bit_pct | p99_8bit_pct |",
             "| ---: | ---: | ---: | ---: | ---: |"]
    for c in series:
        lines.append(f"| {c['spp']} | {c['render_s']:.3f} | {c['rmse']:.4g} | "
                     f"{c['mean_8bit_pct']:.3g} | {c['p99_8bit_pct']:.3g} |")
    return lines


def _denoised_section(den: dict[str, Any]) -> list[str]:
    """The denoised Cycles curve's table, or the line saying why there is none."""
    if not den.get("used"):
        return ["", f"Cycles with a denoiser: {den.get('note') or 'not measured'}."]
    st = den.get("settings") or {}
    how = ", ".join(f"{k} {v}" for k, v in st.items())
    return ["", "## Cycles denoised (the viewport's denoiser: OpenImageDenoise, albedo and "
            "normal passes; same samples and seed; render s includes denoising)", "",
            f"Settings: {how}.", "", *_series_table(den["series"])]


def _shadow_work_table(report: dict[str, Any]) -> list[str]:
    """Rays per shading sample and uncertain share per measured edit kind."""
    e = report["lightspeed"]["edits"]
    rows = [("one_light", e["light"], e["one_light"]),
            ("all_lights", "every light", e["all_lights"])]
    rows += [(kind, rec["light"], rec) for kind, rec in e.get("kinds", {}).items()
             if not rec.get("same_as")]
    lines = ["", "## Shadow work per edit kind (per timed edit, every level rendered in "
             "order; mean over the edits)", "",
             "| edit | light | shadow passes per edit | rays per shading sample | "
             "uncertain share |", "| --- | --- | ---: | ---: | ---: |"]
    for kind, light, rec in rows:
        passes = rec.get("shadow_passes_per_edit") or []
        lines.append(f"| {kind} | {light} | "
                     f"{_f(sum(passes) / len(passes) if passes else None)} | "
                     f"{_f(rec.get('rays_per_shading_sample'))} | "
                     f"{_f(rec.get('uncertain_share'))} |")
    return lines


def markdown(report: dict[str, Any]) -> str:
    """The bench's tables (what ``bench.md`` holds and the command prints)."""
    metric = report["metric"]
    res = report["resolution"]
    sc = report["scene"]
    mach = report["machine"]
    cyc = report["cycles"]
    ls = report["lightspeed"]
    conv = cyc["converged"]
    limit = f", time limit {conv['time_limit_s']:g} s" if conv["time_limit_s"] else ""
    reps = ls["edits"]["one_light"]["repeats"]
    other = next(m for m in METRICS if m != metric)
    lines = [f"# lightspeed bench: {sc['name']} at {res[0]}x{res[1]}", "",
             f"Machine: {mach['cpus']} CPUs, GL {mach['gl_renderer']}, backend "
             f"{report['backend']}, shadow rays on the "
             f"{str(report.get('shadow_device', 'gpu')).upper()}; load average "
             f"{_f(mach['load_before'][0], '.2f')} before, "
             f"{_f(mach['load_after'][0], '.2f')} after; run {report['total_s']:.1f} s.  "
             f"Error: against converged Cycles ({conv['spp']} spp{limit}, "
             f"{conv['render_s']:.1f} s); the speed ratios use `{metric}`, each against "
             f"the faster Cycles curve at equal error (`curve`; `vs plain` and `vs "
             f"denoised` give each curve's).", "",
             "## Cycles (direct lighting, matched settings)", "",
             *_series_table(cyc["series"])]
    lines += _denoised_section(cyc.get("denoised", {}))
    b = ls["bake"]
    lines += ["", f"## Lightspeed (bake {ls['base']['spp']} spp, shading rate "
              f"{ls['base']['shading_rate']:g}, light samples "
              f"{ls['base']['light_samples'] or 'default'}; {reps} edits, median)", "",
              *_edit_head(metric, other)]
    for kind in ("one_light", "all_lights"):
        name = f"one light ({ls['edits']['light']})" if kind == "one_light" else "all lights"
        lines += [_edit_row(name, lv, ls["edits"][kind][f"level{lv}"], other)
                  for lv in report["levels"]]
    e = ls["edits"]
    if "reference_s" in e:
        rv = e["reference_vs_cycles"]
        lines.append(f"| reference (full shading) | - | {e['reference_s'] * 1e3:.0f} | - | "
                     f"{rv['rmse']:.4g} | {rv['mean_8bit_pct']:.3g} | {rv['p99_8bit_pct']:.3g}"
                     f" | 0 | - | - | - | - | - | - | - |")
    kinds = report["settings"].get("edit_kinds", [])
    if kinds:
        # color_energy is the one-light row above: not repeated.
        rows = [_edit_row(f"{kind} ({e['kinds'][kind]['light']})", lv,
                          e["kinds"][kind][f"level{lv}"], other)
                for kind in kinds if kind in e.get("kinds", {})
                and not e["kinds"][kind].get("same_as") for lv in report["levels"]]
        lines += ["", "## One-light edits by kind (`--edit-kinds`)", ""]
        lines += [*_edit_head(metric, other), *rows, ""] if rows else []
        lines += [f"* {line}" for line in report.get("edit_kind_summary", [])]
    lines += _shadow_work_table(report)
    bb = ls["bake_vs_cycles"]
    lines += ["", f"Bake: {b['bake_s']:.2f} s (+ {b['write_s']:.2f} s write; first render, "
              f"every light's shadows: {ls['first_render_s']:.2f} s), cache "
              f"{b['cache_bytes'] / 2**20:.2f} MiB, {b['shading_samples']} shading samples, "
              f"{b['ifb_entries']} IFB entries for {b['subpixel_samples']} subpixel samples.  "
              f"Cycles at the full level's error: {_f(bb['cycles_time_s'])} s "
              f"({bb['kind']}, {bb.get('curve') or 'no'} curve); bake / that = "
              f"{_f(bb['ratio'])}."]
    if report.get("sweep"):
        head, align = _ratio_head(metric, other)
        lines += ["", "## Sweep (one knob at a time from the base settings; full level, "
                  "one-light edit)", "",
                  "| knob | bake s | cache MiB | shading samples | full-level ms | rmse | "
                  f"mean_8bit_pct | {head} | note |",
                  f"| --- | ---: | ---: | ---: | ---: | ---: | ---: | {align} | --- |"]
        for row in report["sweep"]:
            if not row.get("available"):
                lines.append(f"| {row['label']} | - | - | - | - | - | - | - | - | - | - | - | "
                             f"{row.get('note', '')} |")
                continue
            vc = row["vs_cycles"]
            lines.append(f"| {row['label']} | {row['bake_s']:.2f}"
                         f"{' (base)' if row.get('bake_reused') else ''} | "
                         f"{row['cache_bytes'] / 2**20:.2f} | {row['shading_samples']} | "
                         f"{row['full_level_ms']:.2f} | {vc['rmse']:.4g} | "
                         f"{vc['mean_8bit_pct']:.3g} | "
                         f"{_ratio_cells(row['speed_ratio'], row['speed_ratio_by_metric'][other])}"
                         f" | |")
    pays = report.get("lightspeed", {}).get("bake", {}).get("pays_for")
    if pays:
        from lightspeed.compiler.bake.needs import format_report

        lines += ["", "## What the scene pays for (the base bake)", "", "```"]
        lines += format_report(pays) + ["```"]
    lines += ["", "## Bars (DESIGN.md section 5)", ""]
    lines += [f"* {v}" for v in report["verdicts"]]
    notes = report.get("notes") or []
    if notes:
        lines += [""] + [f"* note: {n}" for n in notes]
    return "\n".join(lines) + "\n"


def verdicts(report: dict[str, Any]) -> list[str]:
    """The bars this run measures, each with its figure and verdict."""
    h = report["headline"]
    out = []
    kind_word = {"interpolated": "interpolated", "lower_bound":
                 "a lower bound: Lightspeed's error is below every Cycles point but the "
                 "converged one", "upper_bound": "an upper bound: Lightspeed's error is above "
                 "Cycles' first point", "none": "no Cycles points"}[h["kind"]]
    if h["ratio"] is None:
        verdict = "not measured"
    elif h["ratio"] >= ONE_LIGHT_BAR:
        verdict = "met"
    elif h["kind"] == "lower_bound":
        verdict = "undetermined (the bound is below the bar; add Cycles sample counts)"
    else:
        verdict = "NOT met"
    est = f"; extrapolated estimate {h['estimate_ratio']:.3g}x" if h.get("estimate_ratio") \
        else ""
    out.append(f"speed ratio at equal error ({report['metric']}), one-light edit at full "
               f"refinement (level {h['level']}, {h['time_s'] * 1e3:.2f} ms, {report['metric']} "
               f"{h['error']:.4g}) vs Cycles: {h['text']}x ({kind_word}{est}; "
               f"{ratio_words(h)}); bar >= {ONE_LIGHT_BAR:g}x: {verdict}")
    bb = report["lightspeed"]["bake_vs_cycles"]
    if bb["ratio"] is None:
        bv = "not measured"
    elif bb["kind"] == "lower_bound":
        bv = "met" if bb["ratio"] <= 1 else "undetermined (Cycles needs more than its last " \
                                            "point)"
    elif bb["kind"] == "upper_bound":
        bv = "NOT met" if bb["ratio"] > 1 else "undetermined"
    else:
        bv = "met" if bb["ratio"] <= 1 else "NOT met"
    out.append(f"bake time {report['lightspeed']['bake']['bake_s']:.2f} s vs one Cycles render "
               f"at the full level's error ({_f(bb['cycles_time_s'])} s, {bb['kind']}, "
               f"{bb.get('curve') or 'no'} curve): ratio {_f(bb['ratio'])}; bar <= 1: {bv}")
    rv = report["lightspeed"]["edits"]["one_light"][f"level{h['level']}"].get("vs_reference")
    if rv:
        ok = rv["max_rel"] <= 1e-4
        out.append(f"preview vs in-house reference, same settings: max_abs {rv['max_abs']:.3g} "
                   f"= {rv['max_rel']:.3g} x image max; bar <= 1e-4: "
                   f"{'met' if ok else 'NOT met'}")
    vc = report["lightspeed"]["edits"]["one_light"][f"level{h['level']}"]["vs_cycles"]
    ok = vc["mean_8bit_pct"] <= 0.5 and vc["p99_8bit_pct"] <= 3
    out.append(f"preview vs converged Cycles: mean_8bit_pct {vc['mean_8bit_pct']:.3g} (<= 0.5),"
               f" p99_8bit_pct {vc['p99_8bit_pct']:.3g} (<= 3): {'met' if ok else 'NOT met'}")
    return out


def write_json(report: dict[str, Any], out_dir: Path) -> None:
    """``bench.json`` in ``out_dir``, written atomically."""
    tmp = out_dir / "bench.json.tmp"
    tmp.write_text(json.dumps(report, indent=1, default=str))
    os.replace(tmp, out_dir / "bench.json")


def write_outputs(report: dict[str, Any], out_dir: Path) -> str:
    """bench.json, bench.md and bench.png in ``out_dir``; returns the Markdown."""
    write_json(report, out_dir)  # first: the figures survive a failing plot
    plot = out_dir / "bench.png"
    note = write_plot(report, plot)
    if note:
        report["notes"].append(note)
    else:
        report["plot"] = str(plot)
    text = markdown(report)
    (out_dir / "bench.md").write_text(text)
    write_json(report, out_dir)
    return text
