"""``lightspeed info``: statistics of a cache directory."""

from __future__ import annotations

import argparse

from .common import EXIT_OK, CommandError, emit


def cmd_info(args: argparse.Namespace) -> int:
    """Statistics of a cache: compression (Figures 5, 10), what the scene needs, timings
    and, where the bake recorded them, time and memory per stage."""
    from lightspeed.compiler.bake.cache import CacheError, read_manifest

    try:
        m = read_manifest(args.cache)
    except CacheError as exc:
        raise CommandError(str(exc)) from exc
    st = m.get("stats", {})
    lines = [f"cache {args.cache}: {st.get('resolution')}, scene {m['scene_hash'][:12]}, "
             f"options {m['options_hash'][:12]}",
             f"  subpixel samples {st.get('subpixel_samples')} -> IFB entries "
             f"{st.get('ifb_entries')} ({st.get('entries_per_subpixel', 0):.3f} per subpixel; "
             f"{st.get('ifb_entries_pruned', 0)} pruned, a pixel moved "
             f"<= {st.get('ifb_pruned_max_fraction', 0.0):.2e} of its weight)",
             f"  shading samples diced {st.get('shading_samples_diced')} -> kept "
             f"{st.get('shading_samples_kept')}",
             "  material                 samples  dynamic  varying  unique  ops(static/dyn)"]
    from lightspeed.compiler.bake.detail import REASONS

    detail = st.get("detail") or {}  # content-adaptive dicing (issue #14)
    refined = {name: "  refined " + ", ".join(
        f"{100 * dm.get(f'refined_{r}', 0.0):.0f}% {r}" for r in REASONS)
        + f" of {dm['micro_polygons']} micro-polygons"
        for name, dm in detail.get("materials", {}).items()}
    for name, ms in st.get("materials", {}).items():
        lines.append(f"  {name[:24]:24} {ms['samples']:8d} {ms['channels_dynamic']:8d} "
                     f"{ms['channels_varying']:8d} {ms['channels_unique']:7d}  "
                     f"{ms['ops_static']}/{ms['ops_dynamic']}{refined.get(name, '')}")
    if detail:
        lines.append(f"  detail tolerance {detail['tolerance']:g}: {detail['hits_refined']} of "
                     f"{detail['hits']} hits refined, {detail['hits_finer']} on finer "
                     f"micro-vertices, {detail['evaluated_points']} points evaluated")
        if "refined" in detail:  # micro-triangles per reason (caches before: none)
            lines.append("  micro-polygons refined: " + ", ".join(
                f"{n} {r}" for r, n in detail["refined"].items())
                + f" ({detail.get('probe_rays', 0)} contact probe rays)")
    adaptive = st.get("adaptive")  # adaptive antialiasing (caches before it: none)
    if adaptive:
        lines.append(f"  edge samples {adaptive['spp']}: {adaptive['pixels']} pixels "
                     f"({100 * adaptive['share']:.1f}%; {adaptive['edges']} silhouettes, "
                     f"{adaptive['detail']} texture edges or highlights)")
    needs = m.get("needs", {})
    lines.append("  needs: " + ", ".join(f"{k}={v}" for k, v in needs.items() if k != "report"))
    if "report" in needs:  # what the scene needed, pass by pass, and what it cost
        from lightspeed.compiler.bake.needs import format_report

        lines += format_report(needs["report"])
    lines.append("  timings: " + ", ".join(f"{k}={v:.3f}" for k, v in m.get("timings", {})
                                           .items()))
    if st.get("profile"):  # time and memory per stage (caches before it have none)
        from lightspeed.compiler.stats import format_profile

        lines += format_profile(st["profile"])
    here = shadow_device_here()
    lines.append(f"  relighting here: {here['note']}")
    emit(args, {"command": "info", "cache": args.cache, **m, "here": here},
         "\n".join(lines))
    return EXIT_OK


def shadow_device_here() -> dict:
    """Where a session on this machine would trace shadow rays (``--shadow-device auto``)
    and why: ``{"shadow_device", "note", "gl_renderer"}``."""
    from lightspeed.compiler.gl_context import GLError, create_context
    from lightspeed.runtime.gl_device import (cpu_tracer_name, gl_renderer,
                                              resolve_shadow_device)

    try:
        ctx = create_context()
    except GLError as exc:
        return {"shadow_device": "cpu", "gl_renderer": None,
                "note": f"no OpenGL 4.3 context ({exc}): the numpy backend, shadow rays "
                        f"through {cpu_tracer_name()}"}
    try:
        dev = resolve_shadow_device("auto", ctx)
        return {"shadow_device": dev.device, "note": dev.note, "gl_renderer": gl_renderer(ctx)}
    finally:
        ctx.release()


def add_parser(sub: argparse._SubParsersAction, parents: list[argparse.ArgumentParser]) -> None:
    """Register ``lightspeed info``."""
    s = sub.add_parser("info", parents=parents, help="cache statistics")
    s.add_argument("cache")
    s.set_defaults(func=cmd_info)
