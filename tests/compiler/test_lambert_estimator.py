"""Lambertian lobes integrated per light: closed-form irradiance where it is exact, the
ratio estimator in penumbrae, the sampled average elsewhere (``closures.lambert_estimate``),
the same in the numpy backend and the GLSL kernel."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lightspeed.compiler import closures, ir, lights
from lightspeed.compiler.backends import glsl, glsl_kernel
from lightspeed.compiler.backends import numpy_backend as nb
from lightspeed.compiler.ir import COLOR
from lightspeed.compiler.program import compile_material
from tests.compiler.test_glsl_backend import run_kernel


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


RECT = {"location": (0.2, -0.1, 2.0), "direction": (0.0, 0.0, -1.0), "size": 1.5,
        "size_y": 0.6, "energy": 100.0, "axis_u": (1.0, 0.0, 0.0), "axis_v": (0.0, 1.0, 0.0)}


def _rect_quadrature(params: dict, P: np.ndarray, N: np.ndarray, k: int = 600) -> np.ndarray:
    """Lambertian irradiance of a normalized rectangle light by midpoint quadrature over
    its area, float64 (``Le = strength / (pi A)``, one-sided along ``direction``)."""
    su, sv = params["size"], params["size_y"]
    a = (np.arange(k) + 0.5) / k - 0.5
    x, y = np.meshgrid(a * su, a * sv, indexing="ij")
    loc = np.asarray(params["location"], float)
    pts = loc + x.reshape(-1, 1) * np.asarray(params["axis_u"]) \
        + y.reshape(-1, 1) * np.asarray(params["axis_v"])
    d = np.asarray(params["direction"], float)
    le = params["energy"] / (math.pi * su * sv)
    out = []
    for p, n in zip(P.astype(float), N.astype(float)):
        v = pts - p
        r2 = (v * v).sum(1)
        L = v / np.sqrt(r2)[:, None]
        cos_r = np.maximum(L @ n, 0.0)
        cos_l = np.maximum(-(L @ d), 0.0)
        out.append(le * (cos_r * cos_l / r2).sum() * (su * sv / k / k))
    return np.array(out)


def test_rectangle_irradiance_is_lamberts_polygon_formula_where_it_says_exact() -> None:
    rng = np.random.default_rng(1)
    n = 60
    P = np.column_stack([rng.uniform(-2, 2, n), rng.uniform(-2, 2, n),
                         rng.uniform(-0.5, 1.5, n)]).astype(np.float32)
    N = _unit(rng.normal(size=(n, 3)) * [0.6, 0.6, 1.0] + [0, 0, 0.8]).astype(np.float32)
    li = nb.LightInstance(lights.area_light(), RECT, 16)
    E, exact = nb.light_irradiance(li, P, N)
    want = _rect_quadrature(RECT, P, N)
    # Exact everywhere, the receivers that see part of the light behind their horizon
    # (clipped) included.
    corners = [np.asarray(RECT["location"]) + su * 0.75 * np.array([1, 0, 0])
               + sv * 0.3 * np.array([0, 1, 0]) for su in (-1, 1) for sv in (-1, 1)]
    heights = np.array([((c - P) * N).sum(1) for c in corners])
    clipped = np.any(heights < 0, axis=0) & np.any(heights > 0, axis=0)
    assert exact.all() and clipped.sum() > 5 and np.all(heights < 0, axis=0).sum() > 0
    np.testing.assert_allclose(E[:, 0], want, rtol=2e-4, atol=1e-6 * want.max())
    # Behind the one-sided light: exactly 0, exactly known; an ellipse has no closed form.
    back = np.array([[0.0, 0.0, 3.0]], np.float32)
    E_b, ex_b = nb.light_irradiance(li, back, np.array([[0.0, 0.0, 1.0]], np.float32))
    assert ex_b[0] and np.all(E_b == 0)
    ell = nb.LightInstance(lights.area_light(), {**RECT, "ellipse": 1.0}, 16)
    assert not nb.light_irradiance(ell, P, N)[1].any()


@pytest.mark.parametrize("case", ["point_soft", "point_sphere", "spot", "sun"])
def test_sphere_and_sun_irradiance_are_what_their_samples_average_to(case: str) -> None:
    rng = np.random.default_rng(2)
    n = 200
    P = np.column_stack([rng.uniform(-3, 3, n), rng.uniform(-3, 3, n),
                         rng.uniform(-0.3, 0.3, n)]).astype(np.float32)
    N = _unit(rng.normal(size=(n, 3)) * [0.5, 0.5, 1.0] + [0, 0, 1.0]).astype(np.float32)
    prog, params = {
        "point_soft": (lights.point_light(), {"location": (0.3, 0.2, 1.5), "radius": 0.4,
                                              "energy": 50.0}),
        "point_sphere": (lights.point_light(), {"location": (0.3, 0.2, 1.5), "radius": 0.4,
                                                "energy": 50.0, "soft_falloff": 0.0}),
        "spot": (lights.spot_light(), {"location": (0.0, 0.0, 2.0), "radius": 0.3,
                                       "direction": (0.0, 0.0, -1.0), "spot_size": 1.6,
                                       "spot_blend": 0.4, "energy": 80.0}),
        "sun": (lights.sun_light(), {"direction": _unit(np.array([0.3, 0.1, -1.0])).tolist(),
                                     "angle": 0.6, "energy": 3.0, "diffuse_factor": 0.7}),
    }[case]
    k = 1024
    li = nb.LightInstance(prog, params, k)
    E, exact = nb.light_irradiance(li, P, N)
    samples = nb.LightSamples(li, P, np.arange(n), N)
    total = np.zeros((n, 3))
    for j in range(k):
        lo = samples.at(j)
        total += nb._lambert_weight(N, lo)[0]
    mean = total / k
    assert exact.sum() > n // 4
    np.testing.assert_allclose(E[exact], mean[exact], rtol=0.01, atol=1e-4 * mean.max())
    if case == "spot":
        # The blend ring is sampled; the core and the dark outside are exact.
        assert (~exact).sum() > 5
        assert np.any(exact & (E[:, 0] == 0)) and np.any(exact & (E[:, 0] > 0))


def test_the_world_gives_pi_times_its_colour_to_any_normal() -> None:
    """What the world's samples average to, unshadowed, about normals facing every way
    (the sampling is about the geometric normal; shading normals tilt from it)."""
    rng = np.random.default_rng(12)
    n = 300
    P = rng.uniform(-2, 2, (n, 3)).astype(np.float32)
    Ng = _unit(rng.normal(size=(n, 3))).astype(np.float32)
    N = _unit(Ng + 0.3 * rng.normal(size=(n, 3))).astype(np.float32)
    params = {"color": (0.2, 0.3, 0.4), "diffuse_factor": 0.5}
    k = 2048
    li = nb.LightInstance(lights.world_light(), params, k)
    E, exact = nb.light_irradiance(li, P, N)
    assert exact.all()
    np.testing.assert_allclose(E, np.tile(np.float32([0.1, 0.15, 0.2]) * np.pi, (n, 1)),
                               rtol=1e-6)
    samples = nb.LightSamples(li, P, np.arange(n), Ng)
    mean = sum(nb._lambert_weight(N, samples.at(j))[0] for j in range(k)) / k
    # 2048 samples: a relative deviation of ~0.4% per point (16 samples: 0.09).
    assert abs(float((mean / E).mean()) - 1.0) < 0.003
    assert np.abs(mean / E - 1.0).max() < 0.03


def _lambert_material(albedo=(0.6, 0.5, 0.4), gloss: bool = True) -> ir.Program:
    with ir.origin_scope("Mat", "BSDF"):
        base = ir.param("Mat.BSDF.Base Color", COLOR, albedo)
        surf = ir.bsdf_diffuse(base, ir.geom("N"))
        if gloss:
            spec = ir.bsdf_ggx(ir.color(1, 1, 1), ir.geom("N"), ir.const(0.2),
                               fresnel="schlick", f0=ir.color(0.04, 0.04, 0.04),
                               f90=ir.color(1, 1, 1))
            surf = ir.closure_add(surf, spec)
    return ir.surface_program("Mat", surf)


def _floor(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    P = np.column_stack([rng.uniform(-1.5, 1.5, n), rng.uniform(-1.5, 1.5, n),
                         np.zeros(n)]).astype(np.float32)
    N = np.tile(np.float32([0, 0, 1]), (n, 1))
    I = _unit(np.column_stack([-P[:, 0], -P[:, 1] - 3.0, 4.0 - P[:, 2]])).astype(np.float32)
    return {"P": P, "N": N, "Ng": N, "I": I}


def test_a_fully_lit_lambertian_floor_gets_the_closed_form_without_noise() -> None:
    low = closures.lower_surface(_lambert_material(gloss=False))
    assert low.has_output("lambert") and low.output("direct").op == "const"
    n = 400
    geom = _floor(n)
    li = nb.LightInstance(lights.area_light(), RECT, 16)
    got = nb.shade(low, nb.Env(n=n, geom=geom), [li], normals=geom["N"])
    want = _rect_quadrature(RECT, geom["P"], geom["N"])[:, None] * np.array([0.6, 0.5, 0.4]) \
        / math.pi
    np.testing.assert_allclose(got, want, rtol=3e-4)
    # The sampled average it replaces is off by its noise (16 samples).
    sampled = low.with_outputs([("direct", closures.sampled_direct(low)), ("P", ir.geom("P"))])
    plain = nb.shade(sampled, nb.Env(n=n, geom=geom), [li], normals=geom["N"])
    assert np.abs(plain / want - 1).max() > 10 * np.abs(got / want - 1).max()


def test_penumbra_is_the_closed_form_times_the_visible_share() -> None:
    low = closures.lower_surface(_lambert_material(gloss=False))
    n, k = 300, 16
    geom = _floor(n, 3)
    li = nb.LightInstance(lights.area_light(), RECT, k)
    rng = np.random.default_rng(4)
    vis = (rng.random((n, k)) < rng.random((n, 1))).astype(np.float32)
    vis[:20] = 0.0
    vis[20:40] = 1.0
    vis[40:60] *= 0.5  # transparent shadows
    got = nb.shade(low, nb.Env(n=n, geom=geom), [li], [vis], normals=geom["N"])
    E, exact = nb.light_irradiance(li, geom["P"], geom["N"])
    assert exact.all()
    samples = nb.LightSamples(li, geom["P"], np.arange(n), geom["N"])
    w = np.stack([nb._lambert_weight(geom["N"], samples.at(j))[1] for j in range(k)], 1)
    share = (vis * w).sum(1) / w.sum(1)
    want = E * share[:, None] * np.float32([0.6, 0.5, 0.4]) / math.pi
    np.testing.assert_allclose(got, want, rtol=2e-5, atol=1e-7)
    assert np.all(got[:20] == 0)


def _instances() -> list[nb.LightInstance]:
    return [
        nb.LightInstance(lights.area_light(), {**RECT, "diffuse_factor": 0.5}, 8, "Rect"),
        nb.LightInstance(lights.area_light(), {**RECT, "location": (-0.5, 0.4, 1.2),
                                               "ellipse": 1.0}, 4, "Disk"),
        nb.LightInstance(lights.point_light(), {"location": (1.0, 0.5, 1.0), "radius": 0.3,
                                                "energy": 40.0}, 4, "Point"),
        nb.LightInstance(lights.spot_light(), {"location": (-1.0, 0.0, 2.0), "radius": 0.2,
                                               "direction": (0.3, 0.0, -0.95),
                                               "spot_size": 1.0, "spot_blend": 0.3,
                                               "energy": 60.0}, 4, "Spot"),
        nb.LightInstance(lights.sun_light(), {"direction": (0.2, 0.3, -0.93), "angle": 0.3,
                                              "energy": 2.0}, 4, "Sun"),
        nb.LightInstance(lights.world_light(), {"color": (0.2, 0.3, 0.4)}, 8, "World"),
    ]


def test_the_kernel_makes_the_same_estimate_as_numpy(gl_ctx) -> None:
    """GL equals numpy with every light type, in light, penumbra and full shadow, on
    floors and tilted receivers (part of a light behind the horizon: sampled)."""
    cm = compile_material(_lambert_material(), ["Mat.BSDF.Base Color"])
    n = 700
    geom = _floor(n, 5)
    rng = np.random.default_rng(6)
    tilt = _unit(rng.normal(size=(n, 3)) * [1.0, 1.0, 0.4] + [0, 0, 0.3]).astype(np.float32)
    geom["N"] = np.where(np.arange(n)[:, None] % 2 == 0, geom["N"], tilt).astype(np.float32)
    geom["Ng"] = geom["N"]
    lts = _instances()
    vis = []
    for li in lts:
        v = (rng.random((n, li.samples)) < rng.random((n, 1))).astype(np.float32)
        v[rng.random(n) < 0.2] = 1.0
        v[rng.random(n) < 0.2] = 0.0
        vis.append(v)
    params = {"Mat.BSDF.Base Color": (0.3, 0.7, 0.5)}
    ref = nb.shade(cm.lowered, nb.Env(n=n, geom=geom, params=params), lts, vis,
                   normals=geom["N"])
    got = run_kernel(gl_ctx, cm.dynamic, cm.layout, cm.bake(nb.Env(n=n, geom=geom)), n, lts,
                     params, visibility=vis, normals=geom["N"])
    scale = float(np.abs(ref).max())
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-4 * scale)
    assert scale > 0.05
    # A light program without a closed form keeps the plain average.
    L = ir.normalize(ir.const((0.0, 0.0, 1.0), ir.VEC3))
    bare = ir.light_program("BARE", L=L, radiance=ir.const((1.0, 1.0, 1.0), COLOR),
                            distance=ir.const(1e30))
    kernel = glsl_kernel.build_kernel(glsl.generate_glsl(cm.dynamic, cm.layout, "m"),
                                      [glsl.generate_light_glsl(p) for p in
                                       (lights.area_light(), lights.world_light(), bare)],
                                      shadows=True)
    assert "light_area_irradiance(" in kernel.source
    assert "light_world_irradiance(" in kernel.source
    assert "light_bare_irradiance(" not in kernel.source


def test_a_material_without_lambertian_lobes_keeps_the_plain_kernel() -> None:
    glossy = ir.surface_program("G", ir.bsdf_ggx(ir.color(1, 1, 1), ir.geom("N"),
                                                 ir.const(0.3)))
    cm = compile_material(glossy)
    assert not cm.lowered.has_output("lambert")
    kernel = glsl_kernel.build_kernel(glsl.generate_glsl(cm.dynamic, cm.layout, "m"),
                                      [glsl.generate_light_glsl(lights.area_light())])
    assert "lam_w" not in kernel.source and "irradiance(" not in kernel.source.split(
        "void main")[1]


def _bumped_material() -> ir.Program:
    with ir.origin_scope("Bumpy", "BSDF"):
        # A bump-like normal: N tilted by a texture-like function of P.
        tilt = ir.vec3(0.3 * ir.sin(7.0 * ir.component(ir.geom("P"), 0)),
                       0.3 * ir.cos(5.0 * ir.component(ir.geom("P"), 1)), ir.const(0.0))
        n = ir.normalize(ir.geom("N") + tilt)
        base = ir.param("Bumpy.BSDF.Base Color", COLOR, (0.7, 0.6, 0.5))
        surf = ir.closure_add(ir.bsdf_diffuse(base, n),
                              ir.bsdf_ggx(ir.color(1, 1, 1), n, ir.const(0.3)))
    return ir.surface_program("Bumpy", surf)


def test_a_bumped_lambertian_keeps_its_shadowing_term_per_sample(gl_ctx) -> None:
    """A bumped Lambertian lobe is integrated per light with the bump shadowing term as
    part of each sample's visibility: numpy equals the per-sample definition where the
    light has no closed form, and GL equals numpy everywhere."""
    low = closures.lower_surface(_bumped_material())
    assert low.has_output("lambert_shadow")
    n = 500
    geom = _floor(n, 8)
    disk = nb.LightInstance(lights.area_light(), {**RECT, "ellipse": 1.0}, 8, "Disk")
    got = nb.shade(low, nb.Env(n=n, geom=geom), [disk], normals=geom["N"])
    sampled = low.with_outputs([("direct", closures.sampled_direct(low)), ("P", ir.geom("P"))])
    want = nb.shade(sampled, nb.Env(n=n, geom=geom), [disk], normals=geom["N"])
    assert float(np.abs(want).max()) > 0.05
    np.testing.assert_allclose(got, want, rtol=2e-5, atol=1e-6)
    cm = compile_material(_bumped_material(), ["Bumpy.BSDF.Base Color"])
    lts = _instances()
    rng = np.random.default_rng(9)
    vis = [(rng.random((n, li.samples)) < 0.7).astype(np.float32) for li in lts]
    ref = nb.shade(cm.lowered, nb.Env(n=n, geom=geom), lts, vis, normals=geom["N"])
    gl = run_kernel(gl_ctx, cm.dynamic, cm.layout, cm.bake(nb.Env(n=n, geom=geom)), n, lts,
                    visibility=vis, normals=geom["N"])
    np.testing.assert_allclose(gl, ref, rtol=1e-4, atol=1e-4 * float(np.abs(ref).max()))


def test_a_spot_close_over_the_receiver_is_not_taken_for_dark() -> None:
    """Under a big spot with a narrow cone, receivers whose view of the light contains
    the spot's axis see part of its core: exact only where the samples agree."""
    rng = np.random.default_rng(10)
    n = 300
    P = np.column_stack([rng.uniform(-0.6, 0.6, n), rng.uniform(-0.6, 0.6, n),
                         np.zeros(n)]).astype(np.float32)
    N = np.tile(np.float32([0, 0, 1]), (n, 1))
    params = {"location": (0.0, 0.0, 0.8), "radius": 0.5, "direction": (0.0, 0.0, -1.0),
              "spot_size": 0.25, "spot_blend": 0.2, "energy": 50.0}
    k = 1024
    li = nb.LightInstance(lights.spot_light(), params, k)
    E, exact = nb.light_irradiance(li, P, N)
    samples = nb.LightSamples(li, P, np.arange(n), N)
    mean = sum(nb._lambert_weight(N, samples.at(j))[0] for j in range(k)) / k
    assert exact.any()
    np.testing.assert_allclose(E[exact], mean[exact], rtol=0.01, atol=1e-4 * mean.max())


DEGENERATE = [
    ("area", {**RECT, "size": 0.0}), ("area", {**RECT, "size_y": 0.0}),
    ("area", {**RECT, "size": 0.0, "size_y": 0.0, "normalize": 0.0}),
    ("area", {**RECT, "size": 0.0, "ellipse": 1.0}),
    ("point", {"location": (0.3, 0.2, 1.0), "radius": 0.0, "energy": 40.0}),
    ("spot", {"location": (0.0, 0.0, 1.5), "radius": 0.0, "direction": (0.0, 0.0, -1.0),
              "spot_size": 0.0, "spot_blend": 0.0, "energy": 60.0}),
    ("sun", {"direction": (0.2, 0.3, -0.93), "angle": 0.0, "energy": 2.0}),
]


@pytest.mark.parametrize("kind,params", DEGENERATE,
                         ids=["line_u", "line_v", "dot", "flat_ellipse", "point0", "spot0",
                              "sun0"])
def test_degenerate_lights_give_finite_closed_forms_in_both_backends(gl_ctx, kind, params):
    """Zero-size lights (a stress run drew a 0 x 1 m rectangle: 1/area made the
    closed form inf * 0 behind it) stay finite, in numpy and GL alike, above and
    below the light."""
    program = {"area": lights.area_light, "point": lights.point_light,
               "spot": lights.spot_light, "sun": lights.sun_light}[kind]()
    n = 200
    geom = _floor(n, 11)
    geom["P"][n // 2:, 2] = 3.0  # above the area light: behind it
    li = nb.LightInstance(program, params, 8, "L")
    E, exact = nb.light_irradiance(li, geom["P"], geom["N"])
    assert np.isfinite(E).all()
    cm = compile_material(_lambert_material(), ["Mat.BSDF.Base Color"])
    ref = nb.shade(cm.lowered, nb.Env(n=n, geom=geom), [li], normals=geom["N"])
    got = run_kernel(gl_ctx, cm.dynamic, cm.layout, cm.bake(nb.Env(n=n, geom=geom)), n, [li],
                     normals=geom["N"])
    assert np.isfinite(ref).all() and np.isfinite(got).all()
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-4 * max(float(np.abs(ref).max()),
                                                                     1e-6))
