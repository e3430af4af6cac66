"""Bake statistics (Figures 5 and 10) and bake time next to Cycles at matching error.

Usage: python bench/bake_vs_cycles.py [--scenes ...] [--res 160x90] [--spp 16]
       [--cycles-spp 4 16 64 256] [--converged 1024] [-o DIR]

Per scene, in one run on one machine: the bake (visibility, IFB, deep framebuffer) with
its compression figures; the in-house reference's error against a converged Cycles
render; Cycles at a series of sample counts, each timed and measured against the same
converged render; and the Cycles sample count whose error first falls to the
reference's error, with its render time next to the bake time.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time


def main() -> int:
    """Command-line entry."""
    p = argparse.ArgumentParser()
    p.add_argument("--scenes", nargs="*", default=["basic", "textured", "transparency",
                                                    "motion_dof", "fine_geometry", "demo"])
    p.add_argument("--res", default="160x90")
    p.add_argument("--spp", type=int, default=16)
    p.add_argument("--shading-rate", type=float, default=1.0)
    p.add_argument("--light-samples", type=int, default=16)
    p.add_argument("--cycles-spp", type=int, nargs="*", default=[4, 16, 64, 256])
    p.add_argument("--converged", type=int, default=1024)
    p.add_argument("-o", "--output", default="bench_out")
    args = p.parse_args()
    from pathlib import Path

    from lightspeed.cli.bench import build_bundled_scene, cycles_series
    from lightspeed.compiler.bake.baker import BakeOptions, bake
    from lightspeed.compiler.reference import render_reference
    from lightspeed.compiler.blendfile import load_blend
    from lightspeed.compiler.metrics import compare_images

    w, h = (int(x) for x in args.res.split("x"))
    tmp = Path(tempfile.mkdtemp())
    rows = []
    for name in args.scenes:
        blend = build_bundled_scene(name, tmp)
        snap = load_blend(str(blend))
        t0 = time.perf_counter()
        result = bake(snap, BakeOptions(spp=args.spp, shading_rate=args.shading_rate,
                                        resolution=(w, h)))
        bake_s = time.perf_counter() - t0
        ref = render_reference(result, result.scene.lights, light_samples=args.light_samples,
                               world_samples=64)[..., :3]
        converged, _, series = cycles_series(blend, args.cycles_spp, (w, h), tmp / name,
                                             args.converged)
        ref_err = compare_images(ref, converged[..., :3])
        cyc = [{k: c[k] for k in ("spp", "render_s", "mean_8bit_pct", "rmse")}
               for c in series]
        match = next((c for c in cyc if c["rmse"] <= ref_err["rmse"]), None)
        st = result.stats()
        rows.append({"scene": name, "bake_s": bake_s, "timings": result.timings,
                     "subpixel_samples": st["subpixel_samples"],
                     "ifb_entries": st["ifb_entries"],
                     "shading_diced": st["shading_samples_diced"],
                     "shading_kept": st["shading_samples_kept"],
                     "scalars_dynamic": sum(m["channels_dynamic"] for m in st["materials"].values()),
                     "scalars_unique": sum(m["channels_unique"] for m in st["materials"].values()),
                     "reference_vs_converged": ref_err, "cycles": cyc,
                     "cycles_matching": match})
        print(json.dumps({k: rows[-1][k] for k in ("scene", "bake_s", "ifb_entries",
                                                  "subpixel_samples", "cycles_matching")}),
              flush=True)
    os.makedirs(args.output, exist_ok=True)
    with open(os.path.join(args.output, "bake_vs_cycles.json"), "w") as f:
        json.dump(rows, f, indent=1)
    head = "| scene | subpixel | IFB entries | diced | kept | scalars dyn/unique | bake s | " \
           "ref rmse | ref mean8% | Cycles spp at that rmse | its s |"
    lines = [head, "|" + "---|" * 11]
    for r in rows:
        m = r["cycles_matching"]
        lines.append(
            f"| {r['scene']} | {r['subpixel_samples']} | {r['ifb_entries']} | "
            f"{r['shading_diced']} | {r['shading_kept']} | {r['scalars_dynamic']}/"
            f"{r['scalars_unique']} | {r['bake_s']:.2f} | "
            f"{r['reference_vs_converged']['rmse']:.4f} | "
            f"{r['reference_vs_converged']['mean_8bit_pct']:.2f} | "
            f"{m['spp'] if m else '>' + str(args.cycles_spp[-1])} | "
            f"{m['render_s']:.2f} |" if m else
            f"| {r['scene']} | {r['subpixel_samples']} | {r['ifb_entries']} | "
            f"{r['shading_diced']} | {r['shading_kept']} | {r['scalars_dynamic']}/"
            f"{r['scalars_unique']} | {r['bake_s']:.2f} | "
            f"{r['reference_vs_converged']['rmse']:.4f} | "
            f"{r['reference_vs_converged']['mean_8bit_pct']:.2f} | "
            f">{args.cycles_spp[-1]} | - |")
    text = "\n".join(lines)
    with open(os.path.join(args.output, "bake_vs_cycles.md"), "w") as f:
        f.write(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
