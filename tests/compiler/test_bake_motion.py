"""Transform interpolation over the shutter keeps rigid motion rigid."""

from __future__ import annotations

import math

import numpy as np

from lightspeed.compiler.bake.motion import decompose, interpolate


def _rot_z(a: float) -> np.ndarray:
    m = np.eye(4)
    m[:2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
    return m


def test_rotation_is_slerped_not_blended() -> None:
    times = np.array([-0.5, 0.5])
    mats = np.stack([_rot_z(0.0), _rot_z(math.pi / 2)])
    mid = interpolate(times, mats, 0.0)
    np.testing.assert_allclose(mid, _rot_z(math.pi / 4), atol=1e-12)
    assert abs(np.linalg.det(mid[:3, :3]) - 1.0) < 1e-12


def test_translation_scale_and_clamping() -> None:
    a = np.diag([1.0, 1.0, 1.0, 1.0])
    b = np.diag([3.0, 3.0, 3.0, 1.0])
    b[:3, 3] = [2, 0, 0]
    times = np.array([0.0, 1.0])
    m = interpolate(times, np.stack([a, b]), 0.5)
    np.testing.assert_allclose(np.diag(m)[:3], [2, 2, 2])
    np.testing.assert_allclose(m[:3, 3], [1, 0, 0])
    np.testing.assert_allclose(interpolate(times, np.stack([a, b]), 7.0), b)


def test_decompose_round_trips_with_mirror() -> None:
    m = _rot_z(0.7) @ np.diag([1.0, -2.0, 0.5, 1.0])
    m[:3, 3] = [1, 2, 3]
    t, q, s = decompose(m)
    from lightspeed.compiler.bake.motion import _matrix_from_quat

    np.testing.assert_allclose(_matrix_from_quat(q) @ s, m[:3, :3], atol=1e-12)
    np.testing.assert_allclose(t, [1, 2, 3])
