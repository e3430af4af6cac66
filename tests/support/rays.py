"""Shadow-ray test geometry and the agreement criterion shared by every tracer's tests.

Tracers (the numpy BVH, the GLSL tracer, Embree) must agree on almost every ray; where
they differ the ray must graze a decision boundary (an edge, or tmin/tmax) to within
rounding: :func:`grazing` checks that in float64, :func:`check_agreement` asserts it.
The criterion and its own tests are explained in ``tests/runtime/test_shadow_rays.py``.
"""

from __future__ import annotations

import math

import numpy as np

from lightspeed.compiler import scene as sc
from lightspeed.compiler.bake import bvh as bv

MIN_AGREEMENT = 0.9999
GRAZE = 1e-5


# --------------------------------------------------------------------------- geometry


def soup(rng: np.random.Generator, t: int, ids: int = 5) -> bv.ShadowGeometry:
    """Random triangles in [-1, 1]^3, edges ~0.2, random object ids."""
    v0 = rng.uniform(-1, 1, (t, 3)).astype(np.float32)
    e1 = (rng.normal(size=(t, 3)) * 0.2).astype(np.float32)
    e2 = (rng.normal(size=(t, 3)) * 0.2).astype(np.float32)
    return bv.ShadowGeometry(v0, e1, e2, rng.integers(0, ids, t).astype(np.int32), {})


def _mesh(name: str, pos: np.ndarray, tris: np.ndarray) -> sc.Mesh:
    t = len(tris)
    return sc.Mesh(name, pos.astype(np.float32), tris.astype(np.int32),
                   np.zeros((t, 3, 3), np.float32), np.zeros(t, np.int32))


def grid_mesh(n: int, half: float) -> sc.Mesh:
    """An n x n quad grid over [-half, half]^2 at z = 0."""
    xs = np.linspace(-half, half, n + 1)
    gx, gy = np.meshgrid(xs, xs, indexing="xy")
    pos = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="xy")
    a = (j * (n + 1) + i).ravel()
    quads = np.stack([a, a + 1, a + n + 2, a + n + 1], axis=1)
    return _mesh("Grid", pos, np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]]))


def box_mesh() -> sc.Mesh:
    """The unit cube [0, 1]^3, outward winding."""
    pos = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], float)
    faces = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2),
             (1, 3, 7, 5)]
    tris = [t for a, b, c, d in faces for t in ((a, b, c), (a, c, d))]
    return _mesh("Box", pos, np.array(tris))


def sphere_mesh(nu: int = 20, nv: int = 10) -> sc.Mesh:
    """A UV sphere of radius 1 at the origin."""
    th = np.linspace(0, math.pi, nv + 1)
    ph = np.linspace(0, 2 * math.pi, nu, endpoint=False)
    t, p = np.meshgrid(th, ph, indexing="ij")
    pos = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1).reshape(-1, 3)
    tris = []
    for a in range(nv):
        for b in range(nu):
            i0, i1 = a * nu + b, a * nu + (b + 1) % nu
            j0, j1 = i0 + nu, i1 + nu
            tris += [(i0, j0, j1), (i0, j1, i1)]
    tris = np.array(tris)
    v = pos[tris]
    keep = np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1) > 1e-9
    return _mesh("Sphere", pos, tris[keep])  # drop the poles' degenerate triangles


def matrix(loc, scale=(1.0, 1.0, 1.0), rot_z: float = 0.0) -> np.ndarray:
    c, s = math.cos(rot_z), math.sin(rot_z)
    m = np.eye(4)
    m[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.diag(scale)
    m[:3, 3] = loc
    return m


def toy_scene() -> sc.SceneSnapshot:
    """A ground plane, two boxes and two spheres (object ids with gaps)."""
    meshes = {"Grid": grid_mesh(12, 4.0), "Box": box_mesh(), "Sphere": sphere_mesh()}
    inst = [
        sc.Instance("Ground", "Ground", "Grid", 1),
        sc.Instance("Box1", "Box1", "Box", 3, matrix((-1.5, -1.0, 0.0), (1.0, 1.2, 1.5), 0.3)),
        sc.Instance("Box2", "Box2", "Box", 4, matrix((1.0, 0.5, 0.0), (0.8, 0.8, 0.8))),
        sc.Instance("Ball", "Ball", "Sphere", 6, matrix((0.2, -1.8, 0.7), (0.7,) * 3)),
        sc.Instance("Ball2", "Ball2", "Sphere", 7, matrix((1.4, 0.9, 1.3), (0.5,) * 3)),
    ]
    return sc.SceneSnapshot(meshes=meshes, instances=inst)


def scene_points(scene: sc.SceneSnapshot, rng: np.random.Generator, n: int):
    """Random shading points on the scene's triangles: P, Ng (float32), instance index."""
    ps, ns, idx = [], [], []
    counts = rng.multinomial(n, [0.4] + [0.15] * (len(scene.instances) - 1))
    for k, (inst, c) in enumerate(zip(scene.instances, counts)):
        mesh = scene.meshes[inst.mesh]
        m = inst.matrix_world
        v = (mesh.positions.astype(np.float64) @ m[:3, :3].T + m[:3, 3])[mesh.triangles]
        tri = rng.integers(0, len(v), c)
        a, b = rng.random(c), rng.random(c)
        flip = a + b > 1
        a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
        e1, e2 = v[tri, 1] - v[tri, 0], v[tri, 2] - v[tri, 0]
        ps.append(v[tri, 0] + a[:, None] * e1 + b[:, None] * e2)
        ng = np.cross(e1, e2)
        ns.append(ng / np.linalg.norm(ng, axis=1, keepdims=True))
        idx.append(np.full(c, k))
    return (np.concatenate(ps).astype(np.float32), np.concatenate(ns).astype(np.float32),
            np.concatenate(idx))


# --------------------------------------------------------------------------- grazing


def grazing(geom: bv.ShadowGeometry, o: np.ndarray, d: np.ndarray, tmax: np.ndarray,
            tmin: float = 0.0) -> np.ndarray:
    """Per ray, whether it passes within rounding distance of a decision boundary.

    For every triangle (float64): the ray's plane hit within ``GRAZE * scale`` of one of
    the triangle's edges (inside or out) with t in range, or a hit inside the triangle
    with t within ``GRAZE * scale`` of tmin or tmax; ``scale = max(1, |o|, t)``.
    """
    v0 = geom.v0.astype(np.float64)
    e1, e2 = geom.e1.astype(np.float64), geom.e2.astype(np.float64)
    corners = np.stack([v0, v0 + e1, v0 + e2], axis=1)
    out = np.zeros(len(o), bool)
    for r in range(len(o)):
        oo, dd = o[r].astype(np.float64), d[r].astype(np.float64)
        dd = dd / np.linalg.norm(dd)
        tm = float(tmax[r]) * np.linalg.norm(d[r].astype(np.float64))
        nrm = np.cross(e1, e2)
        den = nrm @ dd
        ok = np.abs(den) > 1e-12 * np.linalg.norm(nrm, axis=1)
        t = np.where(ok, np.sum(nrm * (v0 - oo), axis=1) / np.where(ok, den, 1.0), np.nan)
        x = oo + t[:, None] * dd
        scale = GRAZE * np.maximum(np.maximum(1.0, np.linalg.norm(oo)), np.abs(t))
        # Distance from x to each edge segment.
        dist = np.full(len(v0), np.inf)
        for a, b in ((0, 1), (1, 2), (2, 0)):
            pa, ab = corners[:, a], corners[:, b] - corners[:, a]
            s = np.clip(np.sum((x - pa) * ab, axis=1) / np.sum(ab * ab, axis=1), 0, 1)
            dist = np.minimum(dist, np.linalg.norm(x - (pa + s[:, None] * ab), axis=1))
        in_range = (t > tmin - scale) & (t < tm + scale)
        near_edge = ok & (dist <= scale) & in_range
        # Inside the triangle (barycentric) with t near tmin or tmax.
        m = np.stack([e1, e2, np.cross(e1, e2)], axis=2)
        bary = np.full((len(v0), 3), np.nan)
        solvable = np.abs(np.linalg.det(m)) > 1e-30  # degenerate triangles: no interior
        with np.errstate(all="ignore"):
            bary[solvable] = np.linalg.solve(m[solvable],
                                             (x - v0)[solvable][:, :, None])[:, :, 0]
        inside = ok & (bary[:, 0] >= 0) & (bary[:, 1] >= 0) & (bary[:, 0] + bary[:, 1] <= 1)
        near_t = inside & ((np.abs(t - tm) <= scale) | (np.abs(t - tmin) <= scale))
        out[r] = bool(np.any(near_edge | near_t))
    return out


def check_agreement(label: str, gpu: np.ndarray, ref: np.ndarray, graze_fn,
                    min_agreement: float = MIN_AGREEMENT) -> float:
    """Assert the agreement criterion (module doc): at least ``min_agreement`` of the rays
    agree and every other ray grazes (``graze_fn(indices)``); returns the agreement."""
    assert gpu.shape == ref.shape
    bad = np.nonzero((gpu != ref).reshape(-1))[0]
    agree = 1.0 - len(bad) / max(gpu.size, 1)
    print(f"{label}: {gpu.size} rays, agreement {agree:.6%} ({len(bad)} differ)")
    assert agree >= min_agreement, f"{label}: {len(bad)} of {gpu.size} rays differ"
    if len(bad):
        g = graze_fn(bad)
        assert g.all(), f"{label}: rays {bad[~g][:10]} differ without grazing an edge"
    return agree
