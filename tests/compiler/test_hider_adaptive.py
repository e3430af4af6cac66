"""Adaptive antialiasing in the hider (issue #14, ``HiderOptions.adaptive_spp``).

A pixel whose first ``spp`` subpixel samples (over its filter footprint) disagree takes
``adaptive_spp`` in all: where two surfaces meet, where a surface meets the background,
and where the dicing refined a hit for a texture edge or a narrow highlight.  Flat
interiors keep exactly what the fixed count gives; weights still sum to coverage; the
added samples bring edge pixels closer to their exact coverage; runs repeat.
"""

from __future__ import annotations

import numpy as np
import pytest

from lightspeed.compiler.bake.hider import HiderOptions, run_hider
from lightspeed.compiler.scene import Camera, Instance, Mesh, RenderSettings, SceneSnapshot
from tests.compiler.test_hider import POS, TRIS
from tests.compiler.test_hider import _pixel_sums as _sums
from tests.compiler.test_hider_detail import _field, _image


def _scene(filter_type: str = "BLACKMAN_HARRIS", back: bool = True,
           turn: float = 0.3) -> SceneSnapshot:
    """A quad turned by ``turn`` radians (edges across pixel rows and columns) in front
    of a bigger one (``back``), 40x30 pixels."""
    normals = np.tile(np.array([0, 0, 1], np.float32), (2, 3, 1))
    quad = Mesh("q", POS, TRIS, normals, np.zeros(2, np.int32))
    cam = Camera(matrix_world=np.array([[1, 0, 0, 0.3], [0, 1, 0, 0.1], [0, 0, 1, 4],
                                        [0, 0, 0, 1.0]]))
    c, s = np.cos(turn), np.sin(turn)
    front = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    big = np.eye(4)
    big[:3, :3] *= 4
    big[2, 3] = -1
    inst = [Instance("Front", "Front", "q", 1, matrix_world=front)]
    if back:
        inst.append(Instance("Back", "Back", "q", 2, matrix_world=big))
    return SceneSnapshot(render=RenderSettings(resolution_x=40, resolution_y=30,
                                               filter_type=filter_type),
                         camera=cam, meshes={"q": quad}, instances=inst)


def _coverage(v, name: str) -> np.ndarray:
    """Per pixel, the weight of instance ``name``'s samples, (H, W)."""
    mine = np.asarray(v.instances)[v.sample_instance[v.entry_sample]] == name
    return np.bincount(v.entry_pixel[mine], weights=v.entry_weight[mine],
                       minlength=v.width * v.height).reshape(v.height, v.width)


@pytest.mark.parametrize("filter_type", ["BOX", "BLACKMAN_HARRIS"])
def test_weights_sum_to_one_and_only_edge_pixels_take_more(gl_ctx, filter_type) -> None:
    scene = _scene(filter_type)
    plain = run_hider(gl_ctx, scene, HiderOptions(spp=16, shading_rate=1.0))
    v = run_hider(gl_ctx, scene, HiderOptions(spp=16, shading_rate=1.0, adaptive_spp=64))
    np.testing.assert_allclose(_sums(v), 1.0, atol=1e-9)
    st = v.stats["adaptive"]
    cov = _coverage(plain, "Front")
    edge = (cov > 1e-9) & (cov < 1 - 1e-9)
    # Every pixel the front quad's silhouette crosses is flagged (it mixes two
    # instances), and few others: the back quad reaches past the image, so no pixel
    # sees the background.
    assert st["spp"] == 64 and st["detail"] == 0
    assert edge.sum() <= st["pixels"] <= 3 * edge.sum() + 8
    assert v.stats["subpixel_samples"] == 16 * 1200 + 48 * st["pixels"]
    # A pixel far from the silhouette keeps its 16 samples' entries exactly.
    far = np.zeros_like(edge)
    far[13:17, 18:22] = True
    assert not (edge & far).any()
    for run in (plain, v):
        assert run.stats["layers"] == 1
    sel = lambda r: np.isin(r.entry_pixel, np.flatnonzero(far.reshape(-1)))  # noqa: E731
    np.testing.assert_array_equal(plain.entry_weight[sel(plain)], v.entry_weight[sel(v)])


def test_added_samples_bring_edge_pixels_closer_to_their_coverage(gl_ctx) -> None:
    scene = _scene("BOX", back=False)
    exact = _coverage(run_hider(gl_ctx, scene, HiderOptions(spp=1024)), "Front")
    edge = (exact > 0.02) & (exact < 0.98)
    errs = {}
    for opts in (HiderOptions(spp=16), HiderOptions(spp=16, adaptive_spp=64),
                 HiderOptions(spp=64)):
        v = run_hider(gl_ctx, scene, opts)
        errs[opts.adaptive_spp or opts.spp, opts.spp] = float(
            np.abs(_coverage(v, "Front") - exact)[edge].mean())
        # The quad against the background: the silhouette is a hit/miss mix.
        if opts.adaptive_spp:
            assert v.stats["adaptive"]["edges"] == v.stats["adaptive"]["pixels"]
            np.testing.assert_allclose(_sums(v), 1.0, atol=1e-9)
    # Measured: 16 spp 0.0181, adaptive to 64 0.0090, 64 everywhere 0.0087.
    assert errs[64, 16] < 0.6 * errs[16, 16]
    assert errs[64, 16] < 1.25 * errs[64, 64]


def test_texture_edges_refined_by_the_dicing_take_more_samples(gl_ctx) -> None:
    scene, values = _field("step")

    def run(adaptive: int):
        return run_hider(gl_ctx, scene, HiderOptions(spp=9, shading_rate=4.0,
                                                     detail_tolerance=0.02,
                                                     adaptive_spp=adaptive),
                         detail=values, detail_groups=["M"])

    exact = _image(run_hider(gl_ctx, scene, HiderOptions(spp=1024), detail=values,
                             detail_groups=["M"]), values)
    plain, v = run(0), run(81)
    st = v.stats["adaptive"]
    assert st["detail"] > 0
    np.testing.assert_allclose(_sums(v), 1.0, atol=1e-9)
    col = (exact > 0.01) & (exact < 0.99)  # the pixels the step crosses
    e_plain = np.abs(_image(plain, values) - exact)[col].mean()
    e_adapt = np.abs(_image(v, values) - exact)[col].mean()
    assert e_adapt < 0.3 * e_plain  # measured: 0.036 -> 0.0043
    # The step is a vertical line: the micro-triangles it crosses (4 pixels wide at
    # rate 4) and a pixel either side (the filter's reach) take more, no other column.
    assert st["detail"] <= 8 * v.height


def test_a_scene_without_edges_takes_nothing_more_and_runs_repeat(gl_ctx) -> None:
    wall = _scene("BLACKMAN_HARRIS", back=False, turn=0.0)
    wall.instances[0].matrix_world[:3, :3] *= 8  # the quad fills the view
    plain = run_hider(gl_ctx, wall, HiderOptions(spp=16, shading_rate=1.0))
    v = run_hider(gl_ctx, wall, HiderOptions(spp=16, shading_rate=1.0, adaptive_spp=64))
    assert v.stats["adaptive"]["pixels"] == 0
    assert v.stats["subpixel_samples"] == plain.stats["subpixel_samples"]
    for a, b in ((plain.entry_pixel, v.entry_pixel), (plain.entry_sample, v.entry_sample),
                 (plain.entry_weight, v.entry_weight)):
        np.testing.assert_array_equal(a, b)
    scene = _scene()
    a, b = (run_hider(gl_ctx, scene, HiderOptions(spp=16, shading_rate=1.0,
                                                  adaptive_spp=64)) for _ in range(2))
    for x, y in ((a.entry_pixel, b.entry_pixel), (a.entry_sample, b.entry_sample),
                 (a.entry_weight, b.entry_weight)):
        np.testing.assert_array_equal(x, y)


def test_adaptive_spp_at_most_spp_is_off(gl_ctx) -> None:
    scene = _scene()
    plain = run_hider(gl_ctx, scene, HiderOptions(spp=16))
    v = run_hider(gl_ctx, scene, HiderOptions(spp=16, adaptive_spp=16))
    assert "adaptive" not in v.stats
    np.testing.assert_array_equal(plain.entry_weight, v.entry_weight)
