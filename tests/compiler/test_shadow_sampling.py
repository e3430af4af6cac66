"""Adaptive shadow sampling (``compiler.bake.shadow_sampling``): the rule's parts, and
scenes built to break it (a thin pole, small balls under a big light, contact shadows),
where adaptive and full sampling must agree within the bar of issue #15 (0.1 % mean,
1 % p99, 8-bit) while tracing far fewer rays."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from lightspeed.compiler.backends.numpy_backend import LightInstance
from lightspeed.compiler.bake import shade
from lightspeed.compiler.bake.baker import BakeOptions, bake
from lightspeed.compiler.bake.shadow_sampling import (DEFAULT_RULE, FULL_RULE, AdaptiveRule,
                                                      PixelNeighbours, adaptable,
                                                      adaptive_visibility, horizon_straddles)
from lightspeed.compiler.lights import light_instance
from lightspeed.compiler.metrics import compare_images, srgb_encode
from lightspeed.compiler.reference import CpuTracer, render_reference
from lightspeed.compiler.scene import (Camera, Instance, Light, RenderSettings,
                                       SceneSnapshot)
from tests.support.stresslib import box_mesh
from tests.support.synthetic import grid, principled


def _area(size: float = 2.0, z: float = 2.0) -> Light:
    m = np.eye(4)
    m[2, 3] = z
    return Light("Big", type="AREA", energy=300.0, size=size, size_y=size, shape="SQUARE",
                 matrix_world=m)


def test_rule_first_samples() -> None:
    assert DEFAULT_RULE.first(16) == 4 and DEFAULT_RULE.first(64) == 16
    assert DEFAULT_RULE.first(1) == 1 and DEFAULT_RULE.first(4) == 4
    assert FULL_RULE.first(16) == 16
    assert adaptable(light_instance(_area()))
    assert not adaptable(light_instance(_area()), FULL_RULE)
    point = Light("P", type="POINT", radius=0.1, matrix_world=np.eye(4))
    assert adaptable(light_instance(point))  # a radius: 16 samples by default
    assert not adaptable(light_instance(point, 1))  # one sample: nothing to save
    hard = Light("H", type="POINT", radius=0.0, matrix_world=np.eye(4))
    assert light_instance(hard).samples == 1 and not adaptable(light_instance(hard))
    world = shade.world_light((0.1, 0.1, 0.1), 16)
    assert not adaptable(world)  # half its sphere is always below the horizon


def test_horizon_straddles() -> None:
    li = light_instance(_area(size=2.0, z=2.0))  # the square [-1, 1]^2 at z = 2
    P = np.array([[0, 0, 0], [0, 0, 2.0], [5, 0, 2.0], [0, 0, 0]], float)
    Ng = np.array([[0, 0, 1], [1, 0, 0], [1, 0, 0], [1, 0, 0]], float)
    # Below it facing up: whole; at its height facing +x from its centre: split; beside
    # it facing +x: all behind; at the origin facing +x: split (x from -1 to 1).
    assert horizon_straddles(li, P, Ng).tolist() == [False, True, False, True]
    sph = light_instance(Light("S", type="POINT", radius=0.5,
                               matrix_world=np.diag([1.0, 1, 1, 1])), 16)
    P = np.array([[0, 0, -1.0], [0, 0, -0.2]])  # 1 m and 0.2 m below its centre
    Ng = np.array([[0, 0, 1.0], [0, 0, 1.0]])
    assert horizon_straddles(sph, P, Ng).tolist() == [False, True]
    P2 = np.array([[0.3, 0, -1.0]])
    assert horizon_straddles(sph, P2, np.array([[1.0, 0, 0]])).tolist() == [True]
    sun = LightInstance(light_instance(Light("Sun", type="SUN", angle=0.2,
                                             matrix_world=np.eye(4))).program,
                        {"direction": (0.0, 0.0, -1.0), "angle": 0.2}, 16, "Sun")
    Ng = np.array([[0, 0, 1.0], [1, 0, 0.05], [1, 0, 0.5]])
    assert horizon_straddles(sun, np.zeros((3, 3)), Ng).tolist() == [False, True, False]


def _ifb(width: int, height: int, wide: bool = True) -> SimpleNamespace:
    """One sample per pixel; ``wide``: sample 0 also in the last pixel (a wide
    footprint)."""
    npix = width * height
    sample = np.concatenate([np.arange(npix), [0] if wide else []]).astype(np.uint32)
    offsets = np.arange(npix + 1, dtype=np.int64)
    offsets[-1] = len(sample)
    return SimpleNamespace(width=width, height=height, offsets=offsets, sample=sample,
                           weight=np.ones(len(sample), np.float32))


def test_pixel_neighbours_dilate() -> None:
    nb = PixelNeighbours(_ifb(8, 6), 48)
    flags = np.zeros(48, bool)
    flags[2 * 8 + 3] = True  # pixel (x 3, y 2)
    out = nb.dilate(flags, 1).reshape(6, 8)
    assert out.sum() == 9 and out[1:4, 2:5].all()
    assert nb.dilate(flags, 0).sum() == 1
    # Sample 0 is in the last pixel's list too, with the same weight: its home is its
    # first pixel, and only that pixel's neighbourhood comes along.
    f0 = np.zeros(48, bool)
    f0[0] = True
    out = nb.dilate(f0, 1).reshape(6, 8)
    assert out[0:2, 0:2].all() and out.sum() == 4
    assert not nb.dilate(np.zeros(48, bool), 3).any()
    # Weights choose the home: with the last pixel's entry heavier, it is there.
    ifb = _ifb(8, 6)
    ifb.weight = np.concatenate([np.full(48, 0.5), [0.9]]).astype(np.float32)
    out = PixelNeighbours(ifb, 48).dilate(f0, 1).reshape(6, 8)
    assert out[0, 0] and out[4:6, 6:8].all() and out.sum() == 5


def test_adaptive_visibility_fills_only_agreeing_samples() -> None:
    """Certain samples take the agreed value, uncertain ones and their neighbours trace
    the rest of their samples (the prefix is not traced again); the cost is counted."""
    w, h = 10, 1
    nb = PixelNeighbours(_ifb(w, h, wide=False), w)
    li = light_instance(_area())
    truth = np.ones((w, 16), np.float32)
    truth[5, 9] = 0.0  # a caster the first four samples miss at sample 5 ...
    truth[7, 2] = 0.0  # ... and one they see at sample 7
    calls = []

    def trace(idx, k, start=0):
        calls.append((None if idx is None else idx.tolist(), start, k))
        rows = truth if idx is None else truth[idx]
        return rows[:, start:k].copy()

    P = np.tile([0.0, 0.0, 0.0], (w, 1))
    Ng = np.tile([0.0, 0.0, 1.0], (w, 1))
    res = adaptive_visibility(trace, li, P, Ng, nb, AdaptiveRule(radius=2))
    assert calls == [(None, 0, 4), ([5, 6, 7, 8, 9], 4, 16)]
    assert np.array_equal(res.visibility, truth)  # 5's miss is 2 pixels from 7
    assert res.uncertain == 5 and res.rays == 10 * 4 + 5 * 12 and res.first == 4
    calls.clear()
    res = adaptive_visibility(trace, li, P, Ng, nb, AdaptiveRule(radius=1))
    assert calls[1] == ([6, 7, 8], 4, 16)
    assert res.visibility[5, 9] == 1.0  # what a radius too small loses
    calls.clear()
    res = adaptive_visibility(trace, li, P, Ng, nb, FULL_RULE)
    assert calls == [(None, 0, 16)] and np.array_equal(res.visibility, truth)


# ----------------------------------------------------------------------- break-it scenes


def _box_matrix(lo, hi) -> np.ndarray:
    """The transform that puts ``stresslib.box_mesh``'s -1..1 cube at ``lo``..``hi``."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    m = np.diag([*((hi - lo) / 2), 1.0])
    m[:3, 3] = (hi + lo) / 2
    return m


def _casters() -> dict[str, list[tuple[float, float, float, float, float, float]]]:
    return {
        "pole": [(-0.02, -0.02, 0.0, 0.02, 0.02, 0.8)],  # 4 cm thick, 0.8 m tall
        "balls": [(x - 0.05, y - 0.05, 0.2, x + 0.05, y + 0.05, 0.3)  # 10 cm, 0.2 m up
                  for x in (-0.6, 0.0, 0.6) for y in (-0.5, 0.3)],
        "contact": [(-0.5, -0.4, 0.0, 0.3, 0.4, 0.25)],  # a block on the floor
    }


def _scene(which: str) -> SceneSnapshot:
    cam = Camera(matrix_world=np.array([[1, 0, 0, 0], [0, 0.8, -0.6, -3.2],
                                        [0, 0.6, 0.8, 3.6], [0, 0, 0, 1.0]]))
    meshes = {"floor": grid(24, 0.0, 2.0), "box": box_mesh()}
    mats = {"Floor": principled("Floor", (0.7, 0.7, 0.7), 0.6),
            "Caster": principled("Caster", (0.3, 0.4, 0.8), 0.4)}
    insts = [Instance("Floor", "Floor", "floor", 1, materials=["Floor"])]
    for k, (x0, y0, z0, x1, y1, z1) in enumerate(_casters()[which]):
        insts.append(Instance(f"c{k}", f"c{k}", "box", 2 + k, materials=["Caster"],
                              matrix_world=_box_matrix((x0, y0, z0), (x1, y1, z1))))
    return SceneSnapshot(render=RenderSettings(resolution_x=160, resolution_y=90),
                         camera=cam, meshes=meshes, materials=mats, instances=insts,
                         lights=[_area(size=2.0, z=2.0)])


#: Most of the shading samples the rule may find uncertain here (measured 0.25, 0.31 and
#: 0.17: soft shadows under a light 2 m wide are wide penumbrae).
MAX_UNCERTAIN = {"pole": 0.35, "balls": 0.45, "contact": 0.25}


@pytest.mark.parametrize("which", sorted(_casters()))
def test_adaptive_matches_full_on_scenes_built_to_break_it(which: str) -> None:
    result = bake(_scene(which), BakeOptions(spp=4, resolution=(160, 90)))
    lights = result.scene.lights
    tracer = CpuTracer.for_bake(result)
    try:
        stats: dict = {}
        adaptive = render_reference(result, lights, tracer, stats=stats)[..., :3]
        full = render_reference(result, lights, tracer, shadow_rule=FULL_RULE)[..., :3]
    finally:
        tracer.release()
    m = compare_images(adaptive, full)
    n = len(result.sample_triangle)
    share = stats["shadow_uncertain"]["Big"] / n
    assert m["mean_8bit_pct"] <= 0.1 and m["p99_8bit_pct"] <= 1.0, (which, m, share)
    # No pixel far off either: measured 0 at radius 2; a radius of 0 leaves pixels 2 %
    # off on the pole and 18 % at the contact (the dilation is what catches casters
    # between agreeing samples).
    worst = float(np.abs(np.round(srgb_encode(adaptive) * 255)
                         - np.round(srgb_encode(full) * 255)).max() / 2.55)
    assert worst <= 1.0, (which, worst, share)
    assert share <= MAX_UNCERTAIN[which], (which, share)  # it saves rays
    # The caster's shadow is there at all (the scene tests something).
    unshadowed = render_reference(result, [dataclasses.replace(lt, cast_shadow=False)
                                           for lt in lights])[..., :3]
    assert ((unshadowed - full) / np.maximum(unshadowed, 1e-6)).max() > 0.1, which
