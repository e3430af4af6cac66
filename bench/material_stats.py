"""Per-material statistics of the test scenes, like the paper's Figures 4 and 5.

Usage: python bench/material_stats.py [--scenes basic textured ...] [--res 96x54]
       [--spp 4] [-o DIR]

For each material: IR ops of the optimized shader, of its static (caching) and dynamic
parts, of the light programs it is combined with, the GLSL kernel's size, the scalars
per shading sample the analysis caches, and what cache compression leaves (channels
varying over the frame, and unique after merging duplicates).  Writes JSON and a
Markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)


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
    from lightspeed.compiler.backends import glsl
    from lightspeed.compiler.bake.baker import BakeOptions, bake
    from lightspeed.compiler.blendfile import load_blend
    from lightspeed.compiler.lights import light_program_for

    w, h = (int(x) for x in args.res.split("x"))
    rows = []
    tmp = tempfile.mkdtemp()
    for name in args.scenes:
        blend = os.path.join(tmp, f"{name}.blend")
        subprocess.run([sys.executable, "-c",
                        f"import blender_scenes; blender_scenes.save({name!r}, {blend!r})"],
                       cwd=REPO, check=True, capture_output=True)
        snap = load_blend(blend)
        result = bake(snap, BakeOptions(spp=args.spp, resolution=(w, h)))
        types = sorted({lt.type for lt in snap.lights})
        lights = [light_program_for(t) for t in types]
        mods = [glsl.generate_light_glsl(lp) for lp in lights]
        for m in result.materials:
            kern = glsl.build_kernel(glsl.generate_glsl(m.dynamic, m.layout, "m"), mods,
                                     shadows=True)
            rows.append({
                "scene": name, "material": m.name or "(default)", "lights": "+".join(types),
                "ops_total": m.lowered.op_count(), "ops_static": m.static.op_count(),
                "ops_dynamic": m.dynamic.op_count(),
                "ops_lights": sum(lp.op_count() for lp in lights),
                "glsl_lines": kern.lines, "glsl_chars": len(kern.source),
                "scalars_dynamic": m.compression.scalars_dynamic,
                "scalars_varying": m.compression.scalars_varying,
                "scalars_unique": m.compression.scalars_unique,
                "samples": m.count})
    os.makedirs(args.output, exist_ok=True)
    with open(os.path.join(args.output, "material_stats.json"), "w") as f:
        json.dump(rows, f, indent=1)
    head = ("scene", "material", "lights", "ops_total", "ops_static", "ops_dynamic",
            "ops_lights", "glsl_lines", "scalars_dynamic", "scalars_varying",
            "scalars_unique")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(str(r[k]) for k in head) + " |" for r in rows]
    tot = {k: sum(r[k] for r in rows) for k in ("scalars_dynamic", "scalars_unique")}
    lines.append(f"\nunique / dynamic scalars over all materials: "
                 f"{tot['scalars_unique']}/{tot['scalars_dynamic']} = "
                 f"{tot['scalars_unique'] / max(tot['scalars_dynamic'], 1):.2f}")
    text = "\n".join(lines)
    with open(os.path.join(args.output, "material_stats.md"), "w") as f:
        f.write(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
