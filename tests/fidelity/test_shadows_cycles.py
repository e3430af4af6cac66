"""Shadows from maps and from rays, both against Cycles.

A small scene built here: a diffuse floor, a cube floating above it (a shadow detached
from its caster) and a cube standing on it (a contact shadow), black world.  Two cases,
one Cycles render each: "sharp" (a spot with zero radius and a sun with zero angle)
and "soft" (a point light with a radius, a sun with an angle and an area light).  Each
case is baked at 64x36 (one shading sample per hit) and shaded with the full reference
shader (``reference.reference_colors``) twice, with ray-traced visibility (the GPU twin of
the numpy tracer) and with visibility from ``runtime.shadow_maps.ShadowMaps`` (1024
texels, per-sample columns), both with ``LIGHT_SAMPLES`` light samples; Cycles renders
the same file at 1024 spp meanwhile in a child process.

Tolerances, DESIGN.md metrics in percent of 8-bit (measured values beside them; bounds
~1.5x, p99 rounded up to whole 1/255 steps): rays ``RAYS`` and maps ``MAPS`` per case
below, the maps' looser by about a texel-wide edge band's worth (the 23 worst pixels
of 64x36 make p99, so a few edge pixels move it in steps of 0.39 %).  On failure the
three images and heat maps (10 % = white) are written into the test's tmp directory.
About 50 s on the shared 2-core machine.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import bpy
import numpy as np
import pytest

from blender_scenes import _common as c
from lightspeed.compiler.bake import shade
from lightspeed.compiler.bake.baker import BakeOptions, bake
from lightspeed.compiler.blendfile import load_blend
from lightspeed.compiler.cycles import render_cycles
from lightspeed.compiler.imageio import read_image, write_image
from lightspeed.compiler.metrics import compare_images, heatmap, srgb_encode
from lightspeed.compiler.reference import reference_colors, reference_visibility
from lightspeed.runtime.shadow_maps import ShadowMaps
from lightspeed.runtime.tracers import GpuTracer

pytestmark = [pytest.mark.blender, pytest.mark.cycles]

RES = (64, 36)
CYCLES_SPP = 1024
LIGHT_SAMPLES = 32

# case -> lights: (name, kind, light data properties, location, energy)
CASES = {
    # Hard lights: sharp shadows only.
    "sharp": [("Spot", "SPOT", {"shadow_soft_size": 0.0, "spot_size": math.radians(80),
                                "spot_blend": 0.2}, (2.5, -2.0, 4.0), 900.0),
              ("Sun", "SUN", {"angle": 0.0}, (-4.0, -1.0, 3.0), 1.5)],
    # Soft lights: penumbrae from a radius, an area and a sun angle.
    "soft": [("Point", "POINT", {"shadow_soft_size": 0.4}, (-1.5, -1.5, 3.5), 500.0),
             ("Sun", "SUN", {"angle": math.radians(10)}, (3.0, -1.0, 5.0), 1.5),
             ("Area", "AREA", {"shape": "RECTANGLE", "size": 1.6, "size_y": 0.8},
              (0.5, 2.0, 3.0), 300.0)],
}
# Bounds on (mean_8bit_pct, p99_8bit_pct).  Measured on llvmpipe / Cycles CPU when set:
# sharp rays 0.107 / 1.18, maps 0.113 / 1.57; soft rays 0.241 / 2.35, maps 0.240 / 2.35
# (maps against rays: sharp 0.016 / 0.39, soft 0.006 / 0.0).
RAYS = {"sharp": (0.16, 1.97), "soft": (0.36, 3.14)}
MAPS = {"sharp": (0.25, 2.75), "soft": (0.45, 3.53)}


def build(case: str, path: Path) -> None:
    """Save the case's scene to ``path``."""
    scene = c.new_scene("shadows", RES)
    scene.world.node_tree.nodes["Background"].inputs["Color"].default_value = (0, 0, 0, 1)
    col = c.collection(scene, "Objects")
    floor_mat, tree = c.new_material("Floor")
    d = c.node(tree, "ShaderNodeBsdfDiffuse", "Diffuse BSDF", (0, 0),
               inputs={"Color": (0.8, 0.8, 0.8, 1.0), "Roughness": 0.0})
    c.link(tree, d, "BSDF", tree.nodes["Material Output"], "Surface")
    box_mat, tree = c.new_material("Box")
    d = c.node(tree, "ShaderNodeBsdfDiffuse", "Diffuse BSDF", (0, 0),
               inputs={"Color": (0.5, 0.3, 0.2, 1.0), "Roughness": 0.0})
    c.link(tree, d, "BSDF", tree.nodes["Material Output"], "Surface")
    floor = c.add_object("Floor", c.grid_mesh("Floor", 10.0, 10.0), col)
    c.assign(floor, floor_mat)
    floating = c.add_object("Floating", c.box_mesh("Floating", (0.9, 0.9, 0.2)), col,
                            (-0.6, 0.0, 1.0), (0, 0, 20))
    c.assign(floating, box_mat)
    standing = c.add_object("Standing", c.box_mesh("Standing", (0.7, 0.7, 0.7)), col,
                            (1.2, 0.6, 0.35), (0, 0, -15))
    c.assign(standing, box_mat)
    for name, kind, props, loc, energy in CASES[case]:
        c.make_light(name, kind, col, loc, (0.0, 0.3, 0.0), energy=energy, **props)
    c.make_camera(scene, (0.0, -6.5, 4.5), (0.0, 0.3, 0.2), lens=35.0)
    bpy.ops.wm.save_as_mainfile(filepath=str(path))


def visibilities(result, lights, ctx) -> tuple[list, list, dict]:
    """Per light: ray-traced (GPU tracer) and shadow-map visibility, and the maps'
    statistics."""
    scene = result.scene
    sctx = shade.shadow_context(scene, result)
    pts = shade.shading_points(result)
    by_name = {lt.name: lt for lt in scene.lights}
    with GpuTracer(ctx, sctx) as tracer:
        rays = reference_visibility(result, lights, tracer, pts)
    maps = ShadowMaps(ctx, sctx, resolution=1024)
    try:
        mapped = [maps.visibility(by_name[li.name], li, pts, shade.receiver_mask(
            scene, by_name[li.name], result.instances, result.sample_instance))
            for li in lights]
        stats = dict(maps.stats)
    finally:
        maps.release()
    return rays, mapped, stats


def _write_failure(where: Path, images: dict[str, np.ndarray], cycles: np.ndarray) -> None:
    write_image(str(where / "cycles.png"), srgb_encode(cycles))
    for name, img in images.items():
        write_image(str(where / f"{name}.png"), srgb_encode(img))
        write_image(str(where / f"{name}_heat.png"), heatmap(img, cycles, 10.0))


@pytest.mark.parametrize("case", list(CASES))
def test_shadows_match_cycles(case: str, tmp_path: Path, gl_ctx) -> None:
    blend = tmp_path / f"{case}.blend"
    build(case, blend)
    exr = tmp_path / "cycles.exr"
    with ThreadPoolExecutor(1) as pool:  # Cycles renders in a child process meanwhile
        job = pool.submit(render_cycles, str(blend), str(exr), spp=CYCLES_SPP, res=RES)
        result = bake(load_blend(str(blend)), BakeOptions(spp=16, shading_rate=0.0,
                                                          resolution=RES),
                      ctx=gl_ctx)
        lights = shade.scene_lights(result.scene, LIGHT_SAMPLES, result.background)
        names = [lt[0] for lt in CASES[case]]
        assert sorted(li.name for li in lights) == sorted(names)  # black world: no world
        rays, mapped, stats = visibilities(result, lights, gl_ctx)
        images = {mode: shade.gather(result, reference_colors(result, lights, vis)
                                     )[..., :3]
                  for mode, vis in (("rays", rays), ("maps", mapped))}
        job.result()
    cycles = read_image(str(exr))[..., :3]
    assert stats["maps_rendered"] == len(lights)  # one map per light
    for li, r in zip(lights, rays):
        assert 0.02 < (r == 0).mean() < 0.6, f"{li.name}: a meaningful test needs shadows"
    metrics = {mode: compare_images(img, cycles) for mode, img in images.items()}
    between = compare_images(images["maps"], images["rays"])
    print(case, {m: (round(v["mean_8bit_pct"], 3), round(v["p99_8bit_pct"], 3))
                 for m, v in metrics.items()},
          "maps vs rays", (round(between["mean_8bit_pct"], 3),
                           round(between["p99_8bit_pct"], 3)),
          "rays differing", {li.name: f"{(m != r).mean():.4%}"
                             for li, m, r in zip(lights, mapped, rays)})
    ok = all(metrics[m]["finite"] and metrics[m]["mean_8bit_pct"] <= b[case][0]
             and metrics[m]["p99_8bit_pct"] <= b[case][1]
             for m, b in (("rays", RAYS), ("maps", MAPS)))
    if not ok:
        _write_failure(tmp_path, images, cycles)
    for mode, bounds in (("rays", RAYS), ("maps", MAPS)):
        m = metrics[mode]
        assert m["finite"], (case, mode)
        assert m["mean_8bit_pct"] <= bounds[case][0], (case, mode, m, str(tmp_path))
        assert m["p99_8bit_pct"] <= bounds[case][1], (case, mode, m, str(tmp_path))
