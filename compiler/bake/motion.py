"""Object transforms over the shutter, interpolated as Cycles does.

Cycles decomposes each motion step's matrix into translation, rotation (a quaternion)
and scale/shear, and interpolates those piecewise-linearly between steps (rotation by
spherical interpolation), rather than blending matrices, so a spinning object keeps
its size through the shutter.
"""

from __future__ import annotations

import numpy as np


def _quat_from_matrix(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix."""
    t = np.trace(r)
    if t > 0:
        s = np.sqrt(t + 1.0) * 2
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    q = np.asarray(q)
    return q / np.linalg.norm(q)


def _matrix_from_quat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def decompose(m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split a 4x4 affine matrix into translation, rotation quaternion and stretch (3x3).

    ``m[:3, :3] = R @ S`` by polar decomposition; a mirror is kept in ``S``.
    """
    a = np.asarray(m[:3, :3], dtype=np.float64)
    u, s, vt = np.linalg.svd(a)
    r = u @ vt
    if np.linalg.det(r) < 0:
        u[:, -1] *= -1
        s = s.copy()
        s[-1] *= -1
        r = u @ vt
    stretch = vt.T @ np.diag(s) @ vt
    return np.asarray(m[:3, 3], dtype=np.float64).copy(), _quat_from_matrix(r), stretch


def _slerp(q0: np.ndarray, q1: np.ndarray, t: float) -> np.ndarray:
    d = float(np.dot(q0, q1))
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + t * (q1 - q0)
        return q / np.linalg.norm(q)
    th = np.arccos(d)
    return (np.sin((1 - t) * th) * q0 + np.sin(t * th) * q1) / np.sin(th)


def interpolate(times: np.ndarray, matrices: np.ndarray, t: float) -> np.ndarray:
    """The transform at time ``t`` (frames, same origin as ``times``), clamped to the ends."""
    times = np.asarray(times, dtype=np.float64)
    if len(times) == 1 or t <= times[0]:
        return np.asarray(matrices[0], dtype=np.float64)
    if t >= times[-1]:
        return np.asarray(matrices[-1], dtype=np.float64)
    k = int(np.searchsorted(times, t, side="right") - 1)
    f = (t - times[k]) / (times[k + 1] - times[k])
    t0, q0, s0 = decompose(matrices[k])
    t1, q1, s1 = decompose(matrices[k + 1])
    out = np.eye(4)
    out[:3, :3] = _matrix_from_quat(_slerp(q0, q1, f)) @ ((1 - f) * s0 + f * s1)
    out[:3, 3] = (1 - f) * t0 + f * t1
    return out
