"""The hider's camera: view plane rules, projection matrix and rays agree."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lightspeed.compiler.bake.camera import (aperture_radius, camera_rays, projection_matrix,
                                             sample_aperture, view_plane)
from lightspeed.compiler.scene import Camera, DepthOfField, RenderSettings


def _look(eye, target) -> np.ndarray:
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    back = eye - target
    back /= np.linalg.norm(back)
    right = np.cross([0, 0, 1.0], back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, up, back, eye
    return m


def test_view_plane_fit_and_shift() -> None:
    r = RenderSettings(resolution_x=320, resolution_y=180)
    vp = view_plane(Camera(lens=50, sensor_width=36, shift_x=0.1), r)
    assert vp.width == pytest.approx(0.72) and vp.height == pytest.approx(0.72 * 180 / 320)
    assert vp.left == pytest.approx(-0.36 + 0.072)
    tall = RenderSettings(resolution_x=100, resolution_y=200)
    vp = view_plane(Camera(lens=36, sensor_width=36), tall)  # AUTO: fit the height
    assert vp.height == pytest.approx(1.0) and vp.width == pytest.approx(0.5)
    vp = view_plane(Camera(type="ORTHO", ortho_scale=4.0, sensor_fit="VERTICAL"), r)
    assert vp.height == pytest.approx(4.0)
    r.resolution_percentage = 50
    assert (r.width, r.height) == (160, 90)


@pytest.mark.parametrize("ctype", ["PERSP", "ORTHO"])
@pytest.mark.parametrize("dof", [False, True])
def test_projection_matrix_maps_rays_back_to_their_raster_points(ctype, dof) -> None:
    rng = np.random.default_rng(3)
    r = RenderSettings(resolution_x=64, resolution_y=48)
    cam = Camera(type=ctype, lens=35, shift_x=0.05, shift_y=-0.1, ortho_scale=5.0,
                 matrix_world=_look([4, -5, 3], [0, 0, 0.5]),
                 dof=DepthOfField(use=dof, focus_distance=6.0, fstop=0.5, blades=6,
                                  rotation=0.3))
    n = 50
    px, py = rng.random(n) * 64, rng.random(n) * 48
    lu, lv = rng.random(), rng.random()
    o, d = camera_rays(cam, r, px, py, (np.full(n, lu), np.full(n, lv)))
    lens = tuple(sample_aperture(cam, np.array(lu), np.array(lv)))
    proj = projection_matrix(cam, r, lens=lens)
    view = np.linalg.inv(cam.matrix_world)
    for t in (2.0, 7.5):
        p = o + d * t
        pc = p @ view[:3, :3].T + view[:3, 3]
        clip = np.c_[pc, np.ones(n)] @ proj.T
        ndc = clip[:, :2] / clip[:, 3:4]
        rx = (ndc[:, 0] + 1) * 0.5 * 64
        ry = (1 - ndc[:, 1]) * 0.5 * 48
        np.testing.assert_allclose(rx, px, atol=1e-6)
        np.testing.assert_allclose(ry, py, atol=1e-6)


def test_jitter_moves_the_image_by_subpixels() -> None:
    r = RenderSettings(resolution_x=10, resolution_y=10)
    cam = Camera()
    p = np.array([0.2, -0.1, -3.0, 1.0])
    a = projection_matrix(cam, r) @ p
    b = projection_matrix(cam, r, jitter=(0.25, 0.5)) @ p
    dx = (b[0] / b[3] - a[0] / a[3]) * 0.5 * 10
    dy = -(b[1] / b[3] - a[1] / a[3]) * 0.5 * 10
    assert dx == pytest.approx(-0.25) and dy == pytest.approx(-0.5)


def test_aperture_radius_and_polygon_shape() -> None:
    cam = Camera(lens=50, dof=DepthOfField(use=True, fstop=2.0, blades=5, rotation=0.2))
    assert aperture_radius(cam) == pytest.approx(0.0125)
    rng = np.random.default_rng(0)
    pts = sample_aperture(cam, rng.random(20000), rng.random(20000)) / 0.0125
    rad = np.hypot(pts[:, 0], pts[:, 1])
    assert rad.max() <= 1 + 1e-9
    # A pentagon's inscribed radius is cos(pi/5); uniform area density fills it.
    assert (rad < math.cos(math.pi / 5)).mean() == pytest.approx(
        math.cos(math.pi / 5) ** 2 * math.pi / (2.5 * math.sin(2 * math.pi / 5)), abs=0.02)
    disk = Camera(dof=DepthOfField(use=True, fstop=1.0))
    pts = sample_aperture(disk, rng.random(20000), rng.random(20000))
    assert np.hypot(pts[:, 0], pts[:, 1]).max() <= aperture_radius(disk) + 1e-12
    assert sample_aperture(Camera(), np.zeros(3), np.zeros(3)).shape == (3, 2)


def test_pixel_filters_support_and_shape() -> None:
    from lightspeed.compiler.bake.filters import pixel_filter

    bh = pixel_filter("BLACKMAN_HARRIS", 1.5)
    assert bh.radius == pytest.approx(1.5)
    assert float(bh.weight_1d(np.array(0.0))) == pytest.approx(1.0, abs=1e-4)
    assert float(bh.weight_1d(np.array(1.5))) == pytest.approx(6e-5, abs=1e-4)
    assert float(bh.weight_1d(np.array(1.6))) == 0.0
    box = pixel_filter("BOX", 1.0)
    assert box.weight(np.array([0.49, 0.51]), np.array([0.0, 0.0])).tolist() == [1.0, 0.0]
    g = pixel_filter("GAUSSIAN", 1.5)
    assert g.radius == pytest.approx(2.25)
    with pytest.raises(ValueError, match="unknown pixel filter"):
        pixel_filter("MITCHELL", 1.0)
