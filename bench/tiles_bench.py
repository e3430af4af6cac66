"""Benchmark: the cost of tile streaming, tiled against resident, per refinement level.

    python -m bench.tiles_bench [--scene synthetic|demo|PATH] [--res 480x270] [--spp 4]
        [--splits 0,1,2] [--light-samples 4] [--repeats 7] [-o bench_out] [--json]

Bakes the scene once (default: the synthetic floor-and-box scene of
``tests.support.synthetic``, no Blender needed, so run it from the repository root as
above; ``demo`` builds the bundled demo scene with Blender), then for each
``--splits`` value ``s`` plans the tiles with the budget that gives tiles of the image
size halved ``s`` times (0: one tile, the cache fits; the budget is the largest such
tile's bytes as the baker counts them, ``compiler.bake.tiles.tile_bytes``) and times,
per level, what one edit of the ``Key`` light costs the backend (median of
``--repeats``, after a warm-up): ``shade`` (the light over the level's samples, with
its shadows) and ``gather`` (its colours through the IFB into the image), for

* ``resident``: ``runtime.gl_backend.GLBackend`` (the whole cache on the GPU; the
  baseline, same run, same device);
* ``tiled``: ``runtime.tiled.TiledGLBackend`` at that budget (chunked shading, gather
  unit by unit);
* ``per-tile shading``: the tiled backend shading tile by tile instead (each tile's
  samples compacted, skipping samples an earlier tile shaded), the alternative
  the chunked shading was chosen over.

It also times the light's shadow rays (``visibility`` at the full level) resident and
in budget-sized chunks, and reports the GPU bytes (``gpu_bytes``: the resident total,
the tiled peak), the units per level and how often tiles list a sample twice.  Every
tiled image is checked against the resident one (they are equal bit for bit).  Prints
a table; ``-o DIR`` also writes ``DIR/tiles_bench.json``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Callable

import numpy as np

from lightspeed.compiler.bake import shade as bshade
from lightspeed.compiler.bake.baker import BakeOptions, bake
from lightspeed.compiler.bake.ifb import LEVELS
from lightspeed.compiler.gl_context import create_context
from lightspeed.compiler.bake.tiles import plan_tiles, tile_bytes
from lightspeed.compiler.lights import light_instance
from lightspeed.runtime.gl_backend import GLBackend
from lightspeed.runtime.tiled import TiledGLBackend


class PerTileShading(TiledGLBackend):
    """The alternative: shade tile by tile, each tile's samples of the prefix that no
    earlier tile of this pass shaded, compacted (one dispatch per tile and material)."""

    def _segments(self, level: int, materials: set[int] | None,
                  first_rows: dict[int, int] | None = None):
        done = np.zeros(self.n, bool)
        out = []
        for t in self.tiles:
            s = np.asarray(t.samples, np.int64)
            for k, mb in enumerate(self.bake.materials):
                count = mb.prefix[level] if level < LEVELS - 1 else mb.count
                first = min((first_rows or {}).get(k, 0), count)
                if count == first or (materials is not None and k not in materials):
                    continue
                sel = s[(s >= mb.start + first) & (s < mb.start + count)]
                sel = sel[~done[sel]]
                done[sel] = True
                if len(sel):
                    out.append((k, sel - mb.start))
        return out


def _median_ms(fn: Callable[[], Any], repeats: int) -> tuple[float, Any]:
    value = fn()  # warm-up (kernels compiled, arena grown)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        value = fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times), value


def _interleaved(backends: dict[str, Any], lights, vis, background,
                 repeats: int) -> dict[str, dict[str, Any]]:
    """Per backend and level, median shade and gather ms, the backends taking turns
    within each repeat (a shared machine's load hits them alike)."""
    out: dict[str, dict[str, Any]] = {k: {} for k in backends}
    for level in range(LEVELS):
        times = {k: ([], []) for k in backends}
        images = {}
        for r in range(repeats + 1):  # the first round warms up
            for k, be in backends.items():
                t0 = time.perf_counter()
                colors = be.shade(level, lights, vis, {}, False)
                t1 = time.perf_counter()
                images[k] = be.gather(colors, level, background, False)
                t2 = time.perf_counter()
                if r:
                    times[k][0].append((t1 - t0) * 1e3)
                    times[k][1].append((t2 - t1) * 1e3)
        for k in backends:
            sh, ga = statistics.median(times[k][0]), statistics.median(times[k][1])
            out[k][f"level{level}"] = {"shade_ms": sh, "gather_ms": ga, "total_ms": sh + ga,
                                       "image": images[k]}
    return out


def _per_sample_bytes(result) -> np.ndarray:
    per = np.zeros(len(result.sample_triangle), np.int64)
    for m in result.materials:
        per[m.start:m.start + m.count] = m.channels.itemsize * m.layout.scalars
    return per


def _sizes(w: int, h: int, splits: int) -> int:
    size = (max(w, h) + 3) // 4 * 4  # as plan_tiles halves it
    for _ in range(splits):
        size = max(16, (size // 2 + 3) // 4 * 4)
    return size


def budget_for(result, splits: int) -> int:
    """The budget whose plan has tiles of the image size halved ``splits`` times."""
    ifb, per = result.ifb, _per_sample_bytes(result)
    size = _sizes(ifb.width, ifb.height, splits)
    return max(tile_bytes(ifb, per, x0, y0, min(x0 + size, ifb.width),
                          min(y0 + size, ifb.height))[0]
               for y0 in range(0, ifb.height, size) for x0 in range(0, ifb.width, size))


def _load(args: argparse.Namespace, out_dir: Path):
    if args.scene == "synthetic":
        try:  # the tests' shared helpers: importable from the repository root
            from tests.support.synthetic import scene
        except ImportError as exc:
            raise SystemExit("--scene synthetic is the tests' scene (tests.support."
                             "synthetic): run from the repository root as python -m "
                             "bench.tiles_bench, or pass --scene demo or a scene file"
                             ) from exc
        return scene()
    from lightspeed.cli.demo import build_demo_blend
    from lightspeed.compiler.blendfile import load_scene

    if args.scene == "demo":
        out_dir.mkdir(parents=True, exist_ok=True)
        return load_scene(str(build_demo_blend(out_dir)))
    return load_scene(args.scene)


def _config(result, per, splits: int, ctx, resident, report, st, points, shadow_ctx,
            recv, vis, args) -> dict[str, Any]:
    """Time one tile plan: resident, tiled and per-tile shading, interleaved."""
    inst = st.instance
    budget = budget_for(result, splits)
    result.tiles = plan_tiles(result.ifb, per, budget)
    listed = sum(len(t.samples) for t in result.tiles)
    cfg: dict[str, Any] = {"splits": splits, "budget_bytes": budget, "tiles": len(result.tiles),
                           "sample_listings_per_sample": listed / report["samples"]}
    backends = {"resident": resident}
    try:
        backends["tiled"] = TiledGLBackend(result, ctx, budget_bytes=budget)
        backends["per_tile_shading"] = PerTileShading(result, ctx, budget_bytes=budget)
        times = _interleaved(backends, [inst], [vis], result.background, args.repeats)
        for label in ("tiled", "per_tile_shading"):
            for level in range(LEVELS):
                if not np.array_equal(times[label][f"level{level}"]["image"],
                                      times["resident"][f"level{level}"]["image"]):
                    raise SystemExit(f"{label}, {len(result.tiles)} tiles, level {level}: "
                                     f"the image differs from the resident one")
        for t in times.values():
            for lv in t.values():
                lv.pop("image")
        be = backends["tiled"]
        cfg["tiled_visibility_ms"], v2 = _median_ms(
            lambda: be.visibility(st, points, shadow_ctx, recv), max(1, args.repeats // 3))
        if not np.array_equal(v2, vis):
            raise SystemExit("chunked shadow rays differ from the resident ones")
        for label, t in times.items():
            cfg[label] = {**t, "gpu_bytes": backends[label].gpu_bytes()}
            if label != "resident":
                cfg[label]["units"] = [len(u) for u in backends[label].units]
    finally:
        for label, be in backends.items():
            if label != "resident":
                be.release()
    return cfg


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Bake, then time every configuration (see the module docstring)."""
    out_dir = Path(args.output) if args.output else Path("bench_out")
    w, h = (int(x) for x in args.res.lower().split("x"))
    snap = _load(args, out_dir)
    ctx = create_context()
    report: dict[str, Any] = {"scene": args.scene, "resolution": [w, h], "spp": args.spp,
                              "light_samples": args.light_samples,
                              "repeats": args.repeats,
                              "device": ctx.info.get("GL_RENDERER"), "configs": []}
    try:
        t0 = time.perf_counter()
        result = bake(snap, BakeOptions(spp=args.spp, resolution=(w, h)), ctx=ctx)
        report["bake_s"] = time.perf_counter() - t0
        report["samples"] = len(result.sample_triangle)
        report["ifb_entries"] = result.ifb.entries
        print(f"baked {w}x{h} in {report['bake_s']:.1f} s: {report['samples']} samples, "
              f"{report['ifb_entries']} IFB entries", file=sys.stderr)
        name = args.light or ("Key" if any(lt.name == "Key" for lt in snap.lights)
                              else snap.lights[0].name)
        light = result.scene.light(name)
        inst = light_instance(light, args.light_samples)
        st = SimpleNamespace(light=light, instance=inst)
        shadow_ctx = bshade.shadow_context(result.scene, result, world=True)
        points = bshade.shading_points(result)
        recv = bshade.receiver_mask(result.scene, light, result.instances,
                                    result.sample_instance)
        resident = GLBackend(result, ctx)
        try:
            vis_ms, vis = _median_ms(lambda: resident.visibility(st, points, shadow_ctx, recv),
                                     max(1, args.repeats // 3))
            report["resident"] = {"visibility_ms": vis_ms,
                                  "gpu_bytes": resident.gpu_bytes()["total"]}
            per = _per_sample_bytes(result)
            for splits in [int(s) for s in args.splits.split(",")]:
                report["configs"].append(_config(result, per, splits, ctx, resident, report,
                                                 st, points, shadow_ctx, recv, vis, args))
                print(f"  {report['configs'][-1]['tiles']} tiles done", file=sys.stderr)
        finally:
            resident.release()
    finally:
        ctx.release()
    return report


def table(report: dict[str, Any]) -> str:
    """The per-level table: resident vs tiled vs per-tile shading, ms and ratios."""
    r = report["resident"]
    lines = [f"{report['scene']} {report['resolution'][0]}x{report['resolution'][1]}, "
             f"spp {report['spp']}, {report['samples']} samples, {report['ifb_entries']} IFB "
             f"entries, light samples {report['light_samples']}, on {report['device']}",
             f"resident GPU bytes {r['gpu_bytes'] / 2**20:.2f} MiB; medians of "
             f"{report['repeats']} interleaved repeats", "",
             "| tiles | budget MiB | tiled peak MiB | units L0-3 | level | resident shade+gather"
             " ms | tiled shade+gather ms | tiled/resident | per-tile shading: shade ms |",
             "| ---: | ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: |"]
    for c in report["configs"]:
        t, p, res = c["tiled"], c["per_tile_shading"], c["resident"]
        for level in range(LEVELS):
            a, b = res[f"level{level}"], t[f"level{level}"]
            lines.append(
                f"| {c['tiles']} | {c['budget_bytes'] / 2**20:.2f} | "
                f"{t['gpu_bytes']['peak'] / 2**20:.2f} | {'/'.join(map(str, t['units']))} | "
                f"{level} | {a['shade_ms']:.1f}+{a['gather_ms']:.1f} | "
                f"{b['shade_ms']:.1f}+{b['gather_ms']:.1f} | "
                f"{b['total_ms'] / a['total_ms']:.2f} | "
                f"{p[f'level{level}']['shade_ms']:.1f} |")
    lines.append("")
    for c in report["configs"]:
        lines.append(f"* {c['tiles']} tiles: shadow rays (full level) chunked "
                     f"{c['tiled_visibility_ms']:.1f} ms, resident {r['visibility_ms']:.1f} ms;"
                     f" tiles list each sample {c['sample_listings_per_sample']:.3f} times "
                     f"on average")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Command line entry (see the module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="synthetic")
    ap.add_argument("--res", default="480x270")
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--splits", default="0,1,2")
    ap.add_argument("--light", default=None)
    ap.add_argument("--light-samples", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("-o", "--output", default=None)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    report = run(args)
    if args.output:
        Path(args.output).mkdir(parents=True, exist_ok=True)
        (Path(args.output) / "tiles_bench.json").write_text(json.dumps(report, indent=1))
    print(json.dumps(report) if args.json else table(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
