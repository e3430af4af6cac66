"""Shadow BVH: built over the shadow casters, and the tracer equals brute force."""

from __future__ import annotations

import numpy as np

from lightspeed.compiler.bake.bvh import ShadowGeometry, _intersect, build_bvh, occluded


def _random_geometry(rng, n=500) -> ShadowGeometry:
    v0 = rng.uniform(-5, 5, (n, 3)).astype(np.float32)
    e1 = rng.normal(0, 0.6, (n, 3)).astype(np.float32)
    e2 = rng.normal(0, 0.6, (n, 3)).astype(np.float32)
    ids = rng.integers(1, 6, n).astype(np.int32)
    return ShadowGeometry(v0, e1, e2, ids, {i: f"obj{i}" for i in range(1, 6)})


def _brute(geom, o, d, tmax, mask=None):
    out = np.zeros(len(o), bool)
    for k in range(len(o)):
        h = _intersect(np.repeat(o[k:k + 1], geom.triangle_count, 0),
                       np.repeat(d[k:k + 1], geom.triangle_count, 0), geom.v0, geom.e1,
                       geom.e2, 0.0, np.full(geom.triangle_count, tmax[k]))
        if mask is not None:
            h &= mask[geom.object_id]
        out[k] = h.any()
    return out


def test_bvh_tracer_equals_brute_force() -> None:
    rng = np.random.default_rng(5)
    geom = _random_geometry(rng)
    bvh = build_bvh(geom)
    # Every triangle sits in exactly one leaf, and leaves bound their triangles.
    leaves = np.nonzero(bvh.left < 0)[0]
    assert bvh.count[leaves].sum() == geom.triangle_count
    g = bvh.geometry
    for leaf in leaves:
        tri = np.arange(bvh.right[leaf], bvh.right[leaf] + bvh.count[leaf])
        pts = np.concatenate([g.v0[tri], g.v0[tri] + g.e1[tri], g.v0[tri] + g.e2[tri]])
        assert np.all(pts >= bvh.bmin[leaf] - 1e-5) and np.all(pts <= bvh.bmax[leaf] + 1e-5)
    o = rng.uniform(-6, 6, (400, 3)).astype(np.float32)
    d = rng.normal(size=(400, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    tmax = rng.uniform(0.5, 12, 400).astype(np.float32)
    got = occluded(bvh, o, d, tmax)
    assert got.any() and not got.all()
    np.testing.assert_array_equal(got, _brute(geom, o, d, tmax))
    mask = np.zeros(6, bool)
    mask[[2, 4]] = True
    np.testing.assert_array_equal(occluded(bvh, o, d, tmax, blocker_mask=mask),
                                  _brute(geom, o, d, tmax, mask))


def test_axis_aligned_rays_and_empty_geometry() -> None:
    quad = ShadowGeometry(np.array([[-1, -1, 0], [-1, -1, 0]], np.float32),
                          np.array([[2, 0, 0], [2, 2, 0]], np.float32),
                          np.array([[2, 2, 0], [0, 2, 0]], np.float32),
                          np.array([1, 1], np.int32), {1: "q"})
    bvh = build_bvh(quad)
    o = np.array([[0, 0, 1], [0, 0, 1], [3, 0, 1], [0.5, 0.5, -1]], np.float32)
    d = np.array([[0, 0, -1], [0, 0, -1], [0, 0, -1], [0, 0, 1]], np.float32)
    got = occluded(bvh, o, d, np.array([2.0, 0.5, 2.0, 2.0], np.float32))
    assert got.tolist() == [True, False, False, True]
    empty = build_bvh(ShadowGeometry(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32),
                                     np.zeros((0, 3), np.float32), np.zeros(0, np.int32), {}))
    assert not occluded(empty, o, d, np.ones(4, np.float32)).any()
