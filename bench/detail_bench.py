"""Content-adaptive dicing and antialiasing (issue #14): cost and error against a fixed
shading rate and a fixed subpixel count.

``python bench/detail_bench.py SCENE... [--res 160x90] [--tolerances 0,0.02]
[--light-edges off | on | off,on] [--adaptive-spp 64] [--cycles-dir DIR]
[--cycles-spp 2048] [--repeats 5]``:
each bundled scene is built (``blender_scenes``), rendered once by Cycles (direct light,
matched settings) into ``--cycles-dir`` (kept: a later run reuses it), then baked at
every tolerance (0 is the fixed rate), each with the light criterion off and/or on
(``--light-edges``, ``BakeOptions.light_edges``) and at every edge-sample count
(``--adaptive-spp``, ``BakeOptions.adaptive_spp``; 0 is every pixel at ``spp``), the
other options at their defaults, in one process.  For each bake it prints one JSON line: shading samples, bake seconds,
the full level's seconds (every light shaded and gathered, ``Session.render_lights``;
the bakes take turns, the median of ``--repeats``), error against Cycles (mean / p99
8-bit %), and the refinement shares per material.  The ratios (``samples_x``,
``full_level_x``) are against the first bake, measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time


def main() -> None:
    """Command line (module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scenes", nargs="+")
    ap.add_argument("--res", default="160x90")
    ap.add_argument("--tolerances", default="0,0.02")
    ap.add_argument("--light-edges", default="off", help="off, on or off,on")
    ap.add_argument("--adaptive-spp", default=None,
                    help="edge samples, comma-separated (default: the bake's default)")
    ap.add_argument("--cycles-dir", default=os.path.join(tempfile.gettempdir(),
                                                         "lightspeed_detail_bench"))
    ap.add_argument("--cycles-spp", type=int, default=2048)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()

    import bpy  # noqa: F401 - scenes are built in-process

    from lightspeed import scenes as blender_scenes
    from lightspeed.compiler.bake.baker import BakeOptions, bake
    from lightspeed.compiler.bake.cache_io import write_bake
    from lightspeed.compiler.blendfile import load_blend
    from lightspeed.compiler.cycles import render_cycles
    from lightspeed.compiler.gl_context import create_context
    from lightspeed.compiler.imageio import read_image
    from lightspeed.compiler.metrics import compare_images
    from lightspeed.runtime.session import Session

    res = tuple(int(x) for x in args.res.split("x"))
    tols = [float(t) for t in args.tolerances.split(",")]
    edges = [{"off": False, "on": True}[v] for v in args.light_edges.split(",")]
    adaptive = ([int(a) for a in args.adaptive_spp.split(",")] if args.adaptive_spp
                else [BakeOptions().adaptive_spp])
    runs = [(t, e, a) for t in tols for e in edges for a in adaptive]
    os.makedirs(args.cycles_dir, exist_ok=True)
    ctx = create_context()
    try:
        for name in args.scenes:
            tag = f"{name}_{res[0]}x{res[1]}_{args.cycles_spp}"
            blend = os.path.join(args.cycles_dir, f"{name}.blend")
            exr = os.path.join(args.cycles_dir, f"{tag}.exr")
            if not os.path.exists(blend):
                blender_scenes.save(name, blend)
            if not os.path.exists(exr):
                render_cycles(blend, exr, spp=args.cycles_spp, res=res)
            cycles = read_image(exr)[..., :3]
            snap = load_blend(blend)
            rows, sessions = [], []
            with tempfile.TemporaryDirectory() as tmp:
                try:
                    for tol, light_edges, spp_edges in runs:
                        t0 = time.perf_counter()
                        result = bake(snap, BakeOptions(resolution=res, detail_tolerance=tol,
                                                        light_edges=light_edges,
                                                        adaptive_spp=spp_edges), ctx=ctx)
                        bake_s = time.perf_counter() - t0
                        cache = os.path.join(tmp, f"{tol:g}_{int(light_edges)}_{spp_edges}")
                        write_bake(result, cache)
                        s = Session(cache, backend="gl", ctx=ctx)
                        sessions.append(s)
                        m = compare_images(s.render(3).image[..., :3], cycles)
                        st = result.stats()
                        rows.append({"scene": name, "tolerance": tol,
                                     "light_edges": light_edges,
                                     "adaptive_spp": spp_edges,
                                     "adaptive": st.get("adaptive"),
                                     "samples": st["shading_samples_kept"],
                                     "bake_s": round(bake_s, 2),
                                     "visibility_s": round(
                                         result.timings.get("visibility_s", 0.0), 2),
                                     "mean_8bit_pct": round(m["mean_8bit_pct"], 3),
                                     "p99_8bit_pct": round(m["p99_8bit_pct"], 2),
                                     "detail": st.get("detail", {}).get("materials"),
                                     "full": []})
                        s.render_lights(list(s.lights), 3)  # warm: programs compiled
                    for _ in range(args.repeats):  # the tolerances take turns
                        for row, s in zip(rows, sessions):
                            t0 = time.perf_counter()
                            s.render_lights(list(s.lights), 3)
                            row["full"].append(time.perf_counter() - t0)
                finally:
                    for s in sessions:
                        s.release()
            base = rows[0]
            base_full = statistics.median(base["full"])
            for row in rows:
                full = statistics.median(row.pop("full"))
                row["full_level_s"] = round(full, 4)
                row["samples_x"] = round(row["samples"] / max(base["samples"], 1), 2)
                row["full_level_x"] = round(full / max(base_full, 1e-9), 2)
                print(json.dumps(row), flush=True)
    finally:
        ctx.release()


if __name__ == "__main__":
    main()
