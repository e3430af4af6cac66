"""Closure lowering: Cycles-like models against closed forms, energy, layering weights."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lightspeed.compiler import closures, ir
from lightspeed.compiler.backends import numpy_backend as nb

Z = np.array([0.0, 0.0, 1.0])


def unit(v) -> np.ndarray:
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def direct(closure: ir.Node, N, V, L, *, radiance=(1.0, 1.0, 1.0), visibility=1.0,
           diffuse_factor=1.0, specular_factor=1.0, params=None) -> np.ndarray:
    """The lowered ``direct`` output for sample directions (arrays (n, 3))."""
    L = np.atleast_2d(L)
    n = len(L)
    low = closures.lower_surface(ir.surface_program("T", closure))
    ir.validate(low)
    env = nb.Env(n=n, geom={"N": np.broadcast_to(N, (n, 3)), "I": np.broadcast_to(V, (n, 3)),
                            "P": np.zeros((n, 3))},
                 light={"L": L, "radiance": np.broadcast_to(radiance, (n, 3)),
                        "visibility": np.full(n, visibility),
                        "diffuse_factor": np.full(n, diffuse_factor),
                        "specular_factor": np.full(n, specular_factor)},
                 params=params or {})
    sampled = low.with_outputs([("direct", closures.sampled_direct(low))])
    return nb.evaluate(sampled, env)["direct"]


def hemisphere(n_theta=256, n_phi=512):
    """Midpoint quadrature of the upper hemisphere: directions and solid angles."""
    th = (np.arange(n_theta) + 0.5) * (math.pi / 2 / n_theta)
    ph = (np.arange(n_phi) + 0.5) * (2 * math.pi / n_phi)
    t, p = np.meshgrid(th, ph, indexing="ij")
    d = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1).reshape(-1, 3)
    dw = (np.sin(t) * (math.pi / 2 / n_theta) * (2 * math.pi / n_phi)).reshape(-1)
    return d, dw


N_GEOM = ir.geom("N")


def test_lambert_closed_form() -> None:
    albedo = (0.8, 0.5, 0.2)
    L = unit([[0.3, 0.1, 0.9], [0.0, 0.0, 1.0], [0.5, 0.0, -0.5]])
    out = direct(ir.bsdf_diffuse(ir.color(*albedo), N_GEOM), Z, unit([0, 0.2, 1]), L,
                 radiance=(2.0, 2.0, 2.0), visibility=0.5, diffuse_factor=0.75)
    cos = np.maximum(L @ Z, 0)
    expected = np.outer(cos / math.pi * 2.0 * 0.5 * 0.75, albedo)
    np.testing.assert_allclose(out, expected, rtol=1e-6, atol=1e-7)


def test_lambert_white_furnace_integrates_to_albedo() -> None:
    d, dw = hemisphere()
    out = direct(ir.bsdf_diffuse(ir.color(0.7, 0.7, 0.7), N_GEOM), Z, unit([0.2, 0, 1]), d)
    total = (out[:, 0] * dw).sum()
    assert total == pytest.approx(0.7, rel=0.01)


def test_translucent_lights_the_back_side() -> None:
    c = ir.bsdf_translucent(ir.color(1, 1, 1), N_GEOM)
    out = direct(c, Z, Z, unit([[0, 0, 1], [0, 0.6, -0.8]]))
    assert out[0, 0] == 0 and out[1, 0] == pytest.approx(0.8 / math.pi, rel=1e-6)


def ggx_reference(n, v, l, alpha, ior):
    """Independent float64 GGX: D * G2(height-correlated Smith) * F / (4 nv nl) * nl."""
    h = unit(v + l)
    nh, nv, nl, vh = h @ n, v @ n, l @ n, h @ v
    a2 = alpha * alpha
    d = a2 / (math.pi * ((nh * nh) * (a2 - 1) + 1) ** 2)

    def lam(c):
        return (-1 + np.sqrt(1 + a2 * (1 - c * c) / (c * c))) / 2

    g = 1 / (1 + lam(nv) + lam(nl))
    sin_t = np.sqrt(1 - vh * vh) / ior
    cos_t = np.sqrt(1 - sin_t * sin_t)
    rs = ((vh - ior * cos_t) / (vh + ior * cos_t)) ** 2
    rp = ((ior * vh - cos_t) / (ior * vh + cos_t)) ** 2
    f = 0.5 * (rs + rp)
    return np.where((nl > 0) & (nv > 0), d * g * f / (4 * nv * nl) * nl, 0.0)


@pytest.mark.parametrize("alpha", [0.05, 0.3, 0.8])
def test_ggx_dielectric_closed_form(alpha: float) -> None:
    rng = np.random.default_rng(7)
    v = unit([0.4, -0.2, 1.0])
    L = unit(rng.normal(size=(64, 3)) + [0, 0, 1.2])
    c = ir.bsdf_ggx(color=ir.color(1, 1, 1), N=N_GEOM, alpha_x=alpha, fresnel="dielectric",
                    ior=1.45)
    out = direct(c, Z, v, L)
    ref = ggx_reference(Z, v, L, alpha, 1.45)
    np.testing.assert_allclose(out[:, 0], ref, rtol=2e-4, atol=1e-6 * ref.max())
    assert np.all(out[:, 0] == out[:, 2])


def test_ggx_anisotropic_reduces_to_isotropic_and_stretches() -> None:
    rng = np.random.default_rng(3)
    v = unit([0.1, 0.3, 1.0])
    L = unit(rng.normal(size=(32, 3)) + [0, 0, 1.5])
    t = ir.const((1.0, 0.0, 0.0))
    iso = direct(ir.bsdf_ggx(ir.color(1, 1, 1), N_GEOM, 0.3), Z, v, L)
    aniso = direct(ir.bsdf_ggx(ir.color(1, 1, 1), N_GEOM, 0.3, t, 0.3, aniso=True), Z, v, L)
    np.testing.assert_allclose(aniso, iso, rtol=1e-4)
    # Roughness along the tangent widens the highlight along x only.
    mirror_x = unit([-0.1 + 0.4, -0.3, 1.0])
    mirror_y = unit([-0.1, -0.3 + 0.4, 1.0])
    stretched = ir.bsdf_ggx(ir.color(1, 1, 1), N_GEOM, 0.5, t, 0.1, aniso=True)
    off = direct(stretched, Z, v, np.stack([mirror_x, mirror_y]))
    assert off[0, 0] > 3 * off[1, 0]


def test_ggx_white_furnace_bounded_by_one() -> None:
    d, dw = hemisphere()
    totals = []
    for alpha in (0.05, 0.3, 1.0):
        out = direct(ir.bsdf_ggx(ir.color(1, 1, 1), N_GEOM, alpha), Z, unit([0.3, 0, 1]), d)
        totals.append((out[:, 0] * dw).sum())
    # Single-scattering GGX loses energy as roughness grows (Cycles adds it back with
    # its multiscatter tables, not modelled); it never gains any.
    assert totals[0] == pytest.approx(1.0, abs=0.01)
    assert totals[0] > totals[1] > totals[2] > 0.25 and max(totals) <= 1.01
    mirror = direct(ir.bsdf_ggx(ir.color(1, 1, 1), N_GEOM, 1e-6), Z, Z, Z[None])
    assert mirror[0, 0] == 0  # below Cycles' roughness threshold: not evaluable


def test_oren_nayar_matches_lambert_at_zero_roughness_and_keeps_energy() -> None:
    rng = np.random.default_rng(5)
    L = unit(rng.normal(size=(32, 3)) + [0, 0, 1])
    v = unit([0.5, 0.0, 0.8])
    lam = direct(ir.bsdf_diffuse(ir.color(0.6, 0.6, 0.6), N_GEOM), Z, v, L)
    on0 = direct(ir.bsdf_oren_nayar(ir.color(0.6, 0.6, 0.6), N_GEOM, 0.0), Z, v, L)
    np.testing.assert_allclose(on0, lam, rtol=1e-6, atol=1e-8)
    d, dw = hemisphere()
    for v in (Z, unit([0.8, 0, 0.6])):
        on1 = direct(ir.bsdf_oren_nayar(ir.color(1, 1, 1), N_GEOM, 1.0), Z, v, d)
        total = (on1[:, 0] * dw).sum()
        assert total == pytest.approx(1.0, abs=0.03)  # energy compensated (OpenPBR EON)


def test_oren_nayar_is_finite_and_lambert_like_at_a_tiny_roughness() -> None:
    """A roughness so small that ``e_avg`` rounds to 1 in float32 (but ``b > 0``, so the
    Lambert branch is not taken) must not divide by ``1 - e_avg = 0``: it gives the
    Lambert value, finite (found by the random split test, seed 238)."""
    rng = np.random.default_rng(7)
    L = unit(rng.normal(size=(32, 3)) + [0, 0, 1])
    v = unit([0.5, 0.0, 0.8])
    lam = direct(ir.bsdf_diffuse(ir.color(0.6, 0.6, 0.6), N_GEOM), Z, v, L)
    for sigma in (1e-8, 3e-7, 1e-6):
        on = direct(ir.bsdf_oren_nayar(ir.color(0.6, 0.6, 0.6), N_GEOM, sigma), Z, v, L)
        assert np.isfinite(on).all(), sigma
        np.testing.assert_allclose(on, lam, rtol=1e-4, atol=1e-6)


def test_fresnel_models_closed_forms() -> None:
    prog = ir.Program("F", (
        ("diel", closures.fresnel_dielectric(ir.const(1.0), ir.const(1.5))),
        ("tir", closures.fresnel_dielectric(ir.const(0.1), ir.const(1 / 1.5))),
        ("f82", closures.fresnel_f82_tint(ir.const(0.5), ir.color(0.9, 0.5, 0.1),
                                          ir.color(1, 1, 1))),
        ("schlick", closures.fresnel_schlick(ir.const(0.5), ir.color(0.9, 0.5, 0.1),
                                             ir.color(1, 1, 1))),
        ("cond", closures.fresnel_conductor(ir.const(1.0), ir.color(0.2, 1.0, 1.5),
                                            ir.color(3.0, 2.0, 0.0))),
        ("gen", closures.fresnel_generalized_schlick(
            ir.const(1.0), ir.color(0.2, 0.2, 0.2), ir.color(1, 1, 1), ir.const(-1.0),
            ir.const(1.5))),
    ))
    out = nb.evaluate(prog, nb.Env())
    assert out["diel"][0] == pytest.approx(0.04, rel=1e-5)
    assert out["tir"][0] == 1.0
    np.testing.assert_allclose(out["f82"], out["schlick"], rtol=1e-6)  # tint 1 = Schlick
    n, k = np.array([0.2, 1.0, 1.5]), np.array([3.0, 2.0, 0.0])
    np.testing.assert_allclose(out["cond"][0], ((n - 1) ** 2 + k**2) / ((n + 1) ** 2 + k**2),
                               rtol=1e-5)
    np.testing.assert_allclose(out["gen"][0], 0.2, rtol=1e-5)  # normal incidence = F0


def test_layering_weights_mix_add_scale() -> None:
    a = ir.bsdf_diffuse(ir.color(1, 0, 0), N_GEOM)
    b = ir.bsdf_ggx(ir.color(0, 1, 0), N_GEOM, 0.4)
    L = unit([[0.2, 0.1, 1.0], [0.6, -0.3, 0.7]])
    v = unit([0, 0.3, 1])
    fa, fb = direct(a, Z, v, L), direct(b, Z, v, L)
    mixed = direct(ir.closure_mix(a, b, ir.param("M.Mix.Fac", ir.FLOAT, 0.3)), Z, v, L,
                   specular_factor=0.5)
    np.testing.assert_allclose(mixed, 0.7 * fa + 0.3 * 0.5 * fb, rtol=1e-6, atol=1e-8)
    scaled = direct(ir.closure_add(ir.closure_scale(a, ir.color(0.5, 2, 1)), a), Z, v, L)
    np.testing.assert_allclose(scaled, fa * [1.5, 3, 2], rtol=1e-6)


def test_flatten_sums_shared_lobes_and_drops_zero_weights() -> None:
    a = ir.bsdf_diffuse(ir.color(1, 1, 1), N_GEOM)
    b = ir.bsdf_ggx(ir.color(1, 1, 1), N_GEOM, 0.4)
    lobes = closures.flatten(ir.closure_add(ir.closure_mix(a, b, 0.0), a))
    assert [l.op for _, l in lobes] == ["bsdf_diffuse"]  # b had the constant weight 0
    assert len(closures.flatten(ir.closure_scale(b, 0.0))) == 0


def test_emission_transparency_holdout_outputs() -> None:
    surf = ir.closure_add(
        ir.closure_mix(ir.bsdf_transparent(ir.color(1, 1, 1)),
                       ir.emission(ir.color(2, 3, 4)), 0.25),
        ir.closure_scale(ir.holdout(), 0.5))
    low = closures.lower_surface(ir.surface_program("E", surf, alpha=ir.const(0.5)))
    out = nb.evaluate(low, nb.Env(n=1, geom={"P": np.zeros((1, 3))}))
    np.testing.assert_allclose(out["emission"][0], [0.5, 0.75, 1.0])
    np.testing.assert_allclose(out["transparency"][0], [0.75, 0.75, 0.75])
    np.testing.assert_allclose(out["holdout"][0], [0.5, 0.5, 0.5])
    assert out["alpha"][0] == 0.5 and low.output("direct").op == "const"


def test_sheen_is_finite_and_non_negative() -> None:
    d, dw = hemisphere(64, 128)
    for r in (0.0, 0.3, 1.0):
        out = direct(ir.bsdf_sheen(ir.color(1, 1, 1), N_GEOM, r), Z, unit([0.7, 0, 0.3]), d)
        assert np.all(np.isfinite(out)) and np.all(out >= 0)
        assert (out[:, 0] * dw).sum() < 1.0


def _cycles_bump_shadowing(ns, n, L, diffuse: bool) -> np.ndarray:
    """Cycles' bump_shadowing_term transcribed per direction (float64, the definition
    this test holds the IR to)."""
    out = np.empty(len(L))
    for k in range(len(L)):
        cos_si, cos_sn, cos_ni = ns[k] @ L[k], ns[k] @ n[k], n[k] @ L[k]
        if cos_si * cos_sn * cos_ni < 0.0:
            out[k] = 0.0
            continue
        if not diffuse:
            out[k] = 1.0
            continue
        cos_i, cos_d = abs(cos_si), abs(cos_sn)
        if cos_d >= 1.0 or cos_i >= 1.0:
            out[k] = 1.0
        elif cos_i < 1e-6:
            out[k] = 0.0
        else:
            alpha2 = min(max(0.125 * (1.0 / cos_d ** 2 - 1.0), 0.0), 1.0)
            lam = 0.5 * (math.sqrt(1.0 + alpha2 * max(1.0 / cos_i ** 2 - 1.0, 0.0)) - 1.0)
            out[k] = 1.0 / (1.0 + lam)
    return out


def test_bump_shadowing_matches_cycles_and_only_bumped_lobes_pay() -> None:
    """A lobe whose normal is not the smooth shading normal (a bump or normal map) is
    cut where the light is below the smooth surface and, for diffuse lobes, softened
    toward the smooth terminator, as Cycles' bump_shadowing_term; an unbumped lobe
    and a displacement-as-bump surface (whose N is the bumped one) get no term."""
    rng = np.random.default_rng(7)
    k = 4000
    ns = unit(rng.normal(size=(k, 3)) * [0.2, 0.2, 1.0] + [0, 0, 1.0])
    n = unit(ns + rng.normal(size=(k, 3)) * 0.4)  # up to ~40 degrees off
    L = unit(rng.normal(size=(k, 3)))
    V = unit(ns + [0.3, 0.0, 0.5])
    # A bumped normal: normalize(N + P), with P carrying the bump (n - ns).
    bumped_n = ir.normalize(N_GEOM + ir.geom("P"))
    for op, diffuse in (("bsdf_diffuse", True), ("bsdf_ggx", False)):
        lobe = (ir.bsdf_diffuse(color=ir.const((1.0, 1.0, 1.0), ir.COLOR), N=bumped_n)
                if diffuse else ir.bsdf_ggx(color=ir.const((1.0, 1.0, 1.0), ir.COLOR),
                                            N=bumped_n, alpha_x=ir.const(0.3)))
        flat = (ir.bsdf_diffuse(color=ir.const((1.0, 1.0, 1.0), ir.COLOR), N=N_GEOM)
                if diffuse else ir.bsdf_ggx(color=ir.const((1.0, 1.0, 1.0), ir.COLOR),
                                            N=N_GEOM, alpha_x=ir.const(0.3)))
        low = closures.lower_surface(ir.surface_program("T", lobe))
        low = low.with_outputs([("direct", closures.sampled_direct(low))])
        env = nb.Env(n=k, geom={"N": ns, "I": V, "P": n - ns},
                     light={"L": L, "radiance": np.ones((k, 3)), "visibility": np.ones(k),
                            "diffuse_factor": np.ones(k), "specular_factor": np.ones(k)})
        got = nb.evaluate(low, env)["direct"][:, 0].astype(np.float64)
        # The lobe alone, with the geometry normal replaced by the bumped one.
        env_plain = nb.Env(n=k, geom={"N": n, "I": V, "P": np.zeros((k, 3))},
                           light=env.light)
        flat_low = closures.lower_surface(ir.surface_program("T", flat))
        plain = nb.evaluate(flat_low.with_outputs([("direct", closures.sampled_direct(
            flat_low))]), env_plain)["direct"][:, 0].astype(np.float64)
        want = plain * _cycles_bump_shadowing(ns, n, L, diffuse)
        assert np.allclose(got, want, rtol=2e-5, atol=1e-6), (op, np.abs(got - want).max())
        term = _cycles_bump_shadowing(ns, n, L, diffuse)
        lit = plain > 0
        assert (term[lit] == 0).any(), op  # light below the smooth surface is cut
        if diffuse:
            assert ((term[lit] > 0) & (term[lit] < 0.999)).any()  # and softened
        # Unbumped: the lowered program has no term (nothing a scene does not need).
        flat_low = closures.lower_surface(ir.surface_program("T", flat))
        assert "abs" not in {m.op for m in flat_low.nodes}, op
    # A normal made of the geometry's N, Ng and I alone (Principled's reflection
    # correction toward Ng) is the smooth one: no term, nothing paid.
    tilted = ir.normalize(N_GEOM + 0.1 * ir.geom("Ng") - 0.05 * ir.geom("I"))
    low = closures.lower_surface(ir.surface_program("T", ir.bsdf_ggx(
        color=ir.const((1.0, 1.0, 1.0), ir.COLOR), N=tilted, alpha_x=ir.const(0.3))))
    assert "abs" not in {m.op for m in low.nodes} and not closures.is_bumped(tilted, N_GEOM)
    # Displacement as bump: every node sees the bumped normal as N, Cycles' sd->N.
    lobe = ir.bsdf_diffuse(color=ir.const((1.0, 1.0, 1.0), ir.COLOR), N=bumped_n)
    prog = ir.Program("T", (("surface", lobe), (closures.SHADING_NORMAL, bumped_n)),
                      ir.SURFACE)
    low = closures.lower_surface(prog)
    assert not low.has_output(closures.SHADING_NORMAL)
    assert "abs" not in {m.op for m in low.nodes}
