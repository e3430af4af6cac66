"""The GPU shadow-ray tracer (runtime.shadow_rays) against the numpy definition.

Raw rays are compared with :func:`compiler.bake.bvh.occluded`; light visibility with
:func:`compiler.bake.shade.light_visibility` on the same light samples.

Agreement criterion.  Both tracers run the same float32 operations in the same order
(the shader marks them ``precise``), so flags are expected to be equal; what may still
differ is the last bit of a few operations (llvmpipe flushes denormals, and for lights
the GLSL light functions' sin/cos/sqrt/normalize are not numpy's bit for bit, so the
light direction ``L`` may differ by an ulp or so).  Such a difference can flip only a
ray that passes within rounding distance of a triangle edge, or whose hit lies within
rounding distance of tmax or tmin.  So each comparison requires >= 99.99% agreement,
and every disagreeing ray is checked, against every triangle in float64, to graze:
its plane hit lies within ``GRAZE`` (relative to the scene's and the ray's scale) of an
edge of a triangle, or at a distance within ``GRAZE`` of tmin/tmax.  The criterion is
itself tested: 8-ulp changes to rays aimed at edges flip only rays it accepts, while
origins moved by 1e-3 flip rays it rejects.  The agreement measured on llvmpipe is in
fact 100% on every case here (``-s`` prints the figures); a GPU whose division or
transcendental functions round differently may need the tolerance.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from lightspeed.compiler import lights
from lightspeed.compiler import scene as sc
from lightspeed.compiler.backends import glsl
from lightspeed.compiler.backends import numpy_backend as nb
from lightspeed.compiler.bake import bvh as bv
from lightspeed.compiler.bake import shade
from lightspeed.runtime.shadow_rays import (STACK_DEPTH, GpuLightRays, GpuShadowTracer,
                                            ShadowRayError,
                                            light_source, rays_source)

from tests.support.rays import check_agreement, grazing, matrix, scene_points, soup, toy_scene

pytestmark = pytest.mark.gl

def test_grazing_criterion_flags_edges_and_tmax():
    """The tolerance check itself: edge and tmax grazers are flagged, clean rays not."""
    v0 = np.float32([[0, 0, 0], [1, 1, 0]])
    e1 = np.float32([[1, 0, 0], [-1, 0, 0]])
    e2 = np.float32([[0, 1, 0], [0, -1, 0]])  # two triangles sharing the edge x + y = 1
    geom = bv.ShadowGeometry(v0, e1, e2, np.zeros(2, np.int32), {})
    o = np.float32([[0.5, 0.5 + 3e-6, 1], [0.25, 0.25, 1], [0.25, 0.25, 1], [0.25, 0.25, 1],
                    [2.0, 2.0, 1]])
    d = np.float32([[0, 0, -1], [0, 0, -1], [0, 0, -1], [0, 0, -2], [0, 0, -1]])
    tmax = np.float32([5, 5, 1 + 2e-6, 0.5, 5])  # ray 3: t = 0.5 = tmax in d's units
    assert grazing(geom, o, d, tmax).tolist() == [True, False, True, True, False]


def test_grazing_criterion_accepts_rounding_and_rejects_bugs(soup_bvh):
    """Rounding-sized changes to rays aimed at triangle edges flip only grazing rays; a
    real error (origins off by 1e-3) flips rays that the criterion rejects."""
    rng = np.random.default_rng(4)
    geom = soup_bvh.geometry
    r = 3000
    tri = rng.integers(0, geom.triangle_count, r)
    target = geom.v0[tri] + rng.random((r, 1)).astype(np.float32) * geom.e1[tri]  # on an edge
    o = rng.uniform(-1.5, 1.5, (r, 3)).astype(np.float32)
    d = (target - o).astype(np.float32)
    tmax = np.full(r, 1.01, np.float32)  # just past the edge (t = 1)
    ref = bv.occluded(soup_bvh, o, d, tmax)
    # Directions off by 8 ulps (more than a GLSL light function's error).
    ulp = (d * (1 + rng.choice([-8, 8], (r, 3)) * np.finfo(np.float32).eps)).astype(np.float32)
    bad = np.nonzero(bv.occluded(soup_bvh, o, ulp, tmax) != ref)[0]
    assert len(bad) > 10
    assert grazing(geom, o[bad], d[bad], tmax[bad]).all()
    # A bug-sized error on generic rays: flips that the criterion must reject.
    r = 20000
    o = rng.uniform(-1.5, 1.5, (r, 3)).astype(np.float32)
    d = rng.normal(size=(r, 3)).astype(np.float32)
    tmax = rng.uniform(0.0, 3.0, r).astype(np.float32)
    ref = bv.occluded(soup_bvh, o, d, tmax)
    moved = (o + rng.normal(size=(r, 3)) * 1e-3).astype(np.float32)
    bad = np.nonzero(bv.occluded(soup_bvh, moved, d, tmax) != ref)[0]
    assert len(bad) > 10
    assert grazing(geom, o[bad], d[bad], tmax[bad]).mean() < 0.2


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def soup_bvh() -> bv.BVH:
    return bv.build_bvh(soup(np.random.default_rng(7), 3000))


@pytest.fixture(scope="module")
def soup_tracer(gl_ctx, soup_bvh):
    tracer = GpuShadowTracer(gl_ctx, soup_bvh)
    yield tracer
    tracer.release()


@pytest.fixture(scope="module")
def toy():
    scene = toy_scene()
    return scene, shade.ShadowContext.from_bvh(bv.build_bvh(bv.shadow_geometry(scene)),
                                      {i.object_name: i.object_id for i in scene.instances},
                                      max(i.object_id for i in scene.instances))


@pytest.fixture(scope="module")
def toy_tracer(gl_ctx, toy):
    tracer = GpuShadowTracer(gl_ctx, toy[1].bvh)
    yield tracer
    tracer.release()


# --------------------------------------------------------------------------- raw rays


def _compare_rays(tracer, bvh, o, d, tmax, label, mask=None, tmin=0.0):
    gpu = tracer.trace_rays(o, d, tmax, blocker_mask=mask, tmin=tmin)
    ref = bv.occluded(bvh, o, d, tmax, blocker_mask=mask, tmin=tmin)
    assert 0.05 < ref.mean() < 0.95, "a meaningful test needs hits and misses"
    tm = np.broadcast_to(np.asarray(tmax, np.float32), (len(o),))
    check_agreement(label, gpu, ref, lambda b: grazing(bvh.geometry, o[b], d[b], tm[b], tmin))
    return gpu


def test_random_soup_rays(soup_tracer, soup_bvh):
    rng = np.random.default_rng(1)
    r = 60000
    o = rng.uniform(-1.5, 1.5, (r, 3)).astype(np.float32)
    d = rng.normal(size=(r, 3)).astype(np.float32)
    tmax = rng.uniform(0.0, 3.0, r).astype(np.float32)
    _compare_rays(soup_tracer, soup_bvh, o, d, tmax, "soup")


def test_random_soup_rays_blockers_tmin_scalar_tmax(soup_tracer, soup_bvh):
    rng = np.random.default_rng(2)
    r = 30000
    o = rng.uniform(-1.5, 1.5, (r, 3)).astype(np.float32)
    d = (rng.normal(size=(r, 3)) * rng.uniform(0.1, 10, (r, 1))).astype(np.float32)
    mask = np.array([True, False, True, False, True, False])  # longer than the ids: fine
    _compare_rays(soup_tracer, soup_bvh, o, d, np.float32(0.8), "soup, blockers, tmin",
                  mask=mask, tmin=0.05)


def test_scene_rays_axis_aligned_and_on_planes(toy_tracer, toy):
    """Axis-aligned rays (0 * inf in the slab test), origins on box planes, rays in the
    ground's plane (parallel to its triangles, grazing the boxes' bottom edges), rays
    that end on a surface (t == tmax within rounding) and random rays."""
    bvh = toy[1].bvh
    rng = np.random.default_rng(3)
    r = 8000
    xy = rng.uniform(-4.5, 4.5, (r, 2))
    down = np.concatenate([xy, np.full((r, 1), 3.0)], axis=1)
    axes = np.eye(3)[rng.integers(0, 3, r)] * rng.choice([-1.0, 1.0], (r, 1))
    side = rng.uniform(-3, 3, (r, 3))
    side[: r // 2, 0] = -1.5  # exactly on Box1's corner x (and other node planes)
    side[r // 2:, 2] = 0.8  # exactly on Box2's top
    tgt = np.concatenate([xy, np.zeros((r, 1))], axis=1)  # ground points: t == tmax
    sky = rng.uniform(-3, 3, (r, 3)) + [0, 0, 4]
    rand_d = rng.normal(size=(r, 3))
    flat = np.concatenate([xy, np.zeros((r, 1))], axis=1)
    flat_d = np.concatenate([rng.normal(size=(r, 2)), np.zeros((r, 1))], axis=1)
    o = np.concatenate([down, side, sky, sky, flat]).astype(np.float32)
    d = np.concatenate([np.tile([0.0, 0.0, -1.0], (r, 1)), axes, tgt - sky, rand_d, flat_d])
    d = d.astype(np.float32)
    tmax = np.concatenate([np.full(r, 10.0), np.full(r, 10.0), np.ones(r),
                           np.full(r, 20.0), np.full(r, 5.0)]).astype(np.float32)
    _compare_rays(toy_tracer, bvh, o, d, tmax, "scene rays")


def test_empty_bvh(gl_ctx):
    empty = bv.build_bvh(bv.ShadowGeometry(np.zeros((0, 3), np.float32),
                                           np.zeros((0, 3), np.float32),
                                           np.zeros((0, 3), np.float32),
                                           np.zeros(0, np.int32), {}))
    tracer = GpuShadowTracer(gl_ctx, empty)
    try:
        o = np.zeros((10, 3), np.float32)
        d = np.tile(np.float32([0, 0, 1]), (10, 1))
        assert not tracer.trace_rays(o, d, 1.0).any()
        assert len(tracer.trace_rays(o[:0], d[:0], 1.0)) == 0
        mod = glsl.generate_light_glsl(lights.sun_light())
        vis = tracer.light_visibility(mod, mod.pack({}), 2, o, d)
        assert (vis.read() == 1.0).all()
        vis.release()
    finally:
        tracer.release()


def test_deep_bvh_is_refused(gl_ctx):
    """A chain deeper than the traversal stack is refused on upload, not mid-trace."""
    depth = STACK_DEPTH
    n = 2 * depth + 1
    left = np.full(n, -1, np.int32)
    right = np.zeros(n, np.int32)
    count = np.zeros(n, np.int32)
    for k in range(depth):  # node 2k: inner, children 2k+1 (leaf) and 2k+2
        left[2 * k], right[2 * k] = 2 * k + 1, 2 * k + 2
        right[2 * k + 1], count[2 * k + 1] = 0, 1
    count[n - 1] = 1
    geom = soup(np.random.default_rng(0), 1)
    bvh = bv.BVH(np.full((n, 3), -1, np.float32), np.ones((n, 3), np.float32), left, right,
                 count, geom)
    with pytest.raises(ShadowRayError, match="stack"):
        GpuShadowTracer(gl_ctx, bvh)


def test_size_errors(soup_tracer):
    o = np.zeros((4, 3), np.float32)
    with pytest.raises(ShadowRayError, match=r"expected \(4, 3\)"):
        soup_tracer.trace_rays(o, np.zeros((5, 3), np.float32), 1.0)
    with pytest.raises(ShadowRayError, match=r"expected \(\) or \(4,\)"):
        soup_tracer.trace_rays(o, o, np.ones(3, np.float32))
    with pytest.raises(ShadowRayError, match=r"at least \(5,\)"):
        soup_tracer.trace_rays(o, o, 1.0, blocker_mask=np.ones(3, bool))
    mod = glsl.generate_light_glsl(lights.point_light())
    with pytest.raises(ShadowRayError, match=f"expects {mod.size}"):
        soup_tracer.light_visibility(mod, np.zeros(mod.size + 1), 1, o, o)
    with pytest.raises(ShadowRayError, match=r"expected \(4, 3\)"):
        soup_tracer.light_visibility(mod, mod.pack({}), 1, o, o[:3])
    with pytest.raises(ShadowRayError, match=r"expected \(4,\)"):
        soup_tracer.light_visibility(mod, mod.pack({}), 1, o, o, receiver_mask=np.ones(3))
    small = soup_tracer.ctx.buffer(reserve=12)
    try:
        with pytest.raises(ShadowRayError, match="expected 4"):
            soup_tracer.light_visibility(mod, mod.pack({}), 1, small, small, n=4)
        with pytest.raises(ShadowRayError, match="at least 8"):
            soup_tracer.light_visibility(mod, mod.pack({}), 2, o, o, out=small)
    finally:
        small.release()


# --------------------------------------------------------------------------- lights


def _light(kind: str, **kw) -> sc.Light:
    lt = sc.Light(kind, type=kind.split("_")[0], **kw)
    return lt


def _lights() -> dict[str, sc.Light]:
    out = {}
    m = matrix((0.6, 0.4, 4.0))
    out["POINT"] = _light("POINT", matrix_world=m, radius=0.5)
    out["POINT_sphere"] = _light("POINT_sphere", matrix_world=matrix((-2.0, 1.0, 3.0)),
                                 radius=0.4, use_soft_falloff=False)
    # A spot at (3, -3, 4) aimed at the origin (its -Z toward the scene).
    aim = -np.array([3.0, -3.0, 4.0]) / np.linalg.norm([3.0, -3.0, 4.0])
    z = -aim
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    ms = np.eye(4)
    ms[:3, 0], ms[:3, 1], ms[:3, 2], ms[:3, 3] = x, np.cross(z, x), z, (3.0, -3.0, 4.0)
    out["SPOT"] = _light("SPOT", matrix_world=ms, radius=0.3, spot_size=math.radians(60),
                         spot_blend=0.3)
    ma = matrix((0.0, 0.5, 3.5), rot_z=0.4)
    out["AREA_rect"] = _light("AREA_rect", matrix_world=ma, shape="RECTANGLE", size=2.0,
                              size_y=1.0)
    out["AREA_ellipse"] = _light("AREA_ellipse", matrix_world=ma, shape="ELLIPSE", size=1.5,
                                 size_y=2.5)
    ms2 = np.eye(4)
    ms2[:3, :3] = ms[:3, :3]
    out["SUN"] = _light("SUN", matrix_world=ms2, angle=math.radians(10.0))
    return out


LIGHTS = _lights()
SAMPLES = 6


def _numpy_rays(li, P, Ng, pairs):
    """numpy's shadow rays (origin, direction, tmax) for (point, sample) pairs."""
    o, d, t = [], [], []
    for i, j in pairs:
        lo = nb.evaluate_light(li, P[i:i + 1], int(j), np.array([i]),
                               np.asarray(Ng[i:i + 1], np.float32))
        L = nb.full(np.asarray(lo["L"], np.float64), 1)
        dist = nb.full(np.asarray(lo["distance"], np.float64), 1).reshape(1)
        oo, dd, tt = shade.shadow_rays(P[i:i + 1].astype(np.float64),
                                       Ng[i:i + 1].astype(np.float64), L, dist)
        o.append(oo[0])
        d.append(dd[0])
        t.append(tt[0])
    return (np.asarray(o, np.float32), np.asarray(d, np.float32),
            np.asarray(t, np.float32))


def _compare_light(tracer, toy, lt: sc.Light, n: int, seed: int, label: str):
    scene, ctx = toy
    rng = np.random.default_rng(seed)
    P, Ng, inst = scene_points(scene, rng, n)
    li = lights.light_instance(lt, SAMPLES)
    names = tuple(i.name for i in scene.instances)
    recv = shade.receiver_mask(scene, lt, names, inst)
    ref = shade.light_visibility(ctx, scene, lt, li, P.astype(np.float64),
                                 Ng.astype(np.float64), recv).T
    mod = glsl.generate_light_glsl(li.program)
    vis = tracer.light_visibility(mod, mod.pack(li.params), li.samples, P, Ng,
                                  blocker_mask=shade.blocker_mask(ctx, scene, lt),
                                  receiver_mask=recv)
    try:
        gpu = vis.read()
    finally:
        vis.release()
    assert gpu.shape == (SAMPLES, n) and gpu.dtype == np.float32
    assert 0.02 < (ref == 0).mean() < 0.98, "a meaningful test needs shadowed and lit rays"

    def graze(bad):
        j, i = np.divmod(bad, n)
        if recv is not None:
            assert recv[i].all(), "points the light does not reach must agree exactly"
        o, d, t = _numpy_rays(li, P, Ng, zip(i, j))
        mask = shade.blocker_mask(ctx, scene, lt)
        geom = ctx.bvh.geometry
        if mask is not None:
            keep = mask[geom.object_id]
            geom = bv.ShadowGeometry(geom.v0[keep], geom.e1[keep], geom.e2[keep],
                                     geom.object_id[keep], {})
        return grazing(geom, o, d, t)

    check_agreement(label, gpu, ref, graze)
    return gpu, ref


@pytest.mark.parametrize("name", list(LIGHTS))
def test_light_visibility(toy_tracer, toy, name):
    _compare_light(toy_tracer, toy, LIGHTS[name], 3000, 11, name)


def test_light_visibility_blockers(toy_tracer, toy):
    """Shadow linking: only Box1 and the big ball block this light."""
    base = LIGHTS["POINT"]
    lt = sc.Light("POINT_blockers", type="POINT", matrix_world=base.matrix_world, radius=0.5,
                  blockers=sc.LinkSet("Blockers", include=["Box1", "Ball"]))
    gpu, _ = _compare_light(toy_tracer, toy, lt, 3000, 12, "POINT blockers")
    full, _ = _compare_light(toy_tracer, toy, base, 3000, 12, "POINT all blockers")
    assert (gpu >= full).all() and (gpu > full).any()  # fewer blockers: more light


def test_light_visibility_receivers(toy_tracer, toy):
    """Light linking: the spot does not reach Box2 or the small ball; shadow linking
    excludes the ground from blocking."""
    base = LIGHTS["SPOT"]
    lt = sc.Light("SPOT_linked", type="SPOT", matrix_world=base.matrix_world,
                  radius=0.3, spot_size=base.spot_size, spot_blend=base.spot_blend,
                  receivers=sc.LinkSet("Receivers", exclude=["Box2", "Ball2"]),
                  blockers=sc.LinkSet("Blockers", exclude=["Ground"]))
    gpu, ref = _compare_light(toy_tracer, toy, lt, 3000, 13, "SPOT receivers")
    scene = toy[0]
    _, _, inst = scene_points(scene, np.random.default_rng(13), 3000)
    off = np.isin(inst, [2, 4])
    assert off.any() and (gpu[:, off] == 0).all()


def test_gl_buffers_and_program_cache(gl_ctx, toy_tracer, toy):
    """P, Ng and the receiver mask as GL buffers, output into a caller's buffer at an
    offset: equal to the numpy-array path; one program per light type."""
    scene, _ = toy
    rng = np.random.default_rng(21)
    n = 1000
    P, Ng, inst = scene_points(scene, rng, n)
    recv = inst != 3
    li = lights.light_instance(LIGHTS["AREA_rect"], 4)
    mod = glsl.generate_light_glsl(li.program)
    rec = mod.pack(li.params)
    first = toy_tracer.light_visibility(mod, rec, 4, P, Ng, receiver_mask=recv)
    expected = first.read()
    first.release()
    before = toy_tracer.programs
    bufs = [gl_ctx.buffer(P.tobytes()), gl_ctx.buffer(Ng.tobytes()),
            gl_ctx.buffer(recv.astype(np.uint32).tobytes()),
            gl_ctx.buffer(np.full(10 + 4 * n + 5, 7.0, np.float32).tobytes())]
    try:
        res = toy_tracer.light_visibility(mod, rec, 4, bufs[0], bufs[1], receiver_mask=bufs[2],
                                          out=bufs[3], out_offset=10)
        assert not res.owned and res.offset == 10
        np.testing.assert_array_equal(res.read(), expected)
        raw = np.frombuffer(bufs[3].read(), np.float32)
        assert (raw[:10] == 7.0).all() and (raw[-5:] == 7.0).all()  # nothing else written
        res.release()  # not owned: the caller's buffer stays usable
        assert bufs[3].size == (10 + 4 * n + 5) * 4
    finally:
        for b in bufs:
            b.release()
    assert toy_tracer.programs == before  # same light type: no new program
    # A second light type adds one program; its source inlines the light function.
    sun = glsl.generate_light_glsl(lights.sun_light())
    assert sun.function in light_source(sun) and "light_" not in rays_source()
    toy_tracer.light_program(sun)
    toy_tracer.light_program(sun)
    assert toy_tracer.programs <= before + 1


def test_deterministic(toy_tracer, toy):
    scene, _ = toy
    P, Ng, _ = scene_points(scene, np.random.default_rng(5), 2000)
    li = lights.light_instance(LIGHTS["POINT"], 3)
    mod = glsl.generate_light_glsl(li.program)
    runs = []
    for _ in range(2):
        v = toy_tracer.light_visibility(mod, mod.pack(li.params), 3, P, Ng)
        runs.append(v.read())
        v.release()
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.parametrize("name", ["POINT", "AREA_rect", "SPOT", "SUN"])
def test_light_rays_for_a_cpu_tracer(toy_tracer, toy, name):
    """light_rays hands a CPU tracer the rays light_visibility traces: through the numpy
    BVH they give its answer bit for bit; through Embree the agreement criterion."""
    scene, ctx = toy
    lt = LIGHTS[name]
    P, Ng, _ = scene_points(scene, np.random.default_rng(21), 2000)
    li = lights.light_instance(lt, SAMPLES)
    mod = glsl.generate_light_glsl(li.program)
    mask = shade.blocker_mask(ctx, scene, lt)
    vis = toy_tracer.light_visibility(mod, mod.pack(li.params), li.samples, P, Ng,
                                      blocker_mask=mask)
    try:
        gpu = vis.read()
    finally:
        vis.release()
    gen = GpuLightRays(toy_tracer.ctx)
    try:
        rays = list(gen.light_rays(mod, mod.pack(li.params), li.samples, P, Ng))
    finally:
        gen.release()
    assert [r[0] for r in rays] == list(range(SAMPLES))
    numpy_vis = np.stack([shade.trace_rays(ctx, o, d, t, mask) for _, o, d, t in rays])
    assert np.array_equal(numpy_vis, gpu)
    pytest.importorskip("embreex")
    embree = shade.ShadowContext.from_bvh(ctx.bvh, ctx.object_ids, ctx.max_id,
                                          cpu_tracer="embree")
    try:
        got = np.stack([shade.trace_rays(embree, o, d, t, mask) for _, o, d, t in rays])
    finally:
        embree.release()

    def graze(bad):
        j, i = np.divmod(bad, len(P))
        o = np.stack([rays[jj][1][ii] for ii, jj in zip(i, j)])
        d = np.stack([rays[jj][2][ii] for ii, jj in zip(i, j)])
        t = np.array([rays[jj][3][ii] for ii, jj in zip(i, j)])
        return grazing(ctx.bvh.geometry, o, d, t)

    check_agreement(f"{name} light, Embree on the GPU's rays", got, gpu, graze,
                    min_agreement=0.999)


@pytest.mark.parametrize("name", ["POINT", "AREA_rect"])
def test_tracing_from_a_later_sample_gives_the_rest_of_the_trace(toy_tracer, toy, name):
    """Adaptive sampling traces the rest of an uncertain sample's light samples, not
    the prefix again: every tracer's rows from ``first_sample`` on are those of the
    whole trace, bit for bit (the same rays: sample ``j`` keeps its numbers)."""
    scene, ctx = toy
    lt = LIGHTS[name]
    P, Ng, _ = scene_points(scene, np.random.default_rng(5), 1500)
    li = lights.light_instance(lt, SAMPLES)
    mod = glsl.generate_light_glsl(li.program)
    rec = mod.pack(li.params)
    mask = shade.blocker_mask(ctx, scene, lt)
    index = np.arange(7, 7 + 3 * len(P), 3)  # a subset's bake indices
    start = 2

    def gpu(first: int) -> np.ndarray:
        vis = toy_tracer.light_visibility(mod, rec, SAMPLES - first, P, Ng,
                                          blocker_mask=mask, index=index,
                                          first_sample=first)
        try:
            return vis.read()
        finally:
            vis.release()

    whole, rest = gpu(0), gpu(start)
    assert 0.02 < (whole == 0).mean() < 0.98
    assert rest.shape == (SAMPLES - start, len(P))
    assert np.array_equal(rest, whole[start:])
    gen = GpuLightRays(toy_tracer.ctx)
    try:
        all_rays = list(gen.light_rays(mod, rec, SAMPLES, P, Ng, index=index))
        later = list(gen.light_rays(mod, rec, SAMPLES - start, P, Ng, index=index,
                                    first_sample=start))
    finally:
        gen.release()
    assert [r[0] for r in later] == list(range(start, SAMPLES))
    for (j, o, d, t), (j2, o2, d2, t2) in zip(all_rays[start:], later):
        assert j == j2 and np.array_equal(o, o2) and np.array_equal(d, d2) \
            and np.array_equal(t, t2)
    P64, Ng64 = P.astype(np.float64), Ng.astype(np.float64)
    cpu = shade.trace_light(ctx, li, P64, Ng64, mask, index)
    cpu_rest = shade.trace_light(ctx, li, P64, Ng64, mask, index, first_sample=start)
    assert np.array_equal(cpu_rest, cpu[:, start:])
    with pytest.raises(ValueError, match="first sample"):
        shade.trace_light(ctx, li, P64, Ng64, mask, index, first_sample=SAMPLES + 1)
