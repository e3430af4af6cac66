"""The one reference renderer: the tracer protocol, the numpy tracer, the fallback, the
sample-count defaults (``compiler.reference``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lightspeed.compiler.bake import shade
from lightspeed.compiler.bake.baker import BakeOptions, bake
from lightspeed.compiler.bake.shadow_sampling import FULL_RULE
from lightspeed.compiler.lights import default_light_samples
from lightspeed.compiler.reference import (WORLD_SAMPLES, CpuTracer, ShadowTracer,
                                           reference_visibility, render_reference)
from lightspeed.compiler.scene import LinkSet, Light, World
from tests.support.synthetic import scene as _scene

CPU = shade.resolve_cpu_tracer()  # the CPU tracer's name: embree (CI) or numpy


def _lights() -> list[Light]:
    """The synthetic scene's point and sun, plus an area light whose shadows only the
    box casts (shadow linking) and a shadowless spot that reaches only the floor."""
    base = _scene().lights
    area = np.eye(4)
    area[:3, 3] = (-1.0, 0.5, 2.5)
    spot = np.eye(4)
    spot[:3, 3] = (0.5, 0.5, 3.0)
    return base + [
        Light("Panel", type="AREA", energy=150.0, size=0.8, size_y=0.5, matrix_world=area,
              blockers=LinkSet("Blockers", include=["Box"])),
        Light("Spot", type="SPOT", energy=300.0, radius=0.1, matrix_world=spot,
              cast_shadow=False, receivers=LinkSet("Receivers", include=["Floor"]))]


@pytest.fixture(scope="module")
def baked(gl_ctx):
    """Opaque and see-through (alpha 0.4 box) bakes of the scene with every light and
    a world."""
    out = {}
    for name, alpha in (("opaque", 1.0), ("transparent", 0.4)):
        sc = dataclasses.replace(_scene(alpha=alpha), lights=_lights(),
                                 world=World(color=(0.08, 0.09, 0.1)))
        out[name] = bake(sc, BakeOptions(spp=2, resolution=(32, 20)), ctx=gl_ctx)
    return out


class Recording:
    """A tracer that delegates to numpy and records what it was asked; it supports
    the lights named in ``only`` (None: all) and may return zeros (``dark``)."""

    name = "recording"

    def __init__(self, result, only: set[str] | None = None, dark: bool = False) -> None:
        self.inner = CpuTracer.for_bake(result)
        self.shadows = self.inner.shadows
        self.only, self.dark = only, dark
        self.calls: dict[str, dict] = {}
        self.released = False

    def supports(self, light: Light) -> bool:
        return self.only is None or light.name in self.only

    def visibility(self, P, Ng, instance, light, blockers, receivers, index=None,
                   first_sample=0) -> np.ndarray:
        # The call over every point (adaptive sampling's second call is a subset).
        if index is None:
            self.calls[light.name] = {"samples": instance.samples, "blockers": blockers,
                                      "receivers": receivers, "n": len(P)}
        vis = self.inner.visibility(P, Ng, instance, light, blockers, receivers, index,
                                    first_sample)
        return np.zeros_like(vis) if self.dark else vis

    def release(self) -> None:
        self.released = True


def test_tracers_satisfy_the_protocol(baked) -> None:
    assert isinstance(CpuTracer.for_bake(baked["opaque"]), ShadowTracer)
    assert isinstance(Recording(baked["opaque"]), ShadowTracer)
    assert not isinstance(object(), ShadowTracer)


def test_default_sample_counts_are_the_sessions(baked) -> None:
    """16 samples for every light with an extent (here all: a point of radius 0.2, a
    sun of 3 degrees, a square panel), the world ``shade.WORLD_SAMPLES`` (the session's
    default): the reference's defaults are read from the same places."""
    result = baked["opaque"]
    tracer = Recording(result)
    stats: dict = {}
    render_reference(result, result.scene.lights, tracer, stats=stats,
                     shadow_rule=FULL_RULE)  # every sample of every light, in one call
    samples = {name: c["samples"] for name, c in tracer.calls.items()}
    assert samples == {"Key": 16, "Sun": 16, "Panel": 16, shade.WORLD_LIGHT: WORLD_SAMPLES}
    assert samples["Key"] == default_light_samples(result.scene.lights[0])
    assert WORLD_SAMPLES == shade.WORLD_SAMPLES
    # The shadowless spot is never traced; every traced light is named in the stats.
    assert stats["tracers"] == {n: "recording" for n in samples}
    assert stats["shadows_s"] >= 0 and stats["shading_s"] > 0
    tracer.calls.clear()
    render_reference(result, result.scene.lights, tracer, light_samples=3, world_samples=5,
                     shadow_rule=FULL_RULE)
    assert {n: c["samples"] for n, c in tracer.calls.items()} == \
        {"Key": 3, "Sun": 3, "Panel": 3, shade.WORLD_LIGHT: 5}


def test_tracer_gets_the_linking_masks(baked) -> None:
    result = baked["opaque"]
    tracer = Recording(result)
    render_reference(result, result.scene.lights, tracer)
    panel = result.scene.light("Panel")
    expected = shade.blocker_mask(tracer.shadows, result.scene, panel)
    assert expected is not None and not expected.all()
    assert np.array_equal(tracer.calls["Panel"]["blockers"], expected)
    assert tracer.calls["Key"]["blockers"] is None
    assert tracer.calls["Key"]["n"] == len(result.sample_triangle)
    assert not tracer.released  # the caller owns the tracer


def test_the_tracer_decides_and_unsupported_lights_fall_back_to_numpy(baked) -> None:
    result = baked["opaque"]
    lights = result.scene.lights
    ref = render_reference(result, lights, CpuTracer.for_bake(result))
    assert np.array_equal(render_reference(result, lights), ref)  # None: numpy
    assert np.array_equal(render_reference(result, lights, Recording(result)), ref)
    # A tracer that supports nothing is never asked: bit-equal to numpy.
    none = Recording(result, only=set(), dark=True)
    stats: dict = {}
    assert np.array_equal(render_reference(result, lights, none, stats=stats), ref)
    assert none.calls == {} and set(stats["tracers"].values()) == {CPU}
    # A dark tracer for the sun only: the sun's shadows are what it says, the others
    # numpy's -- darker than the reference, and only there.
    dark = Recording(result, only={"Sun"}, dark=True)
    stats = {}
    img = render_reference(result, lights, dark, stats=stats)
    assert set(dark.calls) == {"Sun"}
    assert stats["tracers"]["Sun"] == "recording" and stats["tracers"]["Key"] == CPU
    assert (img[..., :3] <= ref[..., :3] + 1e-6).all()
    assert (ref[..., :3] - img[..., :3]).max() > 0.05 * ref[..., :3].max()
    no_sun = render_reference(result, [lt for lt in lights if lt.name != "Sun"])
    assert np.allclose(img[..., :3], no_sun[..., :3], rtol=1e-5, atol=1e-6)


def test_a_wrong_shape_is_refused(baked) -> None:
    class Short(Recording):
        def visibility(self, *args, **kwargs) -> np.ndarray:
            return super().visibility(*args, **kwargs)[:-1]

    result = baked["opaque"]
    with pytest.raises(ValueError, match="returned visibility"):
        render_reference(result, result.scene.lights, Short(result))


def test_numpy_tracer_is_light_visibility(baked) -> None:
    """The numpy tracer traces exactly ``shade.light_visibility``'s rays, linking and
    transparent shadows included."""
    for result in baked.values():
        tracer = CpuTracer.for_bake(result)
        scene = result.scene
        pts = shade.shading_points(result)
        P, Ng = pts["P"].astype(np.float64), pts["Ng"].astype(np.float64)
        for li in shade.scene_lights(scene, None, result.background, 4):
            lt = scene.light(li.name) if li.name != shade.WORLD_LIGHT else \
                Light(shade.WORLD_LIGHT, type="SUN")
            if not lt.cast_shadow:
                continue
            recv = shade.receiver_mask(scene, lt, result.instances, result.sample_instance)
            want = shade.light_visibility(tracer.shadows, scene, lt, li, P, Ng, recv)
            got = tracer.visibility(pts["P"], pts["Ng"], li, lt,
                                    shade.blocker_mask(tracer.shadows, scene, lt), recv)
            assert got.dtype == np.float32 and np.array_equal(got, want), li.name
    # The see-through box lets part of the light through: transparent shadows.
    vis = reference_visibility(baked["transparent"], shade.scene_lights(
        baked["transparent"].scene, None))
    key = vis[[lt.name for lt in baked["transparent"].scene.lights].index("Key")]
    assert ((key > 0.05) & (key < 0.95)).any()
    assert CpuTracer.for_bake(baked["transparent"]).shadows.transparent is not None


def test_lights_are_the_ones_given(baked) -> None:
    """The image is of the lights passed (a session's edited ones), linear in them."""
    result = baked["opaque"]
    key = result.scene.light("Key")
    none = render_reference(result, [])[..., :3]
    one = render_reference(result, [key])[..., :3] - none
    two = render_reference(result, [dataclasses.replace(key, energy=2 * key.energy)]
                           )[..., :3] - none
    assert one.max() > 0.1 * none.max()
    assert np.allclose(two, 2 * one, rtol=1e-4, atol=1e-6 * one.max())
