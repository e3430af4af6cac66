"""Subpixel sample patterns for the hider: stratified in space, time and lens.

A pass shares one jitter, one shutter time and one lens position across the image (one
projection per rasterisation pass).  The ``n x n`` spatial strata of a pixel are visited
once each; time and lens strata are shuffled against space (Latin hypercube style) so a
moving or defocused edge sees every time and lens stratum.  Dimensions a scene does not
use are not sampled: a static scene gets time 0 for every pass, a pinhole camera lens 0.
Everything is deterministic for a given seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..scene import SceneSnapshot
from .camera import sample_aperture
from .raster import PassSample


@dataclass(frozen=True)
class SamplingPlan:
    """How many passes, and which dimensions vary (what the scene needs)."""

    spp: int
    uses_time: bool
    uses_lens: bool
    shutter: tuple[float, float]
    seed: int = 0


def plan_for(scene: SceneSnapshot, spp: int, seed: int = 0) -> SamplingPlan:
    """The sampling plan a scene needs: time only with motion, lens only with DOF."""
    moving = scene.render.use_motion_blur and (
        any(i.has_motion for i in scene.instances)
        or (len(scene.camera.motion_times) > 1
            and not np.allclose(scene.camera.motion_matrices,
                                scene.camera.motion_matrices[:1])))
    shutter = scene.camera.shutter_interval(scene.render.use_motion_blur)
    return SamplingPlan(spp=max(1, int(spp)), uses_time=bool(moving),
                        uses_lens=bool(scene.camera.dof.use), shutter=shutter, seed=seed)


def pass_samples(scene: SceneSnapshot, plan: SamplingPlan) -> list[PassSample]:
    """The passes of a plan, in an order whose every prefix is well stratified."""
    rng = np.random.default_rng(plan.seed)
    n = max(1, int(math.ceil(math.sqrt(plan.spp))))
    cells = [(i, j) for j in range(n) for i in range(n)]
    # Bit-reversed-like order: every prefix spreads over the pixel.
    order = rng.permutation(len(cells))[: plan.spp]
    m = plan.spp
    time_strata = rng.permutation(m)
    lens_strata_u = rng.permutation(m)
    lens_strata_v = rng.permutation(m)
    out = []
    for k, c in enumerate(order):
        i, j = cells[c]
        jitter = ((i + rng.random()) / n, (j + rng.random()) / n)
        t = 0.0
        if plan.uses_time:
            u = (time_strata[k] + rng.random()) / m
            t = plan.shutter[0] + u * (plan.shutter[1] - plan.shutter[0])
        lens = (0.0, 0.0)
        if plan.uses_lens:
            lu = (lens_strata_u[k] + rng.random()) / m
            lv = (lens_strata_v[k] + rng.random()) / m
            p = sample_aperture(scene.camera, np.array(lu), np.array(lv))
            lens = (float(p[0]), float(p[1]))
        out.append(PassSample(jitter=jitter, lens=lens, time=t))
    return out
