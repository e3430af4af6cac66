"""The hider: filter weights sum to one, transparency composites, dicing interpolates."""

from __future__ import annotations

import numpy as np
import pytest

from lightspeed.compiler.bake.geometry import geometry_inputs
from lightspeed.compiler.bake.hider import HiderOptions, run_hider
from lightspeed.compiler.bake.ifb import build_ifb, resolve
from lightspeed.compiler.scene import Camera, Instance, Mesh, RenderSettings, SceneSnapshot

POS = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], np.float32)
TRIS = np.array([[0, 1, 2], [0, 2, 3]], np.int32)


def _scene(filter_type="BLACKMAN_HARRIS") -> SceneSnapshot:
    normals = np.tile(np.array([0, 0, 1], np.float32), (2, 3, 1))
    quad = Mesh("q", POS, TRIS, normals, np.zeros(2, np.int32))
    cam = Camera(matrix_world=np.array([[1, 0, 0, 0.3], [0, 1, 0, 0.1], [0, 0, 1, 4],
                                        [0, 0, 0, 1.0]]))
    back = np.eye(4)
    back[:3, :3] *= 4
    back[2, 3] = -1
    return SceneSnapshot(render=RenderSettings(resolution_x=40, resolution_y=30,
                                               filter_type=filter_type),
                         camera=cam, meshes={"q": quad},
                         instances=[Instance("Front", "Front", "q", 1),
                                    Instance("Back", "Back", "q", 2, matrix_world=back)])


def _pixel_sums(v) -> np.ndarray:
    w = v.entry_weight if v.entry_weight.ndim == 1 else v.entry_weight[:, 0]
    bg = v.background_weight if v.background_weight.ndim == 1 else v.background_weight[:, 0]
    return np.bincount(v.entry_pixel, weights=w, minlength=v.width * v.height) + bg


@pytest.mark.parametrize("filter_type", ["BOX", "GAUSSIAN", "BLACKMAN_HARRIS"])
def test_weights_of_every_pixel_sum_to_one(gl_ctx, filter_type) -> None:
    v = run_hider(gl_ctx, _scene(filter_type), HiderOptions(spp=9))
    np.testing.assert_allclose(_pixel_sums(v), 1.0, atol=1e-9)
    assert v.stats["layers"] == 1  # opaque scene: no peeling


def test_half_transparent_front_shows_the_back_by_half(gl_ctx) -> None:
    scene = _scene("BOX")
    front = scene.instances[0]
    opacity = lambda inst, tri, bary: np.where(inst == 0, 0.5, 1.0)  # noqa: E731
    v = run_hider(gl_ctx, scene, HiderOptions(spp=4), opacity=opacity)
    assert v.stats["layers"] == 2
    ifb = build_ifb(v.width, v.height, v.entry_pixel, v.entry_sample, v.entry_weight,
                    v.background_weight, len(v.sample_triangle))
    is_front = (np.asarray(v.instances)[v.sample_instance] == front.name).astype(float)
    # Shaded colours carry their closure weights, so the front layer weighs 1 and the
    # back layer the front's transmittance, 0.5 (well inside the front quad).
    img = resolve(ifb, np.repeat(is_front[ifb.order][:, None], 3, 1), np.zeros(3))
    assert img[15, 20, 0] == pytest.approx(1.0, abs=1e-6)  # IFB weights are float32
    img = resolve(ifb, np.repeat(1.0 - is_front[ifb.order][:, None], 3, 1), np.zeros(3))
    assert img[15, 20, 0] == pytest.approx(0.5, abs=1e-6)
    rgb = lambda inst, tri, bary: np.where((inst == 0)[:, None], [0.2, 0.5, 1.0], 1.0)  # noqa
    v = run_hider(gl_ctx, scene, HiderOptions(spp=4), opacity=rgb)
    assert v.colored and v.entry_weight.shape[1] == 3


def test_diced_samples_interpolate_linear_fields_exactly(gl_ctx) -> None:
    scene = _scene("BOX")
    images = []
    for rate in (0.0, 1.0, 3.0):
        v = run_hider(gl_ctx, scene, HiderOptions(spp=4, shading_rate=rate))
        g = geometry_inputs(scene, v.instances, v.sample_instance, v.sample_triangle,
                            v.sample_bary, {"P", "N"})
        ifb = build_ifb(v.width, v.height, v.entry_pixel, v.entry_sample, v.entry_weight,
                        v.background_weight, len(v.sample_triangle))
        images.append(resolve(ifb, g["P"].astype(np.float64)[ifb.order], np.zeros(3)))
        assert np.allclose(g["N"], [0, 0, 1])
        if rate:
            assert v.stats["shading_samples"] < v.stats["hits"]
    # Position is linear over each triangle, so diced and exact images agree.
    np.testing.assert_allclose(images[1], images[0], atol=1e-5)
    np.testing.assert_allclose(images[2], images[0], atol=1e-5)
