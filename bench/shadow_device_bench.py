"""Moves of a light at full refinement with shadow rays on the GPU tracer and on the CPU.

``python bench/shadow_device_bench.py CACHE [--repeats N]``: one process, one cache (any
``lightspeed bake`` output, e.g. the bench's ``OUT/cache``), sessions with
``shadow_device="gpu"`` (the GLSL tracer) and ``"cpu"`` (Embree, rays made by the GLSL
light function). For the first point light and the first area light: moved, and the area
light resized, each edit followed by level 0 (as the refinement loop does) and a timed
level 3. Prints the median times, the speed-up and how far the two images are apart.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from lightspeed.compiler.gl_context import create_context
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


def time_device(cache: str, ctx, device: str, repeats: int) -> dict[str, tuple[float, np.ndarray]]:
    """Median level-3 seconds and the last image per edit kind on ``device``."""
    s = Session(cache, backend="gl", ctx=ctx, shadow_device=device)
    out = {}
    try:
        s.render(3)
        for kind, light, what in _edits(s):
            lt = s.light(light)
            loc0 = np.asarray(lt.matrix_world)[:3, 3].copy()
            size0 = lt.size
            times, img = [], None
            for k in range(repeats):
                if what == "location":
                    s.set_light(light, location=tuple(loc0 + MOVE * (k + 1)))
                else:
                    s.set_light(light, size=size0 * (1.1 + 0.05 * k))
                s.render(0)
                t0 = time.perf_counter()
                img = s.render(3).image
                times.append(time.perf_counter() - t0)
            out[kind] = (statistics.median(times), img)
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
    args = ap.parse_args()
    ctx = create_context()
    try:
        gpu = time_device(args.cache, ctx, "gpu", args.repeats)
        cpu = time_device(args.cache, ctx, "cpu", args.repeats)
    finally:
        ctx.release()
    report = {}
    for kind in gpu:
        (tg, a), (tc, b) = gpu[kind], cpu[kind]
        rel = float(np.abs(a[..., :3] - b[..., :3]).max() / max(np.abs(a[..., :3]).max(), 1e-12))
        report[kind] = {"gpu_ms": tg * 1e3, "cpu_ms": tc * 1e3, "speedup": tg / tc,
                        "max_rel_difference": rel}
        print(f"{kind}: L3 gpu {tg * 1e3:.0f} ms, cpu {tc * 1e3:.0f} ms, speed-up "
              f"{tg / tc:.2f}x, images differ by {rel:.2e} of the max")
    print(json.dumps(report, sort_keys=True))


if __name__ == "__main__":
    main()
