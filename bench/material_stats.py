"""Per-material statistics of the bundled scenes, like the paper's Figures 4 and 5.

Usage: python bench/material_stats.py [--scenes basic textured ...] [--res 96x54]
       [--spp 4] [-o DIR]

For each material (``compiler.stats.baked_material_stats``): IR ops of the lowered
shader, of its static (caching) and dynamic parts, of the light programs it is combined
with, the GLSL kernel's size, the scalars per shading sample the analysis caches, and
what cache compression leaves (scalars varying over the frame, and unique after merging
duplicates).  Writes ``material_stats.json`` and a plain-text table
(``material_stats.txt``, ``compiler.stats.format_table``).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path


def main() -> int:
    """Command-line entry."""
    p = argparse.ArgumentParser()
    p.add_argument("--scenes", nargs="*", default=["basic", "textured", "transparency",
                                                    "motion_dof", "many_lights",
                                                    "fine_geometry", "demo"])
    p.add_argument("--res", default="96x54")
    p.add_argument("--spp", type=int, default=4)
    p.add_argument("-o", "--output", default="bench_out")
    args = p.parse_args()
    from lightspeed.cli.bench import build_bundled_scene
    from lightspeed.compiler.bake.baker import BakeOptions, bake
    from lightspeed.compiler.blendfile import load_blend
    from lightspeed.compiler.lights import light_program_for
    from lightspeed.compiler.stats import baked_material_stats, format_table

    w, h = (int(x) for x in args.res.split("x"))
    stats, rows = [], []
    tmp = Path(tempfile.mkdtemp())
    for name in args.scenes:
        snap = load_blend(str(build_bundled_scene(name, tmp)))
        result = bake(snap, BakeOptions(spp=args.spp, resolution=(w, h)))
        lights = [light_program_for(t) for t in sorted({lt.type for lt in snap.lights})]
        for m in result.materials:
            s = baked_material_stats(m, lights)
            stats.append(s)
            rows.append({"scene": name, **s.to_dict(), "samples": m.count})
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    (out / "material_stats.json").write_text(json.dumps(rows, indent=1))
    cached = sum(s.channel_scalars for s in stats)
    unique = sum(s.unique_scalars or 0 for s in stats)
    text = (format_table(stats) + f"\n\nunique / cached scalars over all materials: "
            f"{unique}/{cached} = {unique / max(cached, 1):.2f}")
    (out / "material_stats.txt").write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
