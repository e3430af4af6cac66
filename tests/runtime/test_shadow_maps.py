"""Shadow maps (runtime.shadow_maps) against the ray tracer on the synthetic scene.

The synthetic scene is a floor under a floating square plate (``tests/gl/synthetic``);
its bake's shading points are looked up in the maps and traced with the GPU twin of
the numpy tracer (bit-equal to it, ``test_shadow_rays.py``), on the same light samples.

Tolerances (measured on llvmpipe at 1024 texels when they were set, bounds about 2x):

* hard lights (zero radius / angle, one sample): the maps agree with the rays on at
  least 99.5 % of the shading points (measured 99.82-100 %), and every point that
  differs lies within ``EDGE_BAND`` of a ray-traced shadow edge (rays that graze the
  plate's edge; the band is 1.5x the floor's shading-point spacing);
* soft lights with 16 samples (one ray per column): at most 1 % of the rays differ
  (measured 0.04-0.29 %) and the mean absolute difference of the per-point visibility
  is at most 0.01 (measured 0.0004-0.0029);
* soft lights with one sample (16 taps over the light's shape in one column) against
  rays with 64 samples: mean absolute difference at most 0.012 (measured 0.0018-0.0052,
  where one ray-traced sample is 0.005-0.020 off).
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from lightspeed.compiler.backends import glsl
from lightspeed.compiler.bake import shade
from lightspeed.compiler.bake.baker import BakeOptions, bake
from lightspeed.compiler.lights import light_instance
from lightspeed.compiler.scene import Light, LinkSet
from lightspeed.runtime.shadow_maps import (KIND_CUBE, KIND_ORTHO, KIND_PERSPECTIVE,
                                            ShadowMapError, ShadowMaps, map_view)
from lightspeed.runtime.shadow_rays import GpuShadowTracer

from tests.support.synthetic import scene as _scene

pytestmark = pytest.mark.gl

HARD_AGREEMENT = 0.995
EDGE_BAND = 0.05  # world units: 1.5x the shading points' spacing on the floor (0.033)
SOFT_RAY_DIFF = 0.01
SOFT_MEAN_DIFF = 0.01
FILTERED_MEAN_DIFF = 0.012


def _at(loc) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = loc
    return m


def _aim(loc, target=(0.0, 0.0, 0.0)) -> np.ndarray:
    """A light matrix at ``loc`` whose -Z points at ``target``."""
    z = np.asarray(loc, float) - target
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, np.cross(z, x), z, loc
    return m


LIGHTS = {
    "point_hard": Light("PointHard", type="POINT", radius=0.0, matrix_world=_at((1, -1, 3))),
    "point_soft": Light("PointSoft", type="POINT", radius=0.3, matrix_world=_at((1, -1, 3))),
    "spot_hard": Light("SpotHard", type="SPOT", radius=0.0, spot_size=math.radians(70),
                       matrix_world=_aim((2, -2, 3))),
    "spot_soft": Light("SpotSoft", type="SPOT", radius=0.15, spot_size=math.radians(70),
                       matrix_world=_aim((2, -2, 3))),
    "area": Light("Area", type="AREA", size=1.0, size_y=0.6, shape="RECTANGLE",
                  matrix_world=_aim((-1, 1, 3))),
    "area_disk": Light("AreaDisk", type="AREA", size=0.8, shape="DISK",
                       matrix_world=_aim((0.5, 1.5, 2.5))),
    "sun_hard": Light("SunHard", type="SUN", angle=0.0, matrix_world=_aim((1, 0.5, 3))),
    "sun_soft": Light("SunSoft", type="SUN", angle=math.radians(8),
                      matrix_world=_aim((1, 0.5, 3))),
}
HARD = ("point_hard", "spot_hard", "sun_hard")
SOFT = ("point_soft", "spot_soft", "area", "area_disk", "sun_soft")


@pytest.fixture(scope="module")
def baked(gl_ctx):
    # Shading rate 0.7 and the exact IFB: about two points per pixel, the point set and
    # spacing that EDGE_BAND and HARD_AGREEMENT are stated for (a fixed rate: the
    # dicing's light criterion would put extra points on exactly the shadow edges whose
    # share of disagreeing points these bounds count).
    result = bake(_scene(), BakeOptions(spp=4, resolution=(96, 64), shading_rate=0.7,
                                        ifb_min_weight=0.0, detail_tolerance=0.0),
                  ctx=gl_ctx)
    pts = shade.shading_points(result)
    sctx = shade.shadow_context(result.scene, result, world=True)
    return result, pts, sctx


@pytest.fixture(scope="module")
def maps(gl_ctx, baked):
    sm = ShadowMaps(gl_ctx, baked[2], resolution=1024)
    yield sm
    sm.release()


@pytest.fixture(scope="module")
def tracer(gl_ctx, baked):
    tr = GpuShadowTracer(gl_ctx, baked[2].bvh)
    yield tr
    tr.release()


def rays(tracer, baked, lt: Light, li, receive=None, sctx=None) -> np.ndarray:
    """Ray-traced visibility ``(n, samples)`` (the GPU twin of shade.light_visibility)."""
    result, pts, ctx0 = baked
    ctx = sctx or ctx0
    module = glsl.generate_light_glsl(li.program)
    res = tracer.light_visibility(module, module.pack(li.params), li.samples, pts["P"],
                                  pts["Ng"], blocker_mask=shade.blocker_mask(
                                      ctx, result.scene, lt), receiver_mask=receive)
    try:
        return np.ascontiguousarray(res.read().T)
    finally:
        res.release()


def _edge_distance(P: np.ndarray, vis: np.ndarray, which: np.ndarray) -> np.ndarray:
    """For points ``which``, the distance to the nearest point of opposite visibility."""
    out = np.zeros(len(which))
    for k, i in enumerate(which):
        other = np.nonzero(vis != vis[i])[0]
        out[k] = np.linalg.norm(P[other] - P[i], axis=1).min() if len(other) else np.inf
    return out


# --------------------------------------------------------------------------- accuracy


@pytest.mark.parametrize("name", HARD)
def test_hard_shadows_match_rays(maps, tracer, baked, name):
    lt = LIGHTS[name]
    li = light_instance(lt, 1)
    ref = rays(tracer, baked, lt, li)
    got = maps.visibility(lt, li, baked[1])
    assert got.shape == ref.shape == (len(baked[1]["P"]), 1) and got.dtype == np.float32
    assert 0.02 < (ref == 0).mean() < 0.98, "a meaningful test needs shadowed and lit points"
    bad = np.nonzero(got[:, 0] != ref[:, 0])[0]
    agree = 1.0 - len(bad) / len(ref)
    print(f"{name}: agreement {agree:.4%} ({len(bad)} points differ)")
    assert agree >= HARD_AGREEMENT, (name, agree)
    dist = _edge_distance(baked[1]["P"].astype(np.float64), ref[:, 0], bad)
    assert (dist <= EDGE_BAND).all(), (name, dist.max())


@pytest.mark.parametrize("name", SOFT)
def test_soft_shadows_per_sample_match_rays(maps, tracer, baked, name):
    """16 samples: each column is that light sample's own ray, marched through the map."""
    lt = LIGHTS[name]
    li = light_instance(lt, 16)
    ref = rays(tracer, baked, lt, li)
    got = maps.visibility(lt, li, baked[1])
    assert got.shape == ref.shape
    assert set(np.unique(got)) <= {0.0, 1.0}  # one ray per column
    penumbra = (ref.min(axis=1) == 0) & (ref.max(axis=1) == 1)
    assert penumbra.sum() > 100, "a meaningful test needs a penumbra"
    ray_diff = (got != ref).mean()
    mean_diff = np.abs(got.mean(axis=1) - ref.mean(axis=1)).mean()
    print(f"{name}: rays differing {ray_diff:.4%}, mean |diff| {mean_diff:.5f}, "
          f"penumbra points {int(penumbra.sum())}")
    assert ray_diff <= SOFT_RAY_DIFF, (name, ray_diff)
    assert mean_diff <= SOFT_MEAN_DIFF, (name, mean_diff)


@pytest.mark.parametrize("name", ("point_soft", "area", "sun_soft"))
def test_one_sample_soft_lights_are_filtered(maps, tracer, baked, name):
    """One sample: the column averages 16 taps over the light's shape (soft, like many
    ray-traced samples), where one ray-traced sample is hard."""
    lt = LIGHTS[name]
    got = maps.visibility(lt, light_instance(lt, 1), baked[1])[:, 0]
    ref64 = rays(tracer, baked, lt, light_instance(lt, 64)).mean(axis=1)
    hard = rays(tracer, baked, lt, light_instance(lt, 1))[:, 0]
    partial = (got > 0) & (got < 1)
    assert partial.sum() > 100  # soft: a penumbra of fractional values
    diff = np.abs(got - ref64).mean()
    print(f"{name}: filtered vs 64 ray samples mean |diff| {diff:.5f}, one ray sample "
          f"{np.abs(hard - ref64).mean():.5f}")
    assert diff <= FILTERED_MEAN_DIFF, (name, diff)
    assert diff < np.abs(hard - ref64).mean()


# --------------------------------------------------------------------------- flags, linking


def test_cast_shadow_off_makes_no_map(maps, baked):
    lt = copy.deepcopy(LIGHTS["point_soft"])
    lt.cast_shadow = False
    li = light_instance(lt, 4)
    before = dict(maps.stats)
    assert maps.visibility(lt, li, baked[1]) is None
    recv = baked[0].sample_instance == 0
    vis = maps.visibility(lt, li, baked[1], recv)
    np.testing.assert_array_equal(vis, np.repeat(recv[:, None], 4, 1).astype(np.float32))
    assert maps.stats["maps_rendered"] == before["maps_rendered"]
    assert maps.stats["lookups"] == before["lookups"]


def test_object_that_casts_no_shadow_is_not_drawn(gl_ctx, tracer, baked):
    """The plate with cast_shadow off: no shadow on the floor, as the ray tracer."""
    result, pts, _ = baked
    scene = copy.deepcopy(result.scene)
    for inst in scene.instances:
        inst.cast_shadow = inst.object_name != "Box"
    sctx = shade.shadow_context(scene)
    sm = ShadowMaps(gl_ctx, sctx)
    tr = GpuShadowTracer(gl_ctx, sctx.bvh)
    try:
        lt = LIGHTS["point_soft"]
        li = light_instance(lt, 8)
        got = sm.visibility(lt, li, pts)
        ref = rays(tr, baked, lt, li, sctx=sctx)
        floor = result.instances.index("Floor")
        on_floor = result.sample_instance == floor
        assert (ref[on_floor] == 1).all() and (got[on_floor] == 1).all()
        assert (got != ref).mean() <= SOFT_RAY_DIFF
        assert not (sm.read_map(sm.view_for(lt, li))[..., 1] == 2).any()  # no Box texel
    finally:
        sm.release()
        tr.release()


def test_shadow_linking_blockers(maps, tracer, baked):
    """Only the objects of a light's blocker set cast its shadows (per-light maps drawn
    with the set); the object-id channel shows which object each texel holds."""
    base = LIGHTS["point_hard"]
    li = light_instance(base, 1)
    box_id = next(i.object_id for i in baked[0].scene.instances if i.object_name == "Box")
    ids = maps.read_map(maps.view_for(base, li))[..., 1]
    assert (ids == box_id).any() and (ids == -1).any()
    full = maps.visibility(base, li, baked[1])
    for blockers, shadowed in ((LinkSet("B", exclude=["Box"]), False),
                               (LinkSet("B", include=["Box"]), True)):
        lt = copy.deepcopy(base)
        lt.blockers = blockers
        got = maps.visibility(lt, li, baked[1])
        ref = rays(tracer, baked, lt, li)
        assert (got != ref).mean() <= 1.0 - HARD_AGREEMENT
        if shadowed:
            np.testing.assert_array_equal(got, full)
        else:
            assert (got == 1).all() and (ref == 1).all()
            assert not (maps.read_map(maps.view_for(lt, li))[..., 1] == box_id).any()


def test_receivers_light_linking(maps, tracer, baked):
    lt = copy.deepcopy(LIGHTS["spot_soft"])
    lt.receivers = LinkSet("R", exclude=["Box"])
    result = baked[0]
    recv = shade.receiver_mask(result.scene, lt, result.instances, result.sample_instance)
    assert recv is not None and (~recv).any() and recv.any()
    li = light_instance(lt, 16)
    got = maps.visibility(lt, li, baked[1], recv)
    ref = rays(tracer, baked, lt, li, recv)
    assert (got[~recv] == 0).all() and (ref[~recv] == 0).all()
    assert (got != ref).mean() <= SOFT_RAY_DIFF


# --------------------------------------------------------------------------- behaviour


def test_deterministic(gl_ctx, maps, baked):
    lt = LIGHTS["area"]
    li = light_instance(lt, 4)
    a = maps.visibility(lt, li, baked[1])
    b = maps.visibility(lt, li, baked[1])
    fresh = ShadowMaps(gl_ctx, baked[2])
    try:
        c = fresh.visibility(lt, li, baked[1])
    finally:
        fresh.release()
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, c)


def test_map_reused_until_the_light_moves(maps, baked):
    lt = copy.deepcopy(LIGHTS["spot_soft"])
    li = light_instance(lt, 2)
    first = maps.visibility(lt, li, baked[1])
    rendered = maps.stats["maps_rendered"]
    lt.color, lt.energy = (1.0, 0.2, 0.1), 77.0  # colour and energy: same map
    again = maps.visibility(lt, light_instance(lt, 2), baked[1])
    assert maps.stats["maps_rendered"] == rendered
    np.testing.assert_array_equal(first, again)
    lt.matrix_world = _aim((2.2, -2, 3))  # moved: a new map
    maps.visibility(lt, light_instance(lt, 2), baked[1])
    assert maps.stats["maps_rendered"] == rendered + 1


def test_subset_rows_equal_full_rows(maps, baked):
    lt = LIGHTS["sun_soft"]
    li = light_instance(lt, 4)
    full = maps.visibility(lt, li, baked[1])
    idx = np.arange(0, len(full), 7)
    np.testing.assert_array_equal(maps.visibility(lt, li, baked[1], idx=idx), full[idx])


def test_least_recently_used_maps_are_dropped(gl_ctx, baked):
    sm = ShadowMaps(gl_ctx, baked[2], resolution=64, max_resident=2)
    try:
        for name in ("point_hard", "spot_hard", "sun_hard"):
            sm.visibility(LIGHTS[name], light_instance(LIGHTS[name], 1), baked[1])
        assert sm.resident == 2 and sm.stats["maps_rendered"] == 3
        sm.visibility(LIGHTS["point_hard"], light_instance(LIGHTS["point_hard"], 1),
                      baked[1])
        assert sm.stats["maps_rendered"] == 4  # it was dropped: rendered again
    finally:
        sm.release()
    assert sm.resident == 0 and not sm._res and not sm._programs


def test_map_views_by_light_type():
    """Plain descriptions: spot frustum from the cone, point cube, area cube without the
    face behind it, sun ortho fitted to the receivers."""
    bounds = (np.array([-2.0, -2.0, 0.0]), np.array([2.0, 2.0, 1.0]))
    li = {k: light_instance(v, 1).params for k, v in LIGHTS.items()}
    spot = map_view("SPOT", li["spot_soft"], "s", 512, bounds)
    assert spot.kind == KIND_PERSPECTIVE and spot.faces == 1
    assert math.isclose(math.atan(spot.tan_half), math.radians(35 + 8))
    wide = map_view("SPOT", {**li["spot_soft"], "spot_size": math.radians(160)}, "w", 512,
                    bounds)
    assert wide.kind == KIND_CUBE and wide.faces == 6
    assert map_view("POINT", li["point_soft"], "p", 512, bounds).faces == 6
    area = map_view("AREA", li["area"], "a", 512, bounds)
    assert area.kind == KIND_CUBE and area.faces == 5 and area.slots[4] == -1
    assert area.atlas_size == (1536, 1024)
    rng = np.random.default_rng(0)
    rec = rng.uniform([-1.0, -0.5, 0.0], [0.5, 1.0, 0.0], (200, 3))
    sun = map_view("SUN", li["sun_soft"], "u", 512, bounds, rec)
    assert sun.kind == KIND_ORTHO
    rot = np.asarray(sun.rotations[5])
    eye = (rec - np.asarray(sun.origin)) @ rot.T
    assert (np.abs(eye[:, :2]) <= np.asarray(sun.half_extent)).all()
    assert (-eye[:, 2] >= 0).all() and (-eye[:, 2] <= sun.far).all()
    # Fitted: much tighter than the whole scene's footprint.
    whole = map_view("SUN", li["sun_soft"], "u", 512, bounds)
    assert max(sun.half_extent) < 0.8 * max(whole.half_extent)


def test_errors(gl_ctx, maps, baked):
    pts = baked[1]
    lt = LIGHTS["point_soft"]
    li = light_instance(lt, 2)
    with pytest.raises(ShadowMapError, match=r"receive has shape \(3,\), expected"):
        maps.visibility(lt, li, pts, np.ones(3, bool))
    with pytest.raises(ShadowMapError, match="must both be"):
        maps.visibility(lt, li, {"P": pts["P"], "Ng": pts["Ng"][:5]})
    with pytest.raises(ShadowMapError, match="idx"):
        maps.visibility(lt, li, pts, idx=np.array([len(pts["P"])]))
    world = shade.world_light((0.1, 0.1, 0.1), 4)
    with pytest.raises(ShadowMapError, match="light program is WORLD, expected SUN"):
        maps.visibility(Light(shade.WORLD_LIGHT, type="SUN"), world, pts)
    with pytest.raises(ShadowMapError, match="serve POINT, SPOT, AREA, SUN"):
        map_view("MESH", {}, "m", 64, (np.zeros(3), np.ones(3)))
    with pytest.raises(ShadowMapError, match="expected at most"):
        ShadowMaps(gl_ctx, baked[2], resolution=100000)
    transparent = copy.copy(baked[2])
    transparent.transparent = np.ones(baked[2].bvh.geometry.triangle_count, bool)
    with pytest.raises(ShadowMapError, match="transparent shadows"):
        ShadowMaps(gl_ctx, transparent)
    with pytest.raises(ShadowMapError, match="expected a shade.ShadowContext"):
        ShadowMaps(gl_ctx, object())


# --------------------------------------------------------------------------- session


def test_session_with_shadow_maps(gl_ctx, baked, tmp_path):
    """``Session(shadow_mode="maps")`` renders every level from the maps, and its final
    image is close to the ray-traced session's (the synthetic scene's point light with
    radius 0.2 and sun with a 3-degree angle, one sample each: maps filter 16 taps,
    rays trace one -- the difference is the penumbrae, bounded by 1 % of the image
    maximum on average); a colour edit reuses the map, a move renders a new one."""
    from lightspeed.compiler.bake.cache_io import write_bake
    from lightspeed.runtime.session import Session

    path = str(tmp_path / "cache")
    write_bake(baked[0], path)
    plain = Session(path, backend="gl", ctx=gl_ctx)
    try:
        rays_img = plain.render(3).image
    finally:
        plain.release()
    s = Session(path, backend="gl", ctx=gl_ctx, shadow_mode="maps")
    try:
        levels = [s.render(level).image for level in range(4)]
        maps = s._maps
        rendered = maps.stats["maps_rendered"]
        assert rendered >= 2  # Key (cube) and Sun (ortho)
        s.set_light("Key", color=(1.0, 0.5, 0.5))  # colour only: no new map
        s.render(3)
        assert maps.stats["maps_rendered"] == rendered
        s.set_light("Key", location=(0.5, -1.0, 3.0))  # moved: a new map
        s.render(3)
        assert maps.stats["maps_rendered"] > rendered
    finally:
        s.release()
    assert all(np.isfinite(img).all() for img in levels)
    diff = np.abs(levels[3][..., :3] - rays_img[..., :3])
    print(f"session maps vs rays: mean |diff| {diff.mean():.5f}, max {diff.max():.4f}, "
          f"image max {rays_img[..., :3].max():.3f}")
    assert diff.mean() <= 0.01 * rays_img[..., :3].max()
