"""Adaptive shadow sampling against every light sample traced everywhere, on every bundled
scene (issue #15: at most 0.1 % mean and 1 % p99, 8-bit).

Each ``blender_scenes`` scene is baked at 160x90 (micro-polygons of several pixels, as an
artist sees them) and its visibility computed by the in-house reference twice, with
Embree: by the adaptive rule (``compiler.bake.shadow_sampling.DEFAULT_RULE``, what the
session and the reference use) and by ``FULL_RULE``; both are shaded with the full
programs (lights whose visibility came out identical once, for both) and gathered.  The thin casters are in ``tests/compiler/test_shadow_sampling.py``.
``-s`` prints each scene's figures and the share of shading samples found uncertain.

Measured (2026-12-21, every light with an extent at 16 samples, the dilation around each
sample's home pixel: ``PixelNeighbours``): p99 0 on every scene, means 0-0.0022 %
(fine_geometry; max_rel 0.021 there, one pixel), uncertain shares at 160x90 basic 0.22-
0.58, demo 0.24-0.35, many_lights 0.10-0.50, fine_geometry 0.83 / 0.91 (0.51-0.55 on the
demo with the footprint dilation before).

Measured (2026-12-20): adaptive equals full to 8 bits on every scene (mean and p99 0;
many_lights max_rel 3.3e-6, detail_textures mean 2.7e-5 %).  Uncertain shares at this
size are high (basic 0.76, demo 0.42, many_lights 0.27-0.68): the two-pixel dilation is
a larger part of a small frame; the demo at 960x540 finds 14.6 % uncertain (6.3 rays
per shading sample instead of 16).
"""

from __future__ import annotations

from pathlib import Path

import bpy  # noqa: F401 - scenes are built in-process
import numpy as np
import pytest

import blender_scenes
from lightspeed.compiler.bake import shade
from lightspeed.compiler.bake.baker import BakeOptions, bake
from lightspeed.compiler.bake.shadow_sampling import DEFAULT_RULE, FULL_RULE, adaptable
from lightspeed.compiler.blendfile import load_blend
from lightspeed.compiler.metrics import compare_images
from lightspeed.compiler.reference import CpuTracer, reference_colors, reference_visibility

pytest.importorskip("embreex")  # CI has it (pyproject); a skip there is a failure

RES = (160, 90)
MEAN_PCT, P99_PCT = 0.1, 1.0  # issue #15's bound on adaptive vs full
#: The share of shading samples found uncertain must stay under this (the rule saves
#: rays); fine_geometry's strands shadow almost everything at 160x90 (its point and spot
#: lights have 16 samples since 2026-12-21: Key 0.83, Rim 0.91 uncertain; with adaptive
#: antialiasing since 2026-12-22 more of its shading samples lie on the strands, where
#: every sample is uncertain: Key 0.957, Rim 0.981).
MAX_UNCERTAIN = {"fine_geometry": 0.99}


@pytest.mark.parametrize("name", blender_scenes.SCENES)
def test_adaptive_matches_full_sampling(name: str, tmp_path: Path, gl_ctx) -> None:
    blend = tmp_path / f"{name}.blend"
    blender_scenes.save(name, str(blend))
    result = bake(load_blend(str(blend)), BakeOptions(spp=4, resolution=RES), ctx=gl_ctx)
    instances = shade.scene_lights(result.scene, None, result.background, shade.WORLD_SAMPLES)
    pts = shade.shading_points(result)
    tracer = CpuTracer.for_bake(result)
    try:
        costs: dict = {}
        adaptive = reference_visibility(result, instances, tracer, pts, rule=DEFAULT_RULE,
                                        costs=costs)
        full = reference_visibility(result, instances, tracer, pts, rule=FULL_RULE)
    finally:
        tracer.release()
    # Lights whose visibility came out the same are shaded once, for both images.
    same = [k for k, (a, f) in enumerate(zip(adaptive, full))
            if a is None or np.array_equal(a, f)]
    other = [k for k in range(len(instances)) if k not in same]
    base = reference_colors(result, [instances[k] for k in same], [full[k] for k in same])
    images = [shade.gather(result, base + (reference_colors(
        result, [instances[k] for k in other], [v[k] for k in other], emission=False)
        if other else 0.0))[..., :3] for v in (adaptive, full)]
    m = compare_images(*images)
    n = len(result.sample_triangle)
    soft = {li.name: costs[li.name][1] / n for li in instances
            if li.name in costs and adaptable(li, DEFAULT_RULE)}
    print(f"{name}: mean {m['mean_8bit_pct']:.3g} p99 {m['p99_8bit_pct']:.3g} max_rel "
          f"{m['max_rel']:.3g}; uncertain share {soft}")
    if m["mean_8bit_pct"] > MEAN_PCT or m["p99_8bit_pct"] > P99_PCT:
        from lightspeed.compiler.imageio import write_image
        from lightspeed.compiler.metrics import heatmap, srgb_encode

        write_image(str(tmp_path / "adaptive.png"), srgb_encode(images[0]))
        write_image(str(tmp_path / "full.png"), srgb_encode(images[1]))
        write_image(str(tmp_path / "heat.png"), heatmap(images[0], images[1], 10.0))
    assert m["mean_8bit_pct"] <= MEAN_PCT, (name, m, f"images in {tmp_path}")
    assert m["p99_8bit_pct"] <= P99_PCT, (name, m, f"images in {tmp_path}")
    # Where it applies, the rule saves rays (the scene's soft lights are not all penumbra).
    assert all(share < MAX_UNCERTAIN.get(name, 0.9) for share in soft.values()), (name, soft)
    for v_a, v_f in zip(adaptive, full):
        if v_a is not None:  # the first samples are the full trace's, exactly
            k = DEFAULT_RULE.first(v_f.shape[1])
            assert np.array_equal(v_a[:, :k], v_f[:, :k])
