"""Benchmark: shadow rays per second, numpy tracer vs the GLSL tracer (llvmpipe here).

    python bench/shadow_rays_bench.py [--triangles 100000] [--points 200000] [--samples 4]
        [--light POINT] [--repeat 3] [--numpy-points N] [--order rows|random]

Builds a scene of about ``--triangles`` triangles (a ground grid and UV spheres above it),
``--points`` shading points on the ground (``--order rows``: sorted in rows of 0.25 units,
like a bake's spatially coherent samples; ``random``: shuffled), and one light with
``--samples`` samples (radius 0.5 for point/spot lights).  Times, as the median of
``--repeat`` runs after a warm-up:

* ``light``: :meth:`GpuShadowTracer.light_visibility` with P/Ng resident in GL buffers
  (dispatch + ``ctx.finish()``; ``light_read`` adds the readback) against
  :func:`compiler.bake.shade.light_visibility` (numpy light evaluation + tracing);
* ``raw``: the same rays as raw rays, :meth:`GpuShadowTracer.trace_rays` (upload,
  trace, readback) against :func:`compiler.bake.bvh.occluded`.

numpy runs on ``--numpy-points`` evenly strided points only (default: all) since it is
slow; its rate is per ray, and the raw GL timing uses the same subset.  Prints one JSON line; ``mismatch`` counts differing flags on the
rays both traced.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from typing import Callable

import numpy as np

from lightspeed.compiler import lights
from lightspeed.compiler import scene as sc
from lightspeed.compiler.backends import glsl
from lightspeed.compiler.backends import numpy_backend as nb
from lightspeed.compiler.bake import bvh as bv
from lightspeed.compiler.bake import shade
from lightspeed.runtime.shadow_rays import GpuShadowTracer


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


def main() -> None:
    """Run the benchmark and print one JSON line."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--triangles", type=int, default=100000)
    ap.add_argument("--points", type=int, default=200000)
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--light", default="POINT", choices=["POINT", "SPOT", "AREA", "SUN"])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--numpy-points", type=int, default=None)
    ap.add_argument("--order", default="rows", choices=["rows", "random"])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    import moderngl

    rng = np.random.default_rng(args.seed)
    geom = build_geometry(args.triangles, rng)
    t0 = time.perf_counter()
    bvh = bv.build_bvh(geom)
    build_s = time.perf_counter() - t0
    n = args.points
    P = np.column_stack([rng.uniform(-5, 5, (n, 2)), np.zeros(n)]).astype(np.float32)
    if args.order == "rows":
        # Neighbouring invocations then trace neighbouring rays (SIMD coherence).
        P = P[np.lexsort((P[:, 0], np.floor((P[:, 1] + 5.0) * 4.0)))]
    Ng = np.tile(np.float32([0, 0, 1]), (n, 1))
    lt = make_light(args.light)
    li = lights.light_instance(lt, args.samples)
    mod = glsl.generate_light_glsl(li.program)
    rec = mod.pack(li.params)
    rays = n * args.samples

    ctx = moderngl.create_context(standalone=True, backend="egl", require=430)
    renderer = ctx.info.get("GL_RENDERER", "")
    t0 = time.perf_counter()
    tracer = GpuShadowTracer(ctx, bvh)
    upload_s = time.perf_counter() - t0
    pbuf, nbuf = ctx.buffer(P.tobytes()), ctx.buffer(Ng.tobytes())
    out = ctx.buffer(reserve=4 * rays)
    try:
        def gpu_light() -> None:
            tracer.light_visibility(mod, rec, args.samples, pbuf, nbuf, out=out)
            ctx.finish()

        t0 = time.perf_counter()
        gpu_light()  # warm-up: compiles the light program
        first_s = time.perf_counter() - t0
        light_s = median_time(gpu_light, args.repeat)
        light_read_s = median_time(lambda: tracer.light_visibility(
            mod, rec, args.samples, pbuf, nbuf, out=out).read(), args.repeat)
        gpu_vis = tracer.light_visibility(mod, rec, args.samples, pbuf, nbuf, out=out).read()

        # numpy on evenly strided points (a prefix would be one strip of the ground).
        sel = np.arange(0, n, -(-n // min(n, args.numpy_points or n)))
        m = len(sel)
        Pm, Ngm = P[sel], Ng[sel]
        ctx_np = shade.ShadowContext(bvh, {}, int(geom.object_id.max()))
        t0 = time.perf_counter()
        ref = shade.light_visibility(ctx_np, sc.SceneSnapshot(), lt, li,
                                     Pm.astype(np.float64), Ngm.astype(np.float64), None, sel)
        np_light_s = time.perf_counter() - t0
        mismatch_light = int((gpu_vis[:, sel] != ref.T).sum())

        # The same rays, raw.
        o, d, tm = [], [], []
        for j in range(args.samples):
            lo = nb.evaluate_light(li, Pm, j, sel)
            L = nb.full(np.asarray(lo["L"], np.float64), m)
            dist = nb.full(np.asarray(lo["distance"], np.float64), m).reshape(m)
            o.append(shade.ray_offset(Pm.astype(np.float64), Ngm.astype(np.float64), L))
            d.append(L)
            tm.append(np.where(np.isfinite(dist), dist, 1e30) * (1.0 - 1e-4))
        o = np.concatenate(o).astype(np.float32)
        d = np.concatenate(d).astype(np.float32)
        tm = np.concatenate(tm).astype(np.float32)
        tracer.trace_rays(o[:256], d[:256], tm[:256])  # warm-up
        raw_s = median_time(lambda: tracer.trace_rays(o, d, tm), args.repeat)
        gpu_hits = tracer.trace_rays(o, d, tm)
        t0 = time.perf_counter()
        np_hits = bv.occluded(bvh, o, d, tm)
        np_raw_s = time.perf_counter() - t0
        mismatch_raw = int((gpu_hits != np_hits).sum())
    finally:
        for b in (pbuf, nbuf, out):
            b.release()
        tracer.release()
        ctx.release()

    np_rays = m * args.samples
    print(json.dumps({
        "device": renderer,
        "triangles": geom.triangle_count, "nodes": bvh.node_count, "depth": tracer.desc.depth,
        "points": n, "order": args.order, "samples": args.samples, "light": args.light,
        "rays": rays,
        "shadowed": round(float(1.0 - gpu_vis.mean()), 4),
        "bvh_build_s": round(build_s, 3), "upload_s": round(upload_s, 3),
        "gl_light_first_s": round(first_s, 3),
        "gl_light_s": round(light_s, 4), "gl_light_read_s": round(light_read_s, 4),
        "gl_light_rays_per_s": round(rays / light_s),
        "gl_raw_s": round(raw_s, 4), "gl_raw_rays_per_s": round(np_rays / raw_s),
        "numpy_rays": np_rays,
        "numpy_light_s": round(np_light_s, 3),
        "numpy_light_rays_per_s": round(np_rays / np_light_s),
        "numpy_raw_s": round(np_raw_s, 3), "numpy_raw_rays_per_s": round(np_rays / np_raw_s),
        "speedup_light": round((np_light_s / np_rays) / (light_s / rays), 1),
        "mismatch_light": mismatch_light, "mismatch_raw": mismatch_raw,
    }))


if __name__ == "__main__":
    main()
