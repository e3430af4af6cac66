"""Content-adaptive dicing in the hider (issue #14, ``compiler.bake.detail``).

On a synthetic quad with a value field given directly (no materials): a sharp step is
refined and reproduced as rate 0 reproduces it, a flat or linear field is not refined,
agreeing hits are coalesced into their micro-triangle's corners, narrow glossy lobes
are refined and wide ones are not, weights still sum to coverage, and the result is
deterministic.
"""

from __future__ import annotations

import numpy as np
import pytest

from lightspeed.compiler.bake.detail import PointValues
from lightspeed.compiler.bake.geometry import geometry_inputs
from lightspeed.compiler.bake.hider import HiderOptions, run_hider
from lightspeed.compiler.bake.ifb import build_ifb, resolve
from lightspeed.compiler.scene import Camera, Instance, Mesh, RenderSettings, SceneSnapshot

POS = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], np.float32)
TRIS = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
EDGE_X = 0.137  # where the step field jumps (off every grid line)


def _scene() -> SceneSnapshot:
    normals = np.tile(np.array([0, 0, 1], np.float32), (2, 3, 1))
    quad = Mesh("q", POS, TRIS, normals, np.zeros(2, np.int32))
    cam = Camera(matrix_world=np.array([[1, 0, 0, 0.1], [0, 1, 0, 0.05], [0, 0, 1, 3.2],
                                        [0, 0, 0, 1.0]]))
    return SceneSnapshot(render=RenderSettings(resolution_x=64, resolution_y=36,
                                               filter_type="BOX"),
                         camera=cam, meshes={"q": quad},
                         instances=[Instance("Quad", "Quad", "q", 1)])


def _field(kind: str):
    """A ValuesFn over world position: 'step' (0 | 1 at EDGE_X), 'linear', 'flat'."""
    scene = _scene()

    def values(inst, tri, bary, alpha: float = np.inf, curved: bool = False) -> PointValues:
        p = geometry_inputs(scene, ("Quad",), inst, tri, bary, {"P"})["P"].astype(float)
        if kind == "step":
            v = (p[:, 0] > EDGE_X).astype(float)
        elif kind == "linear":
            v = 0.3 + 0.1 * p[:, 0]
        else:
            v = np.full(len(p), 0.5)
        # Reflection directions that turn with x (a curved mirror seen head-on).
        refl = np.stack([np.sin(p[:, 0]), np.zeros(len(p)), np.cos(p[:, 0])], axis=1)
        return PointValues(signature=v[:, None], group=np.zeros(len(p), np.int64),
                           alpha=np.full(len(p), alpha), reflect=refl)
    return scene, values


def _image(v, field_fn, field: str = "signature") -> np.ndarray:
    """The field (a :class:`PointValues` member) resolved through the IFB at the
    hider's shading samples."""
    ifb = build_ifb(v.width, v.height, v.entry_pixel, v.entry_sample, v.entry_weight,
                    v.background_weight, len(v.sample_triangle))
    val = getattr(field_fn(v.sample_instance.astype(np.int64),
                           v.sample_triangle.astype(np.int64), v.sample_bary), field)[:, 0]
    return resolve(ifb, np.repeat(val[ifb.order][:, None], 3, 1), np.zeros(3))[..., 0]


def _sums(v) -> np.ndarray:
    return np.bincount(v.entry_pixel, weights=v.entry_weight,
                       minlength=v.width * v.height) + v.background_weight


def _run(gl_ctx, scene, values, rate=4.0, tol=0.02):
    """The hider with detail on (rate 4: micro-polygons of a few pixels)."""
    return run_hider(gl_ctx, scene, HiderOptions(spp=9, shading_rate=rate,
                                                 detail_tolerance=tol),
                     detail=values, detail_groups=["M"])


def test_a_step_is_refined_to_the_rate_0_image(gl_ctx) -> None:
    scene, values = _field("step")
    exact = _image(_run(gl_ctx, scene, values, rate=0.0), values)
    fixed = _image(_run(gl_ctx, scene, values, tol=0.0), values)
    v = _run(gl_ctx, scene, values)
    refined = _image(v, values)
    # A fixed rate blurs the step over a micro-polygon (measured: max 0.54); each
    # refined hit takes a corner on its own side of it, as rate 0 shades it.
    assert np.abs(fixed - exact).max() > 0.3
    np.testing.assert_allclose(refined, exact, atol=1e-6)
    st = v.stats["detail"]
    assert 0 < st["materials"]["M"]["refined_static"] < 0.2  # only along the edge
    # Coalescing: a step's hits agree with a corner, so no hit needs its own sample.
    assert st["hits_refined"] > 0 and st["hits_finer"] == 0
    assert v.stats["shading_samples"] <= _run(gl_ctx, scene, values, tol=0.0) \
        .stats["shading_samples"] + 4  # a few centres at most


@pytest.mark.parametrize("kind", ["flat", "linear"])
def test_flat_and_linear_fields_stay_at_the_floor_rate(gl_ctx, kind: str) -> None:
    scene, values = _field(kind)
    v = _run(gl_ctx, scene, values)
    fixed = _run(gl_ctx, scene, values, tol=0.0)
    assert v.stats["detail"]["hits_refined"] == 0
    assert v.stats["shading_samples"] == fixed.stats["shading_samples"]
    np.testing.assert_array_equal(v.entry_sample, fixed.entry_sample)


def test_weights_sum_to_coverage_and_runs_repeat(gl_ctx) -> None:
    scene, values = _field("step")
    a, b = _run(gl_ctx, scene, values), _run(gl_ctx, scene, values)
    np.testing.assert_allclose(_sums(a), 1.0, atol=1e-9)
    for x, y in ((a.entry_pixel, b.entry_pixel), (a.entry_sample, b.entry_sample),
                 (a.entry_weight, b.entry_weight), (a.sample_bary, b.sample_bary)):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("alpha, refined", [(1e-4, True), (0.5, False)])
def test_narrow_glossy_lobes_are_refined(gl_ctx, alpha: float, refined: bool) -> None:
    scene, flat = _field("flat")

    def values(inst, tri, bary):
        return flat(inst, tri, bary, alpha=alpha)
    v = _run(gl_ctx, scene, values)
    share = v.stats["detail"]["materials"]["M"]["refined_glossy"]
    assert (share > 0.9) if refined else (share == 0.0)
    # Refined glossy micro-triangles are diced 4 times finer (16 times the vertices),
    # which is still fewer samples than hits.
    fixed = _run(gl_ctx, scene, values, tol=0.0).stats["shading_samples"]
    if refined:
        assert 8 * fixed < v.stats["shading_samples"] < v.stats["hits"]
    else:
        assert v.stats["shading_samples"] == fixed
    np.testing.assert_allclose(_sums(v), 1.0, atol=1e-9)


def _light_field(kind: str):
    """Flat static values under a light whose shade on the quad is a shadow edge at
    EDGE_X ('shadow': 0.8 lit, 0 beyond), a linear falloff ('falloff') or too dim to
    show ('dim': a shadow edge of 5e-4 linear, 1.6 8-bit levels)."""
    scene = _scene()

    def values(inst, tri, bary) -> PointValues:
        p = geometry_inputs(scene, ("Quad",), inst, tri, bary, {"P"})["P"].astype(float)
        n = len(p)
        lit = p[:, 0] <= EDGE_X if kind != "falloff" else np.ones(n, bool)
        shade = {"shadow": 0.8, "dim": 5e-4}.get(kind, 0.0) * lit if kind != "falloff" \
            else 0.5 + 0.2 * p[:, 0]
        refl = np.tile([0.0, 0.0, 1.0], (n, 1))
        return PointValues(signature=np.full((n, 1), 0.5), group=np.zeros(n, np.int64),
                           alpha=np.full(n, np.inf), reflect=refl,
                           light=np.asarray(shade, float)[:, None], lit=lit[:, None])
    return scene, values


def test_a_shadow_edge_of_the_bakes_light_is_refined(gl_ctx) -> None:
    """The light criterion: a hard shadow edge across flat static values is diced
    finer along the edge (each hit its nearest finer micro-vertex), so the shadow, which
    the runtime computes per shading sample, is close to rate 0's there."""
    scene, values = _light_field("shadow")
    exact = _image(_run(gl_ctx, scene, values, rate=0.0), values, "light")
    fixed = _image(_run(gl_ctx, scene, values, tol=0.0), values, "light")
    v = _run(gl_ctx, scene, values)
    refined = _image(v, values, "light")
    st = v.stats["detail"]
    assert 0 < st["materials"]["M"]["refined_light"] < 0.2  # along the edge only
    assert st["refined"]["static"] == 0
    # Measured (rate 4): summed error against rate 0 38.5 fixed, 2.25 refined at split 4
    # (13.8 at split 2).
    err_fixed, err_refined = (np.abs(x - exact).sum() for x in (fixed, refined))
    assert err_refined < 0.15 * err_fixed


@pytest.mark.parametrize("kind", ["falloff", "dim"])
def test_smooth_or_dim_light_stays_at_the_floor_rate(gl_ctx, kind: str) -> None:
    scene, values = _light_field(kind)
    v = _run(gl_ctx, scene, values)
    fixed = _run(gl_ctx, scene, values, tol=0.0)
    assert v.stats["detail"]["hits_refined"] == 0
    np.testing.assert_array_equal(v.entry_sample, fixed.entry_sample)
