"""Moves of a light at full refinement: shadow devices and adaptive shadow sampling.

``python bench/shadow_device_bench.py CACHE [--repeats N]``: one process, one cache (any
``lightspeed bake`` output, e.g. the bench's ``OUT/cache``), four sessions:
``shadow_device="gpu"`` (the GLSL tracer) or ``"cpu"`` (Embree, rays made by the GLSL
light function), each with every light sample traced everywhere (``adaptive_shadows=
False``, what a move cost before adaptive sampling) and adaptively (the default:
``compiler.bake.shadow_sampling``). For the first point light and the first area light:
moved, and the area light resized, each edit followed by levels 0-2 (as the refinement
loop does) and a timed level 3. Prints the median times, the speed-up of each configuration
over the GPU tracer with full sampling (level 3 alone, and from the edit to level 3),
the rays level 3 traced per shading sample, and how far each image is from that
baseline's.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from lightspeed.compiler.gl_context import create_context
from lightspeed.compiler.metrics import compare_images
from lightspeed.runtime.session import Session

MOVE = np.array([0.06, -0.04, 0.03])


def _edits(session: Session) -> list[tuple[str, str, str]]:
    """(kind, light, what) for the first point and the first area light."""
    by_type: dict[str, str] = {}
    for name in session.lights:
        by_type.setdefault(session.light(name).type, name)
    out = []
    if "POINT" in by_type:
        out.append(("move_point", by_type["POINT"], "location"))
    if "AREA" in by_type:
        out += [("move_area", by_type["AREA"], "location"),
                ("size_area", by_type["AREA"], "size")]
    return out


#: (name, shadow device, adaptive shadows); the first is the baseline.
CONFIGS = (("gpu_full", "gpu", False), ("cpu_full", "cpu", False),
           ("gpu_adaptive", "gpu", True), ("cpu_adaptive", "cpu", True))


def time_device(cache: str, ctx, device: str, repeats: int, adaptive: bool = True
                ) -> dict[str, tuple[float, np.ndarray, float, float]]:
    """Per edit kind on ``device``: the median level-3 seconds, the last image, the rays
    per shading sample of the last edit's level 3 and the median seconds from the edit
    to level 3 (levels 0-2 rendered first, as the refinement loop does)."""
    s = Session(cache, backend="gl", ctx=ctx, shadow_device=device,
                adaptive_shadows=adaptive)
    out = {}
    try:
        s.render(3)
        for kind, light, what in _edits(s):
            lt = s.light(light)
            loc0 = np.asarray(lt.matrix_world)[:3, 3].copy()
            size0 = lt.size
            times, cumulative, img = [], [], None
            for k in range(repeats):
                if what == "location":
                    s.set_light(light, location=tuple(loc0 + MOVE * (k + 1)))
                else:
                    s.set_light(light, size=size0 * (1.1 + 0.05 * k))
                t_edit = time.perf_counter()
                for level in range(3):  # the refinement loop's coarse levels first
                    s.render(level)
                rays0 = s.stats["shadow_rays"]
                t0 = time.perf_counter()
                img = s.render(3).image
                t1 = time.perf_counter()
                times.append(t1 - t0)
                cumulative.append(t1 - t_edit)
                rays = (s.stats["shadow_rays"] - rays0) / max(s.n, 1)
            out[kind] = (statistics.median(times), img, rays, statistics.median(cumulative))
            if what == "location":
                s.set_light(light, location=tuple(loc0))
            else:
                s.set_light(light, size=size0)
            s.render(3)
    finally:
        s.release()
    return out


def main() -> None:
    """Command line (module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("cache", help="a cache directory (lightspeed bake)")
    ap.add_argument("--repeats", type=int, default=3, help="timed edits per kind (median)")
    ap.add_argument("--configs", default=",".join(c[0] for c in CONFIGS),
                    help="comma-separated subset of " + ", ".join(c[0] for c in CONFIGS)
                    + " (the first given is the baseline)")
    args = ap.parse_args()
    chosen = [c for name in args.configs.split(",") for c in CONFIGS if c[0] == name]
    ctx = create_context()
    try:
        runs = {name: time_device(args.cache, ctx, dev, args.repeats, adaptive)
                for name, dev, adaptive in chosen}
    finally:
        ctx.release()
    base_name = chosen[0][0]
    base = runs[base_name]
    report: dict = {}
    for kind in base:
        tb, a, _, cb = base[kind]
        scale = max(float(np.abs(a[..., :3]).max()), 1e-12)
        for name, run in runs.items():
            t, b, rays, c = run[kind]
            diff = compare_images(b[..., :3], a[..., :3])
            report.setdefault(kind, {})[name] = {
                "l3_ms": t * 1e3, "speedup": tb / t, "edit_to_l3_ms": c * 1e3,
                "speedup_edit_to_l3": cb / c, "rays_per_sample": rays,
                "max_rel_difference": float(np.abs(a[..., :3] - b[..., :3]).max() / scale),
                "mean_8bit_pct": diff["mean_8bit_pct"], "p99_8bit_pct": diff["p99_8bit_pct"]}
            print(f"{kind} {name}: L3 {t * 1e3:.0f} ms ({tb / t:.2f}x {base_name}), edit to "
                  f"L3 {c * 1e3:.0f} ms ({cb / c:.2f}x), {rays:.2f} rays/sample at L3, vs "
                  f"{base_name} mean {diff['mean_8bit_pct']:.2e} p99 "
                  f"{diff['p99_8bit_pct']:.2e} (8-bit %)")
    print(json.dumps(report, sort_keys=True))


if __name__ == "__main__":
    main()
