"""Sharp glossy lobes sample directions themselves, combined with the lights' samples
by the balance heuristic (``closures.glossy_sampler``, ``ir.MIS_OUTPUTS``): the
sampler's density, the rectangle light's evaluation, unbiasedness and noise against
light sampling alone, and GL against numpy."""

from __future__ import annotations

import numpy as np
import pytest

from lightspeed.compiler import closures, ir, lights
from lightspeed.compiler.backends import glsl, glsl_kernel
from lightspeed.compiler.backends import numpy_backend as nb
from lightspeed.compiler.ir import COLOR
from lightspeed.compiler.program import compile_material
from tests.compiler.test_glsl_backend import run_kernel

RECT = {"location": (0.0, 0.0, 2.0), "direction": (0.0, 0.0, -1.0), "size": 1.5,
        "size_y": 0.6, "energy": 100.0, "axis_u": (1.0, 0.0, 0.0), "axis_v": (0.0, 1.0, 0.0)}


def _unit(v: np.ndarray) -> np.ndarray:
    return (v / np.linalg.norm(v, axis=-1, keepdims=True)).astype(np.float32)


def _sphere_grid(m: int) -> np.ndarray:
    """``m`` directions evenly over the sphere (a Fibonacci lattice): quadrature weights
    ``4 pi / m``."""
    i = np.arange(m) + 0.5
    z = 1.0 - 2.0 * i / m
    r = np.sqrt(1.0 - z * z)
    phi = np.pi * (1.0 + 5.0 ** 0.5) * i
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z]).astype(np.float32)


def _material(alpha: float, coat: float | None = None, base=(0.3, 0.3, 0.3)) -> ir.Program:
    with ir.origin_scope("Mat", "BSDF"):
        surf = ir.closure_add(
            ir.bsdf_diffuse(ir.param("Mat.BSDF.Base Color", COLOR, base), ir.geom("N")),
            ir.bsdf_ggx(ir.color(1, 1, 1), ir.geom("N"), ir.const(alpha), fresnel="schlick",
                        f0=ir.color(0.04, 0.04, 0.04), f90=ir.color(1, 1, 1)))
        if coat is not None:
            surf = ir.closure_add(surf, ir.bsdf_ggx(
                ir.color(1, 1, 1), ir.geom("N"), ir.const(coat), fresnel="schlick",
                f0=ir.color(0.04, 0.04, 0.04), f90=ir.color(1, 1, 1)))
    return ir.surface_program("Mat", surf)


@pytest.mark.parametrize("alpha,cos_v", [(0.005, 0.9), (0.04, 0.5), (0.03, 0.2)])
def test_the_lobes_directions_have_the_density_it_states(alpha: float, cos_v: float) -> None:
    """The pdf integrates to 1 over the sphere (quadrature), the sampler's directions
    average a test function as the pdf weighs it, and each sample's pdf is the pdf
    program's value at its direction."""
    m = 2_000_000
    d = _sphere_grid(m)
    N = np.tile(np.float32([0, 0, 1]), (m, 1))
    V = np.tile(np.float32([np.sqrt(1 - cos_v ** 2), 0, cos_v]), (m, 1))
    lobe = nb.GlossyLobe(np.full(m, alpha, np.float32), N, V)
    pdf = lobe.pdf(d).astype(np.float64)
    assert abs(pdf.mean() * 4 * np.pi - 1.0) < 2e-3
    rng = np.random.default_rng(1)
    wi, p = lobe.sample(rng.random((m, 2)).astype(np.float32))
    assert np.isfinite(wi).all() and np.all(p > 0)
    np.testing.assert_allclose(lobe.pdf(wi), p, rtol=1e-5)

    def g(w: np.ndarray) -> np.ndarray:
        w = w.astype(np.float64)
        return np.maximum(w[:, 2], 0) ** 2 + 0.3 * w[:, 0] + 0.2 * w[:, 1] ** 2

    sampled = g(wi)
    want = (g(d) * pdf).mean() * 4 * np.pi
    assert abs(sampled.mean() - want) < 4 * sampled.std() / np.sqrt(m) + 1e-4
    assert lobe.active.all()
    # Rough lobes and views from below leave it to the lights.
    assert not nb.GlossyLobe(np.full(2, 0.2, np.float32), N[:2], V[:2]).active.any()
    assert not nb.GlossyLobe(np.full(2, alpha, np.float32), N[:2], -V[:2]).active.any()


def _evaluates_to_its_samples(li: nb.LightInstance, P: np.ndarray, Ng: np.ndarray,
                              rtol: float) -> nb.LightEval:
    """Asserts the light is described at every point and that toward four of its samples
    it gives their pdf and, where a sample is lit (a spot's cone), their radiance/pdf."""
    samples = nb.LightSamples(li, P, np.arange(len(P)), Ng)
    ev = nb.LightEval(li, P, Ng)
    assert nb.light_mis(li, P, Ng).all()
    for j in range(4):
        lo = samples.at(j)
        le, pdf = ev.at(lo["L"])
        np.testing.assert_allclose(pdf, lo["pdf"], rtol=rtol)
        lit = lo["radiance"][:, 0] > 0
        assert lit.sum() > 10
        np.testing.assert_allclose((le / pdf[:, None])[lit], lo["radiance"][lit], rtol=rtol)
    return ev


def test_a_rectangle_evaluates_to_what_its_samples_say() -> None:
    """Toward its own samples a rectangle gives their pdf and radiance (radiance over pdf
    is the sample's value), nothing behind or beside it; its pdf integrates to 1."""
    rng = np.random.default_rng(2)
    n = 80
    P = np.column_stack([rng.uniform(-2, 2, n), rng.uniform(-2, 2, n),
                         rng.uniform(-0.5, 1.5, n)]).astype(np.float32)
    Ng = _unit(rng.normal(size=(n, 3)) * [0.3, 0.3, 1.0] + [0, 0, 1.0])
    li = nb.LightInstance(lights.area_light(), RECT, 16)
    ev = _evaluates_to_its_samples(li, P, Ng, 2e-5)
    le, pdf = ev.at(np.tile(np.float32([0, 0, -1]), (n, 1)))
    assert np.all(pdf == 0) and np.all(le == 0)
    m = 2_000_000
    one = nb.LightEval(li, np.tile(P[:1], (m, 1)), np.tile(Ng[:1], (m, 1)))
    assert abs(float(one.at(_sphere_grid(m))[1].astype(np.float64).mean()) * 4 * np.pi
               - 1.0) < 5e-3
    # An ellipse's evaluation is not described: its samples stay alone.
    ell = nb.LightInstance(lights.area_light(), {**RECT, "ellipse": 1.0}, 16)
    assert not nb.light_mis(ell, P, Ng).any()


SPHERES = {
    "point_soft": (lights.point_light, {"location": (0.3, 0.2, 1.5), "radius": 0.4,
                                        "energy": 50.0}),
    "point_sphere": (lights.point_light, {"location": (0.3, 0.2, 1.5), "radius": 0.4,
                                          "energy": 50.0, "soft_falloff": 0.0}),
    "spot": (lights.spot_light, {"location": (0.0, 0.0, 2.0), "radius": 0.3,
                                 "direction": (0.0, 0.0, -1.0), "spot_size": 1.2,
                                 "spot_blend": 0.4, "energy": 80.0}),
}


@pytest.mark.parametrize("case", sorted(SPHERES))
def test_a_sphere_light_evaluates_to_what_its_samples_say(case: str) -> None:
    """Point and spot lights of a radius (the disk facing the point, or the sphere's
    cone): toward their samples their pdf and radiance, the pdf integrating to 1; a
    point without a radius is not described."""
    build, params = SPHERES[case]
    rng = np.random.default_rng(4)
    n = 80
    P = np.column_stack([rng.uniform(-2, 2, n), rng.uniform(-2, 2, n),
                         rng.uniform(-0.5, 0.8, n)]).astype(np.float32)
    Ng = np.tile(np.float32([0, 0, 1]), (n, 1))
    li = nb.LightInstance(build(), params, 16)
    _evaluates_to_its_samples(li, P, Ng, 1e-4)
    m = 2_000_000
    one = nb.LightEval(li, np.tile(P[:1], (m, 1)), np.tile(Ng[:1], (m, 1)))
    assert abs(float(one.at(_sphere_grid(m))[1].astype(np.float64).mean()) * 4 * np.pi
               - 1.0) < 5e-3
    hard = nb.LightInstance(build(), {**params, "radius": 0.0}, 1)
    assert not nb.light_mis(hard, P, Ng).any()


def _mirror_receivers(n: int, px: float) -> dict[str, np.ndarray]:
    """``n`` copies of one shading point whose mirror direction meets the light."""
    P = np.tile(np.float32([px, 0.1, 0.0]), (n, 1))
    N = np.tile(np.float32([0, 0, 1]), (n, 1))
    I = np.tile(_unit(np.array([px + 0.5, 0.1, 2.0])), (n, 1))
    return {"P": P, "N": N, "Ng": N, "I": I}


@pytest.mark.parametrize("alpha", [0.002, 0.03])
def test_the_combination_is_unbiased_and_far_less_noisy(alpha: float) -> None:
    """Over 4,000 rotations of one shading point, the combined estimate averages to
    light sampling's (the same integral) with a standard deviation several times
    smaller; light sampling alone is what a material without the lowered outputs gets."""
    low = closures.lower_surface(_material(alpha))
    assert low.has_output(closures.GLOSSY_ALPHA)
    plain = low.with_outputs([(k, v) for k, v in low.outputs
                              if k not in closures.GLOSSY_OUTPUTS])
    n = 4000
    li = nb.LightInstance(lights.area_light(), RECT, 16)
    for px in (0.0, -0.9):
        geom = _mirror_receivers(n, px)
        env = nb.Env(n=n, geom=geom, sample_index=np.arange(n))
        got = nb.shade(low, env, [li], normals=geom["N"])[:, 0]
        ref = nb.shade(plain, env, [li], normals=geom["N"])[:, 0]
        assert np.isfinite(got).all()
        err = 4 * np.hypot(got.std(), ref.std()) / np.sqrt(n)
        assert abs(got.mean() - ref.mean()) < err
        assert got.std() < ref.std() / 2.5
    # Where the light is shadowed the lobe's directions see it shadowed too.
    vis = np.zeros((n, 16), np.float32)
    assert np.all(nb.shade(low, env, [li], [vis], normals=geom["N"]) == 0)


def test_the_sharpest_lobe_of_constant_roughness_samples() -> None:
    """A coat over a rough base: the coat samples; a base too rough alone: none does."""
    low = closures.lower_surface(_material(0.3, coat=0.01))
    assert ir.const_value(low.output(closures.GLOSSY_ALPHA)) == pytest.approx(0.01)
    low = closures.lower_surface(_material(0.04, coat=0.01))
    assert ir.const_value(low.output(closures.GLOSSY_ALPHA)) == pytest.approx(0.01)
    assert not closures.lower_surface(_material(0.3)).has_output(closures.GLOSSY_ALPHA)


def test_the_kernel_makes_the_same_combination_as_numpy(gl_ctx) -> None:
    """GL equals numpy with a rectangle and a point light (combined), an ellipse and the
    world (their samples alone), in light, penumbra and shadow, and at a coarse level's
    four samples (one of the lobe's)."""
    cm = compile_material(_material(0.02), ["Mat.BSDF.Base Color"])
    assert cm.lowered.has_output(closures.GLOSSY_ALPHA)
    n = 600
    rng = np.random.default_rng(7)
    P = np.column_stack([rng.uniform(-1.5, 1.5, n), rng.uniform(-1.5, 1.5, n),
                         np.zeros(n)]).astype(np.float32)
    N = _unit(rng.normal(size=(n, 3)) * [0.3, 0.3, 1.0] + [0, 0, 1.0])
    # Views toward each point's mirror image of the light's centre, jittered.
    mirror = _unit(np.asarray(RECT["location"], np.float32) - P)
    I = _unit(2 * (mirror * N).sum(1, keepdims=True) * N - mirror
              + 0.2 * rng.normal(size=(n, 3)))
    I = np.where((I * N).sum(1, keepdims=True) > 0.05, I, N).astype(np.float32)
    geom = {"P": P, "N": N, "Ng": N, "I": I}
    params = {"Mat.BSDF.Base Color": (0.2, 0.5, 0.3)}
    for samples in (16, 4):
        lts = [nb.LightInstance(lights.area_light(), RECT, samples, "Rect"),
               nb.LightInstance(lights.area_light(), {**RECT, "location": (0.5, 0.3, 1.5),
                                                      "ellipse": 1.0}, samples, "Disk"),
               nb.LightInstance(lights.point_light(), {"location": (1.0, 0.5, 1.0),
                                                       "radius": 0.3, "energy": 40.0},
                                samples, "Point"),
               nb.LightInstance(lights.world_light(), {"color": (0.2, 0.3, 0.4)}, samples,
                                "World")]  # not described either
        vis = []
        for li in lts:
            v = (rng.random((n, li.samples)) < rng.random((n, 1))).astype(np.float32)
            v[rng.random(n) < 0.3] = 1.0
            v[rng.random(n) < 0.15] = 0.0
            vis.append(v)
        ref = nb.shade(cm.lowered, nb.Env(n=n, geom=geom, params=params), lts, vis,
                       normals=N)
        got = run_kernel(gl_ctx, cm.dynamic, cm.layout, cm.bake(nb.Env(n=n, geom=geom)), n,
                         lts, params, visibility=vis, normals=N)
        scale = float(np.abs(ref).max())
        assert scale > 0.5
        np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-4 * scale)
        alone = cm.lowered.with_outputs([(k, v) for k, v in cm.lowered.outputs
                                         if k not in closures.GLOSSY_OUTPUTS])
        alone = nb.shade(alone, nb.Env(n=n, geom=geom, params=params), lts, vis, normals=N)
        assert float(np.abs(alone - ref).max()) > 0.05 * scale  # it did combine
    kernel = glsl_kernel.build_kernel(glsl.generate_glsl(cm.dynamic, cm.layout, "m"),
                                      [glsl.generate_light_glsl(p) for p in
                                       (lights.area_light(), lights.world_light())], shadows=True)
    assert "ls_glossy_sample(" in kernel.source and "light_area_eval(" in kernel.source
    assert "light_world_eval(" not in kernel.source
    rough = compile_material(_material(0.3), ["Mat.BSDF.Base Color"])
    kernel = glsl_kernel.build_kernel(glsl.generate_glsl(rough.dynamic, rough.layout, "m"),
                                      [glsl.generate_light_glsl(lights.area_light())],
                                      shadows=True)
    assert "ls_glossy_sample(" not in kernel.source

