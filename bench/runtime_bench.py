"""Benchmark: relighting latency per refinement level, and memory, GL against numpy.

    python bench/runtime_bench.py [--scene PATH] [--res 960x540,320x180] [--spp 4]
        [--shading-rate 1] [--levels 0,1,2,3] [--backends gl,numpy] [--light NAME]
        [--repeats 5] [--move-repeats 2] [--numpy-repeats 2] [--numpy-move-repeats 1]
        [--dynamic "Mat.Node.Input" --dynamic-value V] [--light-samples N] [-o bench_out]

For the scene (default: the bundled demo scene, built into ``OUT/demo.blend``) at each
``--res`` (default 960x540 and 320x180, the test scenes' size), bakes once, writes the
cache, then for each backend opens a :class:`lightspeed.runtime.session.Session` and
times ``session.render(level)`` (wall clock: what it takes until the image is in a numpy
array) for each level of ``--levels``, rendered in order after each edit as
``Session.refine`` does:

* ``one_light``: colour and energy of ``--light`` (default ``Key``, else the first
  light): no shadow work, only the edited light is shaded (the light cache holds the
  others);
* ``one_light_move``: ``--light`` moves: its shadows are traced again, for every
  shading sample, by the first level rendered after the move;
* ``all_lights``: the energy of every light changes: the light cache rebuilds;
* ``material``: the editable material input ``--dynamic`` changes (default for the
  demo scene: ``AppleSkin.Principled BSDF.Roughness``): every light is shaded again.

Each figure is the median (and max) of N repeats after a warm-up render of every level
(``first_render_s``: traces every light's shadows) and, except for moves, one warm-up
edit of the same kind (``first_edit``: the light cache changes what it holds).  Memory: the cache's bytes on disk,
the GL buffers' bytes (``GLBackend.gpu_bytes``, from the array sizes; on llvmpipe they
live in the process), and the process RSS: ``/proc/self/status`` before the session
opens and after its edits, and the ``resource.getrusage`` peak (which the bake sets).  Writes ``OUT/runtime_bench.json`` and
``OUT/runtime_bench.md``; prints the table.  The numpy backend traces shadows on the CPU
(minutes at 960x540): ``--numpy-move-repeats`` and ``--numpy-repeats`` keep it short.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from lightspeed.cli.bench import dir_bytes, time_levels
from lightspeed.cli.common import add_light_samples_argument, parse_res
from lightspeed.cli.demo import build_demo_blend
from lightspeed.compiler.bake.baker import BakeOptions, bake
from lightspeed.compiler.bake.cache_io import write_bake
from lightspeed.compiler.gl_context import create_context
from lightspeed.compiler.blendfile import load_scene
from lightspeed.compiler.lights import light_instance
from lightspeed.runtime.session import Session

DEMO_DYNAMIC = "AppleSkin.Principled BSDF.Roughness"
FRAME_S = 1.0 / 30.0


def _rss_mib() -> dict[str, float]:
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux
    now = None
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                now = float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return {"rss_peak_mib": peak, "rss_now_mib": now}


def _parse_value(text: str) -> Any:
    parts = [p.strip() for p in text.split(",")]
    return float(parts[0]) if len(parts) == 1 else tuple(float(p) for p in parts)


def bench_backend(cache: str, backend: str, ctx: Any, args: argparse.Namespace,
                  levels: list[int], dynamic: str | None) -> dict[str, Any]:
    """Every edit kind through one session of ``backend``."""
    numpy = backend == "numpy"
    reps = args.numpy_repeats if numpy else args.repeats
    move_reps = args.numpy_move_repeats if numpy else args.move_repeats
    rss_before = _rss_mib()["rss_now_mib"]
    t0 = time.perf_counter()
    s = Session(cache, backend=backend, ctx=ctx if backend == "gl" else None,
                light_samples=args.light_samples)
    out: dict[str, Any] = {"backend": backend, "open_s": time.perf_counter() - t0}
    try:
        names = [n for n in s.lights if n != "World"]
        light = args.light or ("Key" if "Key" in names else names[0])
        lt0 = s.light(light)
        out["light"] = {"name": light, "type": lt0.type,
                        "samples": light_instance(lt0, args.light_samples).samples}
        t0 = time.perf_counter()
        for lv in levels:
            s.render(lv)
        out["first_render_s"] = time.perf_counter() - t0
        print(f"  {backend}: first render (every light's shadows) "
              f"{out['first_render_s']:.2f} s", file=sys.stderr)
        e0, c0 = lt0.energy, np.asarray(lt0.color, dtype=np.float64)
        loc0 = np.asarray(lt0.matrix_world, dtype=np.float64)[:3, 3].copy()

        def recolour(r: int) -> None:
            f = 0.7 + 0.1 * (r % 5)
            s.set_light(light, energy=e0 * f, color=tuple(c0 * (0.8 + 0.05 * (r % 3))))

        def move(r: int) -> None:
            s.set_light(light, location=tuple(loc0 + np.array([0.05 * (r + 1), 0.0, 0.0])))

        energies = {n: s.light(n).energy for n in names}

        def every_light(r: int) -> None:
            for n in names:
                s.set_light(n, energy=energies[n] * (0.9 + 0.05 * (r % 4)))

        edits = {"one_light": (recolour, reps, True),
                 "one_light_move": (move, move_reps, False),
                 "all_lights": (every_light, reps, True)}
        if dynamic:
            vals = ([_parse_value(args.dynamic_value)] if args.dynamic_value else
                    [0.15, 0.45])

            def material(r: int) -> None:
                v = vals[r % len(vals)]
                if len(vals) == 1 and isinstance(v, float):  # alternate around the value
                    v = v * (1.0 + 0.1 * (r % 2))
                s.set_material_input(dynamic, v)

            edits["material"] = (material, reps, True)
        for name, (edit, n, warmup) in edits.items():
            if n <= 0:
                continue
            t0 = time.perf_counter()
            out[name] = time_levels(s, edit, levels, n, warmup)
            print(f"  {backend}: {name} x{n}: " + ", ".join(
                f"L{lv} {out[name][f'level{lv}']['median_ms']:.1f} ms" for lv in levels)
                + f" ({time.perf_counter() - t0:.1f} s)", file=sys.stderr)
        gl = getattr(s, "_gl", None)  # the bench may look inside: sizes of the GL buffers
        out["gpu_bytes"] = gl.gpu_bytes() if gl is not None else None
        out["stats"] = dict(s.stats)
        out["memory"] = {**_rss_mib(), "rss_before_session_mib": rss_before}
    finally:
        s.release()
    return out


def run(args: argparse.Namespace) -> dict[str, Any]:
    out_dir = Path(args.output)
    out_dir.mkdir(parents=True, exist_ok=True)
    scene_path = Path(args.scene) if args.scene else build_demo_blend(out_dir)
    dynamic = args.dynamic if args.dynamic is not None else (
        None if args.scene else DEMO_DYNAMIC)
    dynamic = dynamic or None
    levels = [int(x) for x in args.levels.split(",")]
    backends = [b.strip() for b in args.backends.split(",") if b.strip()]
    snap = load_scene(str(scene_path))
    ctx = create_context()
    report: dict[str, Any] = {
        "scene": str(scene_path), "spp": args.spp, "shading_rate": args.shading_rate,
        "levels": levels, "dynamic": dynamic, "light_samples": args.light_samples,
        "device": ctx.info.get("GL_RENDERER"), "cpus": os.cpu_count(), "runs": []}
    try:
        for res_text in args.res.split(","):
            res = parse_res(res_text.strip())
            print(f"bench: {res[0]}x{res[1]}: baking ...", file=sys.stderr)
            t0 = time.perf_counter()
            result = bake(snap, BakeOptions(spp=args.spp, shading_rate=args.shading_rate,
                                            resolution=res,
                                            dynamic=(dynamic,) if dynamic else ()),
                          ctx=ctx)
            bake_s = time.perf_counter() - t0
            cache = out_dir / f"cache_{res[0]}x{res[1]}"
            write_bake(result, str(cache))
            st = result.stats()
            entry: dict[str, Any] = {
                "resolution": list(res), "bake_s": bake_s, "bake_timings": result.timings,
                "shading_samples": st["shading_samples_kept"],
                "ifb_entries": st["ifb_entries"], "cache_bytes": dir_bytes(cache),
                "backends": {}}
            print(f"bench: baked in {bake_s:.1f} s: {st['shading_samples_kept']} samples, "
                  f"{st['ifb_entries']} IFB entries, cache {entry['cache_bytes'] / 2**20:.1f}"
                  f" MiB", file=sys.stderr)
            del result
            for backend in backends:
                entry["backends"][backend] = bench_backend(str(cache), backend, ctx, args,
                                                           levels, dynamic)
            report["runs"].append(entry)
            _write(out_dir, report)  # partial results survive an interrupted run
    finally:
        ctx.release()
    return report


def _fmt(x: Any) -> str:
    return "-" if x is None else f"{x:.1f}"


def markdown(report: dict[str, Any]) -> str:
    """The latency and memory tables."""
    levels = report["levels"]
    lines = [f"# Runtime benchmark: {report['scene']}", "",
             f"Device: {report['device']}, {report['cpus']} CPUs; bake {report['spp']} spp, "
             f"shading rate {report['shading_rate']}; editable input: "
             f"{report['dynamic'] or 'none'}.  Wall-clock ms of `Session.render(level)` "
             f"after the edit, median (max) of the repeats; levels rendered in order.", "",
             "| resolution | backend | edit | repeats | "
             + " | ".join(f"level {lv} ms" for lv in levels) + " |",
             "| --- | --- | --- | ---: | " + " | ".join("---:" for _ in levels) + " |"]
    for run in report["runs"]:
        res = f"{run['resolution'][0]}x{run['resolution'][1]}"
        for backend, b in run["backends"].items():
            for edit in ("one_light", "one_light_move", "all_lights", "material"):
                if edit not in b:
                    continue
                e = b[edit]
                cells = [f"{_fmt(e[f'level{lv}']['median_ms'])} "
                         f"({_fmt(e[f'level{lv}']['max_ms'])})" for lv in levels]
                label = edit + (f" ({b['light']['name']}, {b['light']['type']}, "
                                f"{b['light']['samples']} samples)"
                                if edit.startswith("one_light") else "")
                lines.append(f"| {res} | {backend} | {label} | {e['repeats']} | "
                             + " | ".join(cells) + " |")
    lines += ["", "Where the time of level 0 goes (medians, ms; `Session.render` timings):",
              "", "| resolution | backend | edit | cache | shade | gather | total | wall |",
              "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: |"]
    for run in report["runs"]:
        res = f"{run['resolution'][0]}x{run['resolution'][1]}"
        for backend, b in run["backends"].items():
            for edit in ("one_light", "one_light_move", "all_lights", "material"):
                if edit not in b or "level0" not in b[edit]:
                    continue
                e = b[edit]["level0"]
                lines.append(f"| {res} | {backend} | {edit} | {_fmt(e.get('cache_median_ms'))} "
                             f"| {_fmt(e.get('shade_median_ms'))} | "
                             f"{_fmt(e.get('gather_median_ms'))} | "
                             f"{_fmt(e.get('total_median_ms'))} | {_fmt(e['median_ms'])} |")
    lines += ["", "| resolution | shading samples | IFB entries | bake s | cache MiB | "
              "backend | first render s | GPU buffers MiB | RSS before/after session MiB | "
              "RSS peak MiB |",
              "| --- | ---: | ---: | ---: | ---: | --- | ---: | ---: | ---: | ---: |"]
    for run in report["runs"]:
        res = f"{run['resolution'][0]}x{run['resolution'][1]}"
        for backend, b in run["backends"].items():
            gpu = b.get("gpu_bytes")
            gpu_mib = "-" if gpu is None else f"{gpu['total'] / 2**20:.1f}"
            lines.append(f"| {res} | {run['shading_samples']} | {run['ifb_entries']} | "
                         f"{run['bake_s']:.1f} | {run['cache_bytes'] / 2**20:.1f} | {backend} | "
                         f"{b['first_render_s']:.2f} | "
                         f"{gpu_mib} | {_fmt(b['memory'].get('rss_before_session_mib'))} / "
                         f"{_fmt(b['memory']['rss_now_mib'])} | "
                         f"{b['memory']['rss_peak_mib']:.0f} |")
    verdicts = _verdicts(report)
    if verdicts:
        lines += [""] + [f"* {v}" for v in verdicts]
    return "\n".join(lines) + "\n"


def _verdicts(report: dict[str, Any]) -> list[str]:
    out = []
    for run in report["runs"]:
        if run["resolution"] != [960, 540]:
            continue
        b = run["backends"].get("gl", {})
        e = b.get("one_light", {}).get("level0")
        if e:
            ok = e["median_ms"] <= FRAME_S * 1e3
            out.append(f"bar (DESIGN.md 5): one-light edit, level 0 at 960x540 on "
                       f"{report['device']}: median {e['median_ms']:.1f} ms, max "
                       f"{e['max_ms']:.1f} ms against 33.3 ms: "
                       f"{'met' if ok else 'NOT met'}")
    return out


def _write(out_dir: Path, report: dict[str, Any]) -> None:
    (out_dir / "runtime_bench.json").write_text(json.dumps(report, indent=2, default=str))
    (out_dir / "runtime_bench.md").write_text(markdown(report))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--scene", help="scene file (default: the bundled demo scene)")
    p.add_argument("--res", default="960x540,320x180", help="comma-separated WxH sizes")
    p.add_argument("--spp", type=int, default=4, help="subpixel samples of the bake")
    p.add_argument("--shading-rate", type=float, default=1.0)
    p.add_argument("--levels", default="0,1,2,3", help="refinement levels, in order")
    p.add_argument("--backends", default="gl,numpy")
    p.add_argument("--light", help="the light of the one-light edits (default Key/first)")
    add_light_samples_argument(p)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--move-repeats", type=int, default=2)
    p.add_argument("--numpy-repeats", type=int, default=2)
    p.add_argument("--numpy-move-repeats", type=int, default=1)
    p.add_argument("--dynamic", default=None,
                   help=f'editable material input (demo default: "{DEMO_DYNAMIC}"; '
                        f'"" for none)')
    p.add_argument("--dynamic-value", default=None, help="its value (default 0.15/0.45)")
    p.add_argument("-o", "--output", default="bench_out")
    args = p.parse_args(argv)
    report = run(args)
    _write(Path(args.output), report)
    print(markdown(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
