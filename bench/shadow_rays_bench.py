"""Benchmark: shadow rays per second, Embree (1 and all threads), the GLSL tracer, numpy.

    python bench/shadow_rays_bench.py [--scene demo|synthetic|PATH] [--res 480x270]
        [--spp 4] [--light-samples N] [--threads N] [--repeat 3] [--numpy-rays 100000]
        [--output out/shadow_rays_bench] [--cache DIR] [-o OUT.json]
        synthetic only: [--triangles 100000] [--points 200000] [--samples 4]
        [--light POINT] [--order rows|random] [--seed 0]

The rays are a session's shadow rays:

* ``--scene demo`` (default) or a scene file (``.blend``, USD, ``.lssnap``): the scene
  (the bundled demo is built into ``--output``) is baked at ``--res`` with ``--spp``
  (or loaded from ``--cache``, default ``OUTPUT/cache_WxH``, written on the first run),
  and every shadow-casting light of the session (the world included) sends its light
  samples (``--light-samples``; default: ``lights.default_light_samples``) from
  every shading sample: origins lifted by :func:`compiler.bake.shade.ray_offset`, tmax
  the light's distance ``(1 - 1e-4)``, the light's shadow-linking blocker set; the same
  rays as :func:`compiler.bake.shade.trace_light`;
* ``--scene synthetic``: a ground grid and UV spheres (about ``--triangles``),
  ``--points`` points on the ground (``--order rows``: sorted in rows of 0.25 units,
  like a bake's spatially coherent samples; ``random``: shuffled) and one ``--light``
  with ``--samples`` samples.

Each tracer answers "occluded?" (opaque casters, any hit) for the same rays, per light;
times are the median of ``--repeat`` runs after a warm-up (which builds Embree's scenes
or uploads the BVH):

* ``embree_1``, ``embree_all``: :class:`compiler.bake.embree_rays.EmbreeRays` with one
  thread and with ``--threads`` (default: every core this process may use);
* ``glsl``: :meth:`runtime.shadow_rays.GpuShadowTracer.trace_rays` on this machine's GL
  device (upload, trace and readback);
* ``numpy``: :func:`compiler.bake.bvh.occluded` on an evenly strided subset of
  ``--numpy-rays`` rays (it is slow), timed once.

Agreement: the fraction of rays on which Embree (all threads) and each other tracer give
the same answer (numpy: on its subset).  Prints a table and one JSON line (last);
``-o`` also writes the JSON to a file.  A tracer that cannot run here (no ``embreex``, no
OpenGL 4.3) is reported as missing with the reason, not as an error.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from lightspeed.cli.common import add_light_samples_argument
from lightspeed.compiler import lights
from lightspeed.compiler import scene as sc
from lightspeed.compiler.backends import numpy_backend as nb
from lightspeed.compiler.bake import bvh as bv
from lightspeed.compiler.bake import shade

def build_geometry(triangles: int, rng: np.random.Generator) -> bv.ShadowGeometry:
    """A ground grid (about a tenth of the triangles) and spheres filling the rest."""
    g = max(1, int(math.sqrt(max(triangles // 10, 2) / 2)))
    xs = np.linspace(-5.0, 5.0, g + 1)
    gx, gy = np.meshgrid(xs, xs, indexing="xy")
    pos = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    i, j = np.meshgrid(np.arange(g), np.arange(g), indexing="xy")
    a = (j * (g + 1) + i).ravel()
    quads = np.stack([a, a + 1, a + g + 2, a + g + 1], axis=1)
    ground = pos[np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])]
    nu, nv = 16, 8
    th = np.linspace(0, math.pi, nv + 1)
    ph = np.linspace(0, 2 * math.pi, nu, endpoint=False)
    t, p = np.meshgrid(th, ph, indexing="ij")
    unit = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1).reshape(-1, 3)
    tris = []
    for va in range(nv):
        for vb in range(nu):
            i0, i1 = va * nu + vb, va * nu + (vb + 1) % nu
            tris += [(i0, i0 + nu, i1 + nu), (i0, i1 + nu, i1)]
    sphere = unit[np.array(tris)]  # (S, 3, 3)
    count = max(0, (triangles - len(ground)) // len(sphere))
    centres = np.column_stack([rng.uniform(-4.5, 4.5, (count, 2)), rng.uniform(0.3, 2.5, count)])
    radii = rng.uniform(0.05, 0.3, count)
    balls = sphere[None] * radii[:, None, None, None] + centres[:, None, None, :]
    v = np.concatenate([ground, balls.reshape(-1, 3, 3)])
    ids = np.concatenate([np.zeros(len(ground), np.int32),
                          np.repeat(np.arange(1, count + 1, dtype=np.int32), len(sphere))])
    return bv.ShadowGeometry(v[:, 0].astype(np.float32), (v[:, 1] - v[:, 0]).astype(np.float32),
                             (v[:, 2] - v[:, 0]).astype(np.float32), ids, {})


def make_light(kind: str) -> sc.Light:
    """A light above the scene's centre."""
    m = np.eye(4)
    m[:3, 3] = (0.5, 0.3, 6.0)
    kw = {"radius": 0.5} if kind in ("POINT", "SPOT") else {}
    if kind == "AREA":
        kw = {"size": 2.0, "size_y": 2.0}
    if kind == "SPOT":
        kw["spot_size"] = math.radians(120.0)
    if kind == "SUN":
        m[:3, 3] = 0.0
        kw = {"angle": math.radians(5.0)}
    return sc.Light("Bench", type=kind, matrix_world=m, **kw)




def median_time(f: Callable[[], object], repeat: int) -> float:
    """The median wall time of ``repeat`` calls of ``f`` (seconds)."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


# --------------------------------------------------------------------------- rays


@dataclass
class LightRays:
    """One light's shadow rays (sample-major: sample ``j`` of every point, then ``j + 1``)."""

    name: str
    origin: np.ndarray  # (R, 3) float32
    direction: np.ndarray  # (R, 3) float32
    tmax: np.ndarray  # (R,) float32
    blockers: np.ndarray | None  # bool per object id; None: every caster

    def __len__(self) -> int:
        return len(self.tmax)

    def subset(self, sel: np.ndarray) -> "LightRays":
        """The rays ``sel``."""
        return LightRays(self.name, self.origin[sel], self.direction[sel], self.tmax[sel],
                         self.blockers)


def light_rays(li: nb.LightInstance, P: np.ndarray, Ng: np.ndarray,
               blockers: np.ndarray | None) -> LightRays:
    """The shadow rays of light instance ``li`` from points ``P`` (normals ``Ng``), as
    :func:`compiler.bake.shade.trace_light` traces them."""
    n = len(P)
    index = np.arange(n)
    P64, Ng64 = P.astype(np.float64), Ng.astype(np.float64)
    o, d, tm = [], [], []
    for j in range(li.samples):
        lo = nb.evaluate_light(li, P.astype(np.float32), j, index)
        L = nb.full(np.asarray(lo["L"], np.float64), n)
        dist = nb.full(np.asarray(lo["distance"], np.float64), n).reshape(n)
        dist = np.where(np.isfinite(dist), dist, 1e30)
        o.append(shade.ray_offset(P64, Ng64, L).astype(np.float32))
        d.append(L.astype(np.float32))
        tm.append((dist * (1.0 - 1e-4)).astype(np.float32))
    return LightRays(li.name, np.concatenate(o), np.concatenate(d), np.concatenate(tm),
                     blockers)


def synthetic_rays(args: argparse.Namespace) -> tuple[bv.BVH, list[LightRays],
                                                      dict[str, Any]]:
    """The synthetic scene's BVH and its one light's rays."""
    rng = np.random.default_rng(args.seed)
    geom = build_geometry(args.triangles, rng)
    n = args.points
    P = np.column_stack([rng.uniform(-5, 5, (n, 2)), np.zeros(n)]).astype(np.float32)
    if args.order == "rows":
        # Neighbouring rays then go to neighbouring places (SIMD and cache coherence).
        P = P[np.lexsort((P[:, 0], np.floor((P[:, 1] + 5.0) * 4.0)))]
    Ng = np.tile(np.float32([0, 0, 1]), (n, 1))
    li = lights.light_instance(make_light(args.light), args.samples)
    info = {"scene": "synthetic", "points": n, "order": args.order, "light": args.light,
            "samples": args.samples}
    return bv.build_bvh(geom), [light_rays(li, P, Ng, None)], info


def _parse_res(text: str) -> tuple[int, int]:
    w, _, h = text.lower().partition("x")
    if not (w.isdigit() and h.isdigit()) or int(w) <= 0 or int(h) <= 0:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}")
    return int(w), int(h)


def scene_rays(args: argparse.Namespace, ctx: Any) -> tuple[bv.BVH,
                                                            list[LightRays], dict[str, Any]]:
    """A baked scene's shadow BVH and the shadow rays of each shadow-casting light."""
    from lightspeed.cli.demo import build_demo_blend
    from lightspeed.compiler.bake.baker import BakeOptions, bake
    from lightspeed.compiler.bake.cache_io import load_bake, write_bake
    from lightspeed.compiler.blendfile import load_scene

    w, h = args.res
    out_dir = Path(args.output)
    cache = (Path(args.cache) if args.cache
             else out_dir / f"cache_{w}x{h}_{args.spp}spp")
    info: dict[str, Any] = {"scene": args.scene, "res": f"{w}x{h}", "spp": args.spp,
                            "cache": str(cache)}
    result = None
    if cache.is_dir():
        try:
            result = load_bake(str(cache))
        except Exception as exc:  # noqa: BLE001 - any unreadable cache is baked again
            print(f"shadow_rays_bench: {cache}: {exc}; baking again", file=sys.stderr)
        if result is not None and (result.ifb.width, result.ifb.height) != (w, h):
            result = None
    if result is None:
        path = (build_demo_blend(out_dir) if args.scene == "demo" else Path(args.scene))
        snap = load_scene(str(path))
        print(f"shadow_rays_bench: baking {path} at {w}x{h}, {args.spp} spp ...",
              file=sys.stderr)
        t0 = time.perf_counter()
        result = bake(snap, BakeOptions(spp=args.spp, resolution=(w, h)), ctx=ctx)
        info["bake_s"] = round(time.perf_counter() - t0, 2)
        write_bake(result, str(cache))
    scene = result.scene
    sctx = shade.shadow_context(scene, result, world=True)
    if sctx is None:
        raise SystemExit("shadow_rays_bench: the scene has no shadow-casting light")
    pts = shade.shading_points(result)
    P, Ng = pts["P"], pts["Ng"]
    by_name = {lt.name: lt for lt in scene.lights}
    by_name.setdefault(shade.WORLD_LIGHT, sc.Light(shade.WORLD_LIGHT, type="SUN"))
    rays, per_light = [], {}
    for li in shade.scene_lights(scene, args.light_samples, result.background):
        lt = by_name[li.name]
        if not lt.cast_shadow:
            continue
        rays.append(light_rays(li, P, Ng, shade.blocker_mask(sctx, scene, lt)))
        per_light[li.name] = {"type": lt.type, "samples": li.samples, "rays": len(rays[-1])}
    info.update(shading_samples=len(P), lights=per_light,
                transparent_triangles=int(sctx.transparent.sum())
                if sctx.transparent is not None else 0)
    return sctx.bvh, rays, info


# --------------------------------------------------------------------------- tracers


Tracer = Callable[[LightRays], np.ndarray]


def run_tracer(trace: Tracer, rays: list[LightRays], repeat: int) -> tuple[float, float,
                                                                          list[np.ndarray]]:
    """Warm-up time (first call over every light), the median time of ``repeat`` further
    calls, and the answers (one bool array per light)."""
    t0 = time.perf_counter()
    hits = [trace(r) for r in rays]
    first_s = time.perf_counter() - t0
    run_s = median_time(lambda: [trace(r) for r in rays], repeat) if repeat > 0 else first_s
    return first_s, run_s, hits


def strided_subset(rays: list[LightRays], budget: int) -> tuple[list[LightRays],
                                                                list[np.ndarray]]:
    """About ``budget`` rays in all, evenly strided through every light's rays (a prefix
    would be one sample of one strip of the image); returns the subsets and indices."""
    total = sum(len(r) for r in rays)
    step = max(1, -(-total // max(1, budget)))
    sels = [np.arange(0, len(r), step) for r in rays]
    return [r.subset(s) for r, s in zip(rays, sels)], sels


def agreement(a: list[np.ndarray], b: list[np.ndarray],
              sels: list[np.ndarray] | None = None) -> dict[str, Any]:
    """Fraction of rays on which answers ``a`` and ``b`` agree (``a`` taken at ``sels``)."""
    if sels is not None:
        a = [x[s] for x, s in zip(a, sels)]
    n = sum(len(x) for x in a)
    differ = sum(int((x != y).sum()) for x, y in zip(a, b))
    return {"rays": n, "differ": differ, "agree": 1.0 - differ / n if n else 1.0}


def bench(args: argparse.Namespace) -> dict[str, Any]:
    """Trace the rays with every tracer that runs here; the report as a dict."""
    from lightspeed.compiler.bake import embree_rays as er

    ctx, gl_error = None, None
    try:
        from lightspeed.compiler.gl_context import create_context

        ctx = create_context()
    except Exception as exc:  # noqa: BLE001 - no GL here: the other tracers still run
        gl_error = f"{type(exc).__name__}: {exc}"
    report: dict[str, Any] = {"cpus": len(os.sched_getaffinity(0))
                              if hasattr(os, "sched_getaffinity") else os.cpu_count(),
                              "gl_device": ctx.info.get("GL_RENDERER") if ctx else None}
    tracers: dict[str, dict[str, Any]] = {}
    answers: dict[str, list[np.ndarray]] = {}
    try:
        if args.scene == "synthetic":
            bvh, rays, info = synthetic_rays(args)
        else:
            bvh, rays, info = scene_rays(args, ctx)
        total = sum(len(r) for r in rays)
        report.update(info, triangles=bvh.geometry.triangle_count, rays=total)
        print(f"shadow_rays_bench: {total} rays over {len(rays)} lights, "
              f"{bvh.geometry.triangle_count} triangles", file=sys.stderr)

        def record(name: str, label: str, trace: Tracer, subset: list[LightRays],
                   repeat: int, **extra: Any) -> None:
            first_s, run_s, hits = run_tracer(trace, subset, repeat)
            n = sum(len(r) for r in subset)
            tracers[name] = {"label": label, "rays": n, "first_s": round(first_s, 4),
                             "s": round(run_s, 4), "rays_per_s": round(n / run_s),
                             **extra}
            answers[name] = hits
            print(f"  {label}: {n / run_s / 1e6:.2f} M rays/s ({run_s:.3f} s)",
                  file=sys.stderr)

        if er.embree_available():
            threads = args.threads or er.default_threads()
            for name, k in (("embree_1", 1), ("embree_all", threads)):
                t0 = time.perf_counter()
                emb = er.EmbreeRays(bvh.geometry, threads=k)
                try:
                    record(name, f"Embree, {emb.threads} thread{'s' * (emb.threads > 1)}",
                           lambda r, e=emb: e.occluded(r.origin, r.direction, r.tmax,
                                                       blocker_mask=r.blockers),
                           rays, args.repeat, threads=emb.threads,
                           setup_s=round(time.perf_counter() - t0, 4))
                finally:
                    emb.release()
        else:
            tracers["embree"] = {"missing": er.EMBREE_MISSING_NOTE}
        if ctx is not None:
            from lightspeed.runtime.shadow_rays import GpuShadowTracer

            t0 = time.perf_counter()
            gpu = GpuShadowTracer(ctx, bvh)
            upload_s = time.perf_counter() - t0
            try:
                record("glsl", f"GLSL ({report['gl_device']})",
                       lambda r: gpu.trace_rays(r.origin, r.direction, r.tmax,
                                                blocker_mask=r.blockers),
                       rays, args.repeat, upload_s=round(upload_s, 4))
            finally:
                gpu.release()
        else:
            tracers["glsl"] = {"missing": f"no OpenGL 4.3 context: {gl_error}"}
        subset, sels = strided_subset(rays, args.numpy_rays)
        record("numpy", "numpy BVH (subset)",
               lambda r: bv.occluded(bvh, r.origin, r.direction, r.tmax,
                                     blocker_mask=r.blockers), subset, 0)
    finally:
        if ctx is not None:
            ctx.release()
    base = "embree_all" if "embree_all" in answers else "glsl"
    agree: dict[str, Any] = {}
    for name in answers:
        if name != base and base in answers:
            agree[f"{base}~{name}"] = agreement(answers[base], answers[name],
                                                sels if name == "numpy" else None)
    if "glsl" in answers and base != "glsl":
        agree["glsl~numpy"] = agreement(answers["glsl"], answers["numpy"], sels)
    some = answers.get(base) or answers["numpy"]
    report["shadowed"] = round(sum(int(h.sum()) for h in some) /
                               max(1, sum(len(h) for h in some)), 4)
    report["tracers"] = tracers
    report["agreement"] = agree
    return report


def table(report: dict[str, Any]) -> str:
    """The rays/s table (Markdown) of a report."""
    base = "embree_all" if "embree_all" in report["tracers"] else "glsl"
    rows = ["| tracer | rays | s | M rays/s | agrees with "
            f"{report['tracers'].get(base, {}).get('label', base)} |",
            "| --- | ---: | ---: | ---: | ---: |"]
    for name, t in report["tracers"].items():
        if "missing" in t:
            rows.append(f"| {name} | - | - | - | missing: {t['missing']} |")
            continue
        a = report["agreement"].get(f"{base}~{name}")
        agree = "-" if a is None else f"{100 * a['agree']:.4f} %"
        rows.append(f"| {t['label']} | {t['rays']} | {t['s']:.3f} | "
                    f"{t['rays_per_s'] / 1e6:.2f} | {agree} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; print the table and one JSON line."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="demo",
                    help="demo (the bundled demo scene), synthetic, or a scene file")
    ap.add_argument("--res", type=_parse_res, default=(480, 270),
                    help="bake size WIDTHxHEIGHT (default 480x270, the demo's)")
    ap.add_argument("--spp", type=int, default=4, help="bake samples per pixel")
    add_light_samples_argument(ap)
    ap.add_argument("--threads", type=int, default=None,
                    help="Embree's threads for the all-threads row (default: every core)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--numpy-rays", type=int, default=100000,
                    help="rays the numpy tracer traces (an evenly strided subset)")
    ap.add_argument("--output", default="out/shadow_rays_bench",
                    help="where the demo scene and the bake cache go")
    ap.add_argument("--cache", default=None, help="bake cache to reuse or write")
    ap.add_argument("-o", "--json", default=None, help="also write the JSON here")
    ap.add_argument("--triangles", type=int, default=100000)
    ap.add_argument("--points", type=int, default=200000)
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--light", default="POINT", choices=["POINT", "SPOT", "AREA", "SUN"])
    ap.add_argument("--order", default="rows", choices=["rows", "random"])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    report = bench(args)
    print(table(report))
    line = json.dumps(report)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(line + "\n")
    print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
