"""Benchmark: shadow maps against ray-traced shadows, time per light and error.

    python bench/shadow_maps_bench.py [--triangles 100000] [--width 960 --height 540]
        [--samples 1,16] [--lights POINT,SPOT,AREA,SUN] [--resolution 1024]
        [--taps 16] [--max-steps 16] [--repeat 3] [--seed 0] [-o OUT.json]

The scene is ``bench/shadow_rays_bench.build_geometry`` (a ground grid and UV spheres
above it, about ``--triangles`` triangles); the shading points are ``width x height``
points on the ground in rows (as a bake orders its samples).  Per light type and sample
count, as the median of ``--repeat`` runs after a warm-up (which compiles the shaders):

* ``map_s``: rendering the light's map (a fresh :class:`ShadowMaps` each run, so that
  nothing is reused; faces: 6 point, 5 area, 1 spot and sun);
* ``lookup_s``: :meth:`ShadowMaps.visibility` with the map resident (readback
  included), i.e. the cost of an edit that does not move the light is zero and that of
  a moved light is ``map_s + lookup_s``;
* ``rays_s``: :meth:`GpuShadowTracer.light_visibility` with the points resident
  (readback included);
* error of the maps against the rays: ``rays_differing`` (fraction of (point, sample)
  values that differ) and ``mean_abs`` (mean over points of |mean visibility difference|).

Prints one JSON object per case and a table; ``-o`` writes them all as JSON.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from lightspeed.compiler import lights
from lightspeed.compiler import scene as sc
from lightspeed.compiler.backends import glsl
from lightspeed.compiler.bake import bvh as bv
from lightspeed.runtime.shadow_maps import ShadowMaps
from lightspeed.runtime.shadow_rays import GpuShadowTracer

# A sibling script: ``python bench/shadow_maps_bench.py`` has bench/ first on sys.path.
from shadow_rays_bench import build_geometry, median_time


def make_light(kind: str) -> sc.Light:
    """A soft light above the scene's centre (aimed down and a little sideways)."""
    m = np.eye(4)
    if kind == "SUN":
        c, s = math.cos(0.4), math.sin(0.4)
        m[:3, :3] = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
        return sc.Light("Bench", type="SUN", matrix_world=m, angle=math.radians(5.0))
    m[:3, 3] = (0.5, 0.3, 6.0)
    if kind == "AREA":
        return sc.Light("Bench", type="AREA", matrix_world=m, shape="RECTANGLE", size=2.0,
                        size_y=1.0)
    if kind == "SPOT":
        return sc.Light("Bench", type="SPOT", matrix_world=m, radius=0.5,
                        spot_size=math.radians(120.0))
    return sc.Light("Bench", type="POINT", matrix_world=m, radius=0.5)


def run_case(ctx, geom, bvh, tracer, pts, kind: str, samples: int, args) -> dict:
    """Time and compare one light type at one sample count."""
    lt = make_light(kind)
    li = lights.light_instance(lt, samples)
    mod = glsl.generate_light_glsl(li.program)
    rec = mod.pack(li.params)
    n = len(pts["P"])
    pbuf = ctx.buffer(pts["P"].tobytes())
    nbuf = ctx.buffer(pts["Ng"].tobytes())
    out = ctx.buffer(reserve=4 * n * samples)
    opts = {"resolution": args.resolution, "taps": args.taps, "max_steps": args.max_steps}
    maps = ShadowMaps(ctx, geom, **opts)
    try:
        def trace() -> np.ndarray:
            return tracer.light_visibility(mod, rec, samples, pbuf, nbuf, out=out).read()

        trace()  # warm-up: compiles
        rays_s = median_time(trace, args.repeat)
        ref = trace().T
        got = maps.visibility(lt, li, pts)  # warm-up: compiles, renders the map
        lookup_s = median_time(lambda: maps.visibility(lt, li, pts), args.repeat)
        view = maps.view_for(lt, li, pts)

        def render() -> None:
            fresh = ShadowMaps(ctx, geom, **opts)
            try:
                fresh.map_for(view)
                ctx.finish()
            finally:
                fresh.release()

        render()
        map_s = median_time(render, args.repeat)
        upload_s = median_time(lambda: ShadowMaps(ctx, geom, **opts).release(), 1)
    finally:
        maps.release()
        for b in (pbuf, nbuf, out):
            b.release()
    return {"light": kind, "samples": samples, "points": n, "rays": n * samples,
            "faces": view.faces, "resolution": args.resolution,
            "map_s": round(map_s, 4), "lookup_s": round(lookup_s, 4),
            "maps_moved_s": round(map_s + lookup_s, 4), "rays_s": round(rays_s, 4),
            "geometry_upload_s": round(upload_s, 4),
            "shadowed_rays": round(float(1.0 - ref.mean()), 4),
            "rays_differing": round(float((got != ref).mean()), 5),
            "mean_abs": round(float(np.abs(got.mean(1) - ref.mean(1)).mean()), 5)}


def main() -> None:
    """Run the benchmark; print JSON lines and a table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--triangles", type=int, default=100000)
    ap.add_argument("--width", type=int, default=960)
    ap.add_argument("--height", type=int, default=540)
    ap.add_argument("--samples", default="1,16")
    ap.add_argument("--lights", default="POINT,SPOT,AREA,SUN")
    ap.add_argument("--resolution", type=int, default=1024)
    ap.add_argument("--taps", type=int, default=16)
    ap.add_argument("--max-steps", type=int, default=16)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("-o", "--output", default="")
    args = ap.parse_args()

    import moderngl

    rng = np.random.default_rng(args.seed)
    geom = build_geometry(args.triangles, rng)
    bvh = bv.build_bvh(geom)
    w, h = args.width, args.height
    gx, gy = np.meshgrid(np.linspace(-5, 5, w), np.linspace(-5, 5, h))
    P = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(w * h)]).astype(np.float32)
    pts = {"P": P, "Ng": np.tile(np.float32([0, 0, 1]), (w * h, 1))}
    ctx = moderngl.create_context(standalone=True, backend="egl", require=430)
    renderer = ctx.info.get("GL_RENDERER", "")
    tracer = GpuShadowTracer(ctx, bvh)
    rows = []
    try:
        for kind in args.lights.split(","):
            for s in (int(x) for x in args.samples.split(",")):
                row = {"device": renderer, "triangles": geom.triangle_count,
                       **run_case(ctx, geom, bvh, tracer, pts, kind, s, args)}
                print(json.dumps(row), flush=True)
                rows.append(row)
    finally:
        tracer.release()
        ctx.release()
    print(f"\n{renderer}, {geom.triangle_count} triangles, {w}x{h} points, "
          f"{args.resolution} texels")
    print("light  samples  faces  map_s   lookup_s  rays_s   differing  mean_abs")
    for r in rows:
        print(f"{r['light']:6s} {r['samples']:7d} {r['faces']:6d} {r['map_s']:7.4f} "
              f"{r['lookup_s']:9.4f} {r['rays_s']:8.4f} {r['rays_differing']:10.5f} "
              f"{r['mean_abs']:9.5f}")
    if args.output:
        with open(args.output, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
