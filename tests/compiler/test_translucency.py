"""The translucency pass (issue #16): profile, points, hierarchy and gather (numpy).

The profile is checked against its own closed forms (it integrates to 1 over a plane,
the disk weight is the area integral at any size); the hierarchy against the same
integral over every point (brute force) on a small bake; and a bake without subsurface
pays nothing.  The Cycles comparison is ``tests/fidelity/test_subsurface_vs_cycles.py``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from lightspeed.compiler.bake import shade
from lightspeed.compiler.bake.baker import BakeOptions, bake
from lightspeed.compiler.bake.translucency import (gather_samples,
                                                   lookups, node_values, point_irradiance,
                                                   sample_parameters, translucency_colors)
from lightspeed.compiler.closures import lower_surface, subsurface_terms
from lightspeed.compiler.scene import Socket
from lightspeed.compiler.subsurface import (BURLEY_TRUNCATE, area_profile, burley_d,
                                            disk_weight, radial_cdf)

from tests.support.synthetic import scene as _scene

#: Hierarchy vs brute force: the issue's bar, mean relative to the image max.
HIERARCHY_MEAN = 1e-3


def sss_scene(weight: float = 1.0, radius=(1.0, 0.5, 0.25), scale: float = 0.1):
    """The synthetic floor-and-box scene with the box subsurface-scattering."""
    s = _scene()
    bsdf = s.materials["Box"].node_tree.nodes[0]
    bsdf.inputs += [Socket("Subsurface Weight", "Subsurface Weight", "VALUE", weight),
                    Socket("Subsurface Radius", "Subsurface Radius", "VECTOR", radius),
                    Socket("Subsurface Scale", "Subsurface Scale", "VALUE", scale)]
    bsdf.settings["subsurface_method"] = "BURLEY"
    return s


def test_profile_integrates_to_one_and_matches_cycles_setup() -> None:
    d = burley_d(np.array([1.0, 0.2, 1e-9]))
    assert d[0] == pytest.approx(1.0 / (4 * math.pi))  # bssrdf_setup_radius: r / 4 pi
    assert d[1] == pytest.approx(0.2 / (4 * math.pi))
    assert d[2] < 1e-8  # below Cycles' BSSRDF_MIN_RADIUS: diffuse
    # Radial integral of the area profile = the CDF; 1 at the truncation radius.
    dd = 0.01
    r = np.linspace(1e-7, BURLEY_TRUNCATE * dd, 400_001)
    ring = area_profile(r, dd) * 2 * math.pi * r
    integral = np.sum(0.5 * (ring[1:] + ring[:-1]) * np.diff(r))
    assert integral == pytest.approx(1.0, abs=2e-4)
    assert radial_cdf(BURLEY_TRUNCATE * dd, dd) == pytest.approx(1.0, abs=1e-12)
    assert area_profile(BURLEY_TRUNCATE * dd * 1.01, dd) == 0.0


@pytest.mark.parametrize("r_over_rho", [0.0, 0.3, 1.0, 2.5, 8.0])
@pytest.mark.parametrize("rho_over_d", [0.05, 1.0, 20.0])
def test_disk_weight_is_the_area_integral(r_over_rho: float, rho_over_d: float) -> None:
    d = 0.01
    rho = rho_over_d * d
    r = r_over_rho * rho
    # The exact integral over the disk by polar quadrature around the shading point.
    n = 2000
    t = (np.arange(n) + 0.5) / n
    x, y = np.meshgrid(t * 2 - 1, t * 2 - 1)
    inside = x * x + y * y <= 1
    px, py = r + rho * x[inside], rho * y[inside]
    dist = np.hypot(px, py)
    # Integrate the singular profile exactly on rings: F(r+dr) - F(r) over the cell share.
    cell = (2 * rho / n) ** 2
    exact = np.sum(area_profile(np.maximum(dist, 1e-9), d) * cell)
    if r_over_rho <= 1.0:  # the singularity is inside: add its neighbourhood exactly
        eps = 2 * rho / n
        near = dist < eps
        exact += radial_cdf(eps, d) - np.sum(area_profile(dist[near], d) * cell)
    got = float(disk_weight(np.float64(r), np.float64(math.pi * rho * rho), d))
    # 2.5 % relative or 0.1 % of the profile's total: eight rings at any size.
    assert got == pytest.approx(exact, rel=0.025, abs=1e-3)


def test_principled_subsurface_is_a_burley_lobe_that_reflects_nothing_directly() -> None:
    from lightspeed.compiler.frontends.blender_nodes import lower_material

    s = sss_scene()
    prog, diags = lower_material(s, "Box")
    terms = subsurface_terms(prog)
    assert terms is not None
    lowered = lower_surface(prog)
    assert not any(n.op == "bssrdf_burley" for n in lowered.nodes)
    assert not any("approximated by diffuse" in str(d) for d in diags)
    # Subsurface Weight 0: no lobe, no pass.
    assert subsurface_terms(lower_material(sss_scene(weight=0.0), "Box")[0]) is None
    # A random-walk method falls back to Burley with a diagnostic naming the node.
    rw = sss_scene()
    rw.materials["Box"].node_tree.nodes[0].settings["subsurface_method"] = "RANDOM_WALK"
    _, dg = lower_material(rw, "Box")
    assert any("RANDOM_WALK approximated by the Christensen-Burley" in str(d) for d in dg)


#: Irradiance points of the small bake the tests rebuild the pass with (the default
#: budget makes the brute force take a minute).
TEST_POINTS = 8_000


@pytest.fixture
def few_points(monkeypatch):
    """Bakes make at most :data:`TEST_POINTS` irradiance points."""
    from lightspeed.compiler.bake import translucency

    monkeypatch.setattr(translucency, "MAX_POINTS", TEST_POINTS)


@pytest.fixture
def sss_bake(gl_ctx, few_points):
    result = bake(sss_scene(), BakeOptions(spp=4, resolution=(48, 32)), ctx=gl_ctx)
    assert result.translucency is not None
    assert result.translucency.points <= TEST_POINTS * 1.2
    return result


def test_hierarchy_matches_brute_force(sss_bake) -> None:
    result = sss_bake
    tr = result.translucency
    assert tr is not None and tr.points > 0
    assert "translucency_s" in result.timings
    lights = shade.scene_lights(result.scene)
    ctx = shade.shadow_context(result.scene, result)
    e = sum(point_irradiance(result, tr, lights, ctx))
    nodes = node_values(tr, e)
    w, r = sample_parameters(result, tr.programs)
    hier = gather_samples(tr, nodes, w, r)
    brute_tr = lookups(tr, result, 0.0)
    brute = gather_samples(brute_tr, nodes, w, r)
    assert brute_tr.stats["lookups"] > 2 * tr.stats["lookups"]
    err = np.abs(hier - brute).mean() / brute.max()
    print(f"hierarchy vs brute force: mean {err:.2e} of max; lookups "
          f"{tr.stats['lookups']} vs {brute_tr.stats['lookups']}, points {tr.points}")
    assert err <= HIERARCHY_MEAN
    # A radius far below the point spacing is the diffuse limit: the irradiance of the
    # points around the sample, i.e. about the sample's own (E / pi varies slowly).
    tiny = gather_samples(tr, nodes, w, r * 1e-4) / np.maximum(w, 1e-12)
    near = gather_samples(brute_tr, nodes, w, r * 1e-4) / np.maximum(w, 1e-12)
    assert np.abs(tiny - near).max() <= 1e-6 * e.max()
    assert not np.allclose(tiny, gather_samples(tr, nodes, w, r) / np.maximum(w, 1e-12))
    ctx.release()


WEIGHT = "Box.Principled BSDF.Subsurface Weight"
SCALE = "Box.Principled BSDF.Subsurface Scale"


def test_radius_and_weight_are_editable(gl_ctx, few_points) -> None:
    result = bake(sss_scene(), BakeOptions(spp=4, resolution=(48, 32),
                                           dynamic=(WEIGHT, SCALE)), ctx=gl_ctx)
    tr = result.translucency
    lights = shade.scene_lights(result.scene)
    base = translucency_colors(result, tr, lights)[tr.samples]
    half = translucency_colors(result, tr, lights, params={WEIGHT: 0.5})[tr.samples]
    assert np.allclose(half, 0.5 * base, rtol=1e-9, atol=1e-12)
    # Scale 0.1 -> 0.2 is the radius doubled: the profile is evaluated at run time.
    wide = translucency_colors(result, tr, lights, params={SCALE: 0.2})[tr.samples]
    w, r = sample_parameters(result, tr.programs)
    e = node_values(tr, sum(point_irradiance(result, tr, lights)))
    assert np.allclose(wide, gather_samples(tr, e, w, 2.0 * r), rtol=1e-9, atol=1e-12)
    assert not np.allclose(wide, base, rtol=1e-3)


def test_scattering_inputs_stay_editable() -> None:
    """Subsurface Radius and Scale drop out of the surface's direct lighting, but the
    translucency pass reads them: baked as editable they stay editable, no warning."""
    from lightspeed.compiler.frontends.blender_nodes import lower_material
    from lightspeed.compiler.program import compile_material

    radius = "Box.Principled BSDF.Subsurface Radius"
    prog, _ = lower_material(sss_scene(), "Box", frozenset({SCALE, radius}))
    cm = compile_material(prog, dynamic=(SCALE, radius))
    assert cm.dynamic_params == {SCALE, radius}
    assert not [w for w in cm.warnings if "no editable input" in w], cm.warnings
