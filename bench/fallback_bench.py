"""Level 0 and level 3 of a colour edit and of two moves, wherever a part is missing.

``python bench/fallback_bench.py CACHE gl|numpy``: one session on CACHE (any ``lightspeed
bake`` output) with the given backend; three edits of each kind (the area light's energy;
the first point light moved; the first area light moved), every level rendered in order
as the refinement loop does; prints one JSON line with the median L0 and L3 milliseconds
and the session's note. Hide Embree with ``LIGHTSPEED_CPU_TRACER=numpy``; ``numpy`` is
what a machine without OpenGL 4.3 gets. The table in ``docs/addon.md`` was made with it.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from lightspeed.runtime.session import Session

MOVE = np.array([0.06, -0.04, 0.03])


def main() -> None:
    """Command line (module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("cache")
    ap.add_argument("backend", choices=("gl", "numpy"))
    ap.add_argument("--edits", type=int, default=3)
    args = ap.parse_args()
    ctx = None
    if args.backend == "gl":
        from lightspeed.compiler.gl_context import create_context

        ctx = create_context()
    s = Session(args.cache, backend=args.backend, ctx=ctx)
    try:
        s.render(3)
        by_type: dict[str, str] = {}
        for name in s.lights:
            by_type.setdefault(s.light(name).type, name)
        area, point = by_type["AREA"], by_type["POINT"]
        out: dict = {"backend": s.backend, "shadow_device": s.shadow_device,
                     "note": s.backend_note}
        for kind, name, energy in (("colour", area, True), ("move_point", point, False),
                                   ("move_area", area, False)):
            loc0 = np.asarray(s.light(name).matrix_world)[:3, 3].copy()
            l0, l3 = [], []
            for k in range(args.edits):
                if energy:
                    s.set_light(name, energy=100.0 + 10.0 * k)
                else:
                    s.set_light(name, location=tuple(loc0 + MOVE * (k + 1)))
                t0 = time.perf_counter()
                s.render(0)
                l0.append(time.perf_counter() - t0)
                s.render(1)
                s.render(2)
                t0 = time.perf_counter()
                s.render(3)
                l3.append(time.perf_counter() - t0)
            out[kind] = {"L0_ms": round(statistics.median(l0) * 1e3, 1),
                         "L3_ms": round(statistics.median(l3) * 1e3, 1)}
        print(json.dumps(out))
    finally:
        s.release()
        if ctx is not None:
            ctx.release()


if __name__ == "__main__":
    main()
