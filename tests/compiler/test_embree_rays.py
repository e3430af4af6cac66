"""Embree shadow rays (compiler/bake/embree_rays.py) against the numpy BVH, the definition.

Agreement, not bit-equality: Embree's triangle test is watertight and its arithmetic is
not the numpy tracer's Möller–Trumbore, so a ray passing within rounding distance of an
edge, or ending within rounding distance of a surface, may get the other answer. Each
comparison requires >= 99.9 % agreement (issue #13) and every disagreeing ray must graze
a decision boundary (``tests/support/rays.grazing``, whose own tests are in
``tests/runtime/test_shadow_rays.py``). Measured: 100 % on the soup and toy scenes here
(``-s`` prints the figures).
"""

from __future__ import annotations

import numpy as np
import pytest

from lightspeed.compiler import lights
from lightspeed.compiler.backends import numpy_backend as nb
from lightspeed.compiler.bake import bvh as bv
from lightspeed.compiler.bake import embree_rays as er
from lightspeed.compiler.bake import shade
from lightspeed.compiler.scene import Light
from tests.support.rays import check_agreement, grazing, matrix, scene_points, soup, toy_scene

pytest.importorskip("embreex")  # CI has it (pyproject); a skip there is a failure

MIN_AGREEMENT = 0.999


@pytest.fixture(scope="module")
def soup_bvh() -> bv.BVH:
    return bv.build_bvh(soup(np.random.default_rng(7), 3000))


@pytest.fixture(scope="module")
def soup_rays(soup_bvh):
    rays = er.EmbreeRays(soup_bvh.geometry)
    yield rays
    rays.release()


def _random_rays(rng: np.random.Generator, r: int):
    o = rng.uniform(-1.5, 1.5, (r, 3)).astype(np.float32)
    d = rng.normal(size=(r, 3)).astype(np.float32)
    tmax = rng.uniform(0.0, 3.0, r).astype(np.float32)
    return o, d, tmax


def _agree(label, got, ref, geom, o, d, tmax):
    check_agreement(label, got, ref, lambda b: grazing(geom, o[b], d[b], tmax[b]),
                    min_agreement=MIN_AGREEMENT)


def test_random_soup_rays_agree_with_numpy(soup_rays, soup_bvh):
    o, d, tmax = _random_rays(np.random.default_rng(1), 40000)
    ref = bv.occluded(soup_bvh, o, d, tmax)
    assert 0.05 < ref.mean() < 0.95, "a meaningful test needs hits and misses"
    _agree("soup", soup_rays.occluded(o, d, tmax), ref, soup_bvh.geometry, o, d, tmax)


def test_blocker_masks_get_their_own_scenes(soup_rays, soup_bvh):
    o, d, tmax = _random_rays(np.random.default_rng(2), 20000)
    for mask in (np.array([True, False, True, False, True, False]),
                 np.array([False, True, False, False, False])):
        ref = bv.occluded(soup_bvh, o, d, tmax, blocker_mask=mask)
        _agree(f"soup, blockers {mask.astype(int)}", soup_rays.occluded(o, d, tmax, mask),
               ref, soup_bvh.geometry, o, d, tmax)
    nothing = np.zeros(5, bool)
    assert not soup_rays.occluded(o, d, tmax, nothing).any()
    scenes = soup_rays.stats["scenes"]
    soup_rays.occluded(o[:10], d[:10], tmax[:10], np.array([False, True, False, False, False]))
    assert soup_rays.stats["scenes"] == scenes, "a blocker set's scene is built once"


def test_threads_do_not_change_the_answer(soup_bvh):
    o, d, tmax = _random_rays(np.random.default_rng(3), 3 * er.MIN_RAYS_PER_THREAD)
    one, two = er.EmbreeRays(soup_bvh.geometry, 1), er.EmbreeRays(soup_bvh.geometry, 2)
    try:
        assert np.array_equal(one.occluded(o, d, tmax), two.occluded(o, d, tmax))
    finally:
        one.release()
        two.release()


def test_tmax_edge_cases(soup_rays):
    o = np.zeros((4, 3), np.float32) + 5.0
    d = np.float32([[-1, -1, -1]] * 4)
    tmax = np.float32([np.nan, -1.0, 0.0, np.inf])
    hit = soup_rays.occluded(o, d, tmax)
    assert hit.tolist()[:3] == [False, False, False]  # no segment: nothing blocks
    assert hit[3], "an infinite ray through the soup hits"
    assert soup_rays.occluded(np.zeros((0, 3)), np.zeros((0, 3)), 1.0).shape == (0,)


def test_empty_geometry():
    g = bv.shadow_geometry(toy_scene().__class__())  # a scene without instances
    rays = er.EmbreeRays(g)
    try:
        o = np.zeros((3, 3), np.float32)
        assert not rays.occluded(o, o + 1, 1.0).any()
        assert rays.transmittance(o, o + 1, 1.0).tolist() == [1.0, 1.0, 1.0]
    finally:
        rays.release()


# --------------------------------------------------------------------------- lights


@pytest.fixture(scope="module")
def toy():
    scene = toy_scene()
    return scene, bv.build_bvh(bv.shadow_geometry(scene))


def _context(scene, bvh, tracer: str) -> shade.ShadowContext:
    return shade.ShadowContext.from_bvh(bvh, {i.object_name: i.object_id for i in scene.instances},
                               max(i.object_id for i in scene.instances), cpu_tracer=tracer)


def _look_down(loc) -> np.ndarray:
    m = matrix(loc)
    return m  # lights point down -Z in their own frame (Blender's convention)


LIGHTS = {
    "point": (Light("Point", type="POINT", radius=0.2, matrix_world=_look_down((0.3, -0.2, 3.0))), 4),
    "spot": (Light("Spot", type="SPOT", radius=0.1, spot_size=1.2,
                   matrix_world=_look_down((-0.5, 0.5, 3.5))), 4),
    "area": (Light("Area", type="AREA", size=1.5, size_y=0.8, shape="RECTANGLE",
                   matrix_world=_look_down((0.5, 0.5, 3.0))), 8),
    "sun": (Light("Sun", type="SUN", angle=0.1, matrix_world=_look_down((0, 0, 5))), 4),
}


def _instance(name: str) -> nb.LightInstance:
    light, samples = LIGHTS[name]
    return lights.light_instance(light, samples)


def _light_rays(li: nb.LightInstance, P: np.ndarray, Ng: np.ndarray, j: int):
    """The rays trace_light casts for sample j (to check grazing where tracers differ)."""
    n = len(P)
    lo = nb.evaluate_light(li, P.astype(np.float32), j, np.arange(n), Ng.astype(np.float32))
    L = nb.full(np.asarray(lo["L"], np.float64), n)
    dist = nb.full(np.asarray(lo["distance"], np.float64), n).reshape(n)
    return shade.shadow_rays(P.astype(np.float64), Ng.astype(np.float64), L, dist)


@pytest.mark.parametrize("name", sorted(LIGHTS))
def test_light_visibility_agrees_with_numpy(toy, name):
    scene, bvh = toy
    P, Ng, _ = scene_points(scene, np.random.default_rng(5), 4000)
    li = _instance(name)
    ref_ctx, emb_ctx = _context(scene, bvh, "numpy"), _context(scene, bvh, "embree")
    try:
        ref = shade.trace_light(ref_ctx, li, P.astype(np.float64), Ng.astype(np.float64), None)
        got = shade.trace_light(emb_ctx, li, P.astype(np.float64), Ng.astype(np.float64), None)
        assert 0.02 < ref.mean() < 0.98, "a meaningful test needs lit and shadowed samples"

        def graze(bad: np.ndarray) -> np.ndarray:
            rows, cols = np.unravel_index(bad, ref.shape)
            ok = np.zeros(len(bad), bool)
            for j in np.unique(cols):
                sel = cols == j
                o, d, tm = _light_rays(li, P[rows[sel]], Ng[rows[sel]], int(j))
                ok[sel] = grazing(bvh.geometry, o, d, tm)
            return ok

        check_agreement(f"{name} light", got, ref, graze, min_agreement=MIN_AGREEMENT)
    finally:
        emb_ctx.release()


# --------------------------------------------------------------------------- transparency


def test_transparent_layers_multiply_like_numpy():
    """Three glass panes of transparency 0.8, 0.5, 0.25 above a floor; a pane's
    transparency varies with u so the walk must report each hit's own barycentrics."""
    panes = []
    for k, z in enumerate((1.0, 1.5, 2.0)):
        panes.append(np.float32([[-2, -2, z], [4, 0, 0], [0, 4, 0]]))
        panes.append(np.float32([[2, 2, z], [-4, 0, 0], [0, -4, 0]]))
    floor = np.float32([[-1, -1, 0.5], [0.5, 0, 0], [0, 0.5, 0]])  # an opaque blocker
    tri = np.stack(panes + [floor])
    geom = bv.ShadowGeometry(tri[:, 0], tri[:, 1], tri[:, 2], np.zeros(len(tri), np.int32), {})
    bvh = bv.build_bvh(geom)
    order = bvh.geometry
    transparent = order.v0[:, 2] > 0.9  # the panes (BVH order)
    level = np.round(order.v0[:, 2] * 2).astype(int)  # 2, 3, 4 per pane height

    def transparency(t: np.ndarray, uv: np.ndarray) -> np.ndarray:
        base = np.choose(level[t] - 2, [0.8, 0.5, 0.25])
        return base * (0.75 + 0.25 * uv[:, 0])

    rng = np.random.default_rng(9)
    r = 20000
    o = np.column_stack([rng.uniform(-1.8, 1.8, (r, 2)), np.zeros(r)]).astype(np.float32)
    d = np.column_stack([rng.normal(0, 0.1, (r, 2)), np.ones(r)]).astype(np.float32)
    tmax = rng.uniform(0.2, 3.0, r).astype(np.float32)
    ref = bv.transmittance(bvh, o, d, tmax, transparent=transparent, transparency=transparency)
    rays = er.EmbreeRays(order)
    try:
        got = rays.transmittance(o, d, tmax, transparent=transparent, transparency=transparency)
    finally:
        rays.release()
    assert len(np.unique(np.round(ref, 3))) > 20, "many distinct products: a real test"
    close = np.isclose(got, ref, rtol=1e-5, atol=1e-7)
    bad = np.nonzero(~close)[0]
    print(f"transparent panes: {r} rays, {len(bad)} differ")
    assert close.mean() >= MIN_AGREEMENT
    assert grazing(order, o[bad], d[bad], tmax[bad]).all()


# --------------------------------------------------------------------------- the choice


def test_cpu_tracer_choice(monkeypatch):
    assert shade.resolve_cpu_tracer("auto") == "embree"
    assert shade.resolve_cpu_tracer("numpy") == "numpy"
    assert shade.cpu_tracer_name().startswith("Embree 4 (")
    monkeypatch.setenv(shade.CPU_TRACER_ENV, "numpy")
    assert shade.resolve_cpu_tracer() == "numpy"
    with pytest.raises(ValueError, match="expected one of auto, embree, numpy"):
        shade.resolve_cpu_tracer("optix")
    monkeypatch.setattr(er, "_embree", None)
    monkeypatch.setattr(er, "_embree_error", "ImportError: no module named embreex")
    assert shade.resolve_cpu_tracer("auto") == "numpy"
    assert shade.cpu_tracer_name("auto") == "numpy BVH"
    with pytest.raises(ValueError, match="pip install embreex"):
        shade.resolve_cpu_tracer("embree")


def test_shadow_context_uses_embree_by_default(toy):
    scene, _ = toy
    scene.lights.append(Light("Sun", type="SUN", matrix_world=matrix((0, 0, 5))))
    ctx = shade.shadow_context(scene)
    try:
        assert ctx.cpu_tracer == "embree"
        assert isinstance(ctx.rays(), er.EmbreeRays)
    finally:
        ctx.release()
        scene.lights.pop()
