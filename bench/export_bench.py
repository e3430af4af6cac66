"""Benchmark: time ``export_scene`` on a scene of N triangles.

    python bench/export_bench.py [--triangles 1000000] [--objects 1] [--repeat 3]

Builds grids of quads (two triangles each) with ``foreach_set``, one UV map, and a
material with a tangent-space Normal Map (so the default ``tangents="auto"`` export
computes MikkTSpace tangents, the most expensive part), then times ``export_scene`` on
the evaluated depsgraph: the median of ``--repeat`` runs, with the per-phase breakdown
of that median run, and the same without tangents.  Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import bpy
import numpy as np

from lightspeed.addon.engine.export import export_scene


def _grid(name: str, nx: int, ny: int, offset: float) -> bpy.types.Mesh:
    """A mesh of nx * ny quads on a gently curved sheet, with one UV map."""
    xs = np.linspace(0.0, 1.0, nx + 1, dtype=np.float32)
    ys = np.linspace(0.0, 1.0, ny + 1, dtype=np.float32)
    gx, gy = np.meshgrid(xs, ys, indexing="xy")
    pos = np.stack([gx.ravel() + offset, gy.ravel(),
                    0.05 * np.sin(7.0 * gx.ravel()) * np.cos(5.0 * gy.ravel())], axis=1)
    i = np.arange(nx)[None, :]
    j = np.arange(ny)[:, None]
    v0 = (j * (nx + 1) + i).ravel()
    quads = np.stack([v0, v0 + 1, v0 + nx + 2, v0 + nx + 1], axis=1).astype(np.int32)
    me = bpy.data.meshes.new(name)
    me.vertices.add(len(pos))
    me.loops.add(quads.size)
    me.polygons.add(len(quads))
    me.vertices.foreach_set("co", pos.astype(np.float32).ravel())
    me.loops.foreach_set("vertex_index", quads.ravel())
    me.polygons.foreach_set("loop_start", np.arange(0, quads.size, 4, dtype=np.int32))
    uv = me.uv_layers.new(name="UVMap")
    uv.uv.foreach_set("vector", pos[quads.ravel(), :2].astype(np.float32).ravel())
    me.polygons.foreach_set("use_smooth", np.ones(len(quads), dtype=bool))
    me.update(calc_edges=True)
    return me


def _material() -> bpy.types.Material:
    mat = bpy.data.materials.new("BenchNormalMapped")
    nt = mat.node_tree
    bsdf = nt.nodes["Principled BSDF"]
    nmap = nt.nodes.new("ShaderNodeNormalMap")  # space TANGENT: needs UV tangents
    nt.links.new(nmap.outputs["Normal"], bsdf.inputs["Normal"])
    return mat


def build_scene(triangles: int, objects: int) -> tuple[int, float]:
    """Build the benchmark scene; returns (triangle count, build seconds)."""
    t0 = time.perf_counter()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.location = (0.5 * objects, -3.0, 2.0)
    scene.collection.objects.link(cam)
    scene.camera = cam
    mat = _material()
    quads_per_object = max(1, triangles // (2 * objects))
    nx = max(1, int(math.sqrt(quads_per_object)))
    ny = max(1, quads_per_object // nx)
    total = 0
    for k in range(objects):
        me = _grid(f"Grid{k}", nx, ny, offset=1.1 * k)
        me.materials.append(mat)
        ob = bpy.data.objects.new(f"Grid{k}", me)
        scene.collection.objects.link(ob)
        total += 2 * nx * ny
    bpy.context.evaluated_depsgraph_get()
    return total, time.perf_counter() - t0


def _timed(repeat: int, tangents: str) -> tuple[float, dict[str, float], list[float]]:
    runs = []
    for _ in range(repeat):
        timings: dict[str, float] = {}
        dg = bpy.context.evaluated_depsgraph_get()
        t0 = time.perf_counter()
        export_scene(dg, tangents=tangents, timings=timings)
        runs.append((time.perf_counter() - t0, timings))
    runs.sort(key=lambda r: r[0])
    median, breakdown = runs[len(runs) // 2]
    return median, breakdown, [r[0] for r in runs]


def main(argv: list[str] | None = None) -> dict[str, object]:
    """Run the benchmark and print one JSON line; returns the result."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--triangles", type=int, default=1_000_000)
    ap.add_argument("--objects", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    tris, build_s = build_scene(args.triangles, max(1, args.objects))
    median, breakdown, runs = _timed(args.repeat, "auto")
    median_nt, breakdown_nt, runs_nt = _timed(args.repeat, "none")
    keys = ("mesh_read", "normals", "uvs", "attributes", "tangents", "orco")
    result = {
        "bench": "export",
        "triangles": tris,
        "objects": args.objects,
        "build_s": round(build_s, 3),
        "export_s": round(median, 4),
        "export_runs_s": [round(r, 4) for r in runs],
        "breakdown_s": {k: round(breakdown.get(k, 0.0), 4) for k in keys}
        | {"other": round(median - sum(breakdown.get(k, 0.0) for k in keys), 4)},
        "export_without_tangents_s": round(median_nt, 4),
        "breakdown_without_tangents_s": {k: round(breakdown_nt.get(k, 0.0), 4)
                                         for k in keys if k != "tangents"},
        "triangles_per_s": round(tris / median),
        "blender": bpy.app.version_string,
    }
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
