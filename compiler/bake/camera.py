"""The camera model of the hider, matching Blender/Cycles.

Raster space: ``x`` to the right and ``y`` down, in pixels, with pixel ``(i, j)`` covering
``[i, i+1) x [j, j+1)`` (row 0 at the top of the image).  The view plane follows Cycles'
rules: the sensor applies to the *fit* dimension (for AUTO the larger of width and
height), and shift is measured in units of that dimension.  Depth of field is a thin
lens with Blender's aperture (radius ``lens / (2 f-stop)`` in metres for perspective,
``1 / (2 f-stop)`` for orthographic), polygonal when the aperture has blades, and the
focal plane perpendicular to the camera axis at the focus distance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..scene import Camera, RenderSettings


@dataclass(frozen=True)
class ViewPlane:
    """The image rectangle on the plane at distance 1 (perspective) or in world units."""

    left: float
    right: float
    bottom: float
    top: float

    @property
    def width(self) -> float:
        """Width of the rectangle."""
        return self.right - self.left

    @property
    def height(self) -> float:
        """Height of the rectangle."""
        return self.top - self.bottom


def view_plane(cam: Camera, render: RenderSettings) -> ViewPlane:
    """The view plane of a camera for the render's resolution and pixel aspect."""
    xratio = render.width * render.pixel_aspect_x
    yratio = render.height * render.pixel_aspect_y
    if cam.sensor_fit == "AUTO":
        horizontal = xratio > yratio
        sensor = cam.sensor_width
    elif cam.sensor_fit == "HORIZONTAL":
        horizontal, sensor = True, cam.sensor_width
    else:
        horizontal, sensor = False, cam.sensor_height
    size = cam.ortho_scale if cam.type == "ORTHO" else sensor / cam.lens
    if horizontal:
        w, h = size, size * yratio / xratio
    else:
        w, h = size * xratio / yratio, size
    ox, oy = cam.shift_x * size, cam.shift_y * size
    return ViewPlane(-0.5 * w + ox, 0.5 * w + ox, -0.5 * h + oy, 0.5 * h + oy)


def aperture_radius(cam: Camera) -> float:
    """Thin-lens aperture radius (0 without depth of field)."""
    if not cam.dof.use:
        return 0.0
    fstop = max(cam.dof.fstop, 1e-5)
    if cam.type == "ORTHO":
        return 1.0 / (2.0 * fstop)
    return cam.lens * 1e-3 / (2.0 * fstop)


def sample_aperture(cam: Camera, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Map uniform ``(u, v)`` in [0,1)^2 to lens positions (camera space, metres).

    A disk (concentric mapping) without blades, a regular polygon with ``blades >= 3``,
    rotated by the aperture rotation; x is scaled by the aperture ratio (anamorphic).
    """
    r = aperture_radius(cam)
    u = np.asarray(u, np.float64)
    v = np.asarray(v, np.float64)
    if r == 0.0:
        return np.zeros(u.shape + (2,))
    blades = cam.dof.blades
    if blades < 3:
        p = _concentric_disk(u, v)
    else:
        p = _regular_polygon(u, v, blades, cam.dof.rotation)
    p = p * r
    p[..., 0] /= max(cam.dof.ratio, 1e-6)
    return p


def _concentric_disk(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    a = 2.0 * u - 1.0
    b = 2.0 * v - 1.0
    out = np.zeros(u.shape + (2,))
    use_a = np.abs(a) > np.abs(b)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(use_a, a, b)
        phi = np.where(use_a, (math.pi / 4) * (b / a), (math.pi / 2) - (math.pi / 4) * (a / b))
    phi = np.where((a == 0) & (b == 0), 0.0, phi)
    out[..., 0] = r * np.cos(phi)
    out[..., 1] = r * np.sin(phi)
    return out


def _regular_polygon(u: np.ndarray, v: np.ndarray, blades: int, rotation: float) -> np.ndarray:
    # Pick a triangle of the fan uniformly, then a uniform point in it.
    corner = 2.0 * math.pi / blades
    k = np.minimum((u * blades).astype(np.int64), blades - 1)
    s = u * blades - k
    t = v
    # Uniform point in triangle (0, c0, c1) from (s, t).
    su = np.sqrt(s)
    b0 = su * (1.0 - t)
    b1 = su * t
    a0 = rotation + k * corner
    a1 = a0 + corner
    x = b0 * np.cos(a0) + b1 * np.cos(a1)
    y = b0 * np.sin(a0) + b1 * np.sin(a1)
    return np.stack([x, y], axis=-1)


def raster_to_view(vp: ViewPlane, render: RenderSettings, px: np.ndarray,
                   py: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Raster coordinates (pixels, y down) to view-plane coordinates."""
    x = vp.left + np.asarray(px) / render.width * vp.width
    y = vp.top - np.asarray(py) / render.height * vp.height
    return x, y


def projection_matrix(cam: Camera, render: RenderSettings, jitter: tuple[float, float] = (0, 0),
                      lens: tuple[float, float] = (0.0, 0.0), margin: int = 0) -> np.ndarray:
    """OpenGL clip-from-camera matrix for one subpixel jitter and one lens position.

    ``jitter`` shifts the image by a fraction of a pixel (the sample lands where the pixel
    centre would be); ``lens`` is the eye's offset on the aperture (camera space), which
    shears the frustum so that the focal plane stays fixed.  NDC x and y map to the view
    plane, NDC y up; depth is standard OpenGL [-1, 1] between the clip distances.
    ``margin`` widens the frustum by that many pixels on every side (a guard band, so
    pixel filters near the border see samples outside the frame, as Cycles' do).
    """
    vp = view_plane(cam, render)
    if margin:
        mx = margin * vp.width / render.width
        my = margin * vp.height / render.height
        vp = ViewPlane(vp.left - mx, vp.right + mx, vp.bottom - my, vp.top + my)
    n, f = cam.clip_start, cam.clip_end
    # Shift the view plane by the jitter, in view-plane units.
    jx = jitter[0] * (vp.width / (render.width + 2 * margin))
    jy = -jitter[1] * (vp.height / (render.height + 2 * margin))
    left, right = vp.left + jx, vp.right + jx
    bottom, top = vp.bottom + jy, vp.top + jy
    sx = 2.0 / (right - left)
    sy = 2.0 / (top - bottom)
    cx = (right + left) / (right - left)
    cy = (top + bottom) / (top - bottom)
    lx, ly = lens
    m = np.zeros((4, 4))
    if cam.type == "ORTHO":
        # Orthographic DOF: rays leave x_vp + lens toward (x_vp, -fd), so a point is seen
        # at x_vp = x - lx + (lx / fd) * (-z): a shear in z.
        fd = max(cam.dof.focus_distance, 1e-6) if cam.dof.use else 1.0
        kx = lx / fd if cam.dof.use else 0.0
        ky = ly / fd if cam.dof.use else 0.0
        m[0] = [sx, 0.0, -sx * kx, -sx * lx - cx]
        m[1] = [0.0, sy, -sy * ky, -sy * ly - cy]
        m[2] = [0.0, 0.0, -2.0 / (f - n), -(f + n) / (f - n)]
        m[3] = [0.0, 0.0, 0.0, 1.0]
        return m
    fd = max(cam.dof.focus_distance, 1e-6) if cam.dof.use else 1.0
    # x_vp * w = (x - lx) + (lx / fd) * w, with w = -z.
    m[0] = [sx, 0.0, cx - sx * lx / fd, -sx * lx]
    m[1] = [0.0, sy, cy - sy * ly / fd, -sy * ly]
    m[2] = [0.0, 0.0, -(f + n) / (f - n), -2.0 * f * n / (f - n)]
    m[3] = [0.0, 0.0, -1.0, 0.0]
    return m


def camera_rays(cam: Camera, render: RenderSettings, px: np.ndarray, py: np.ndarray,
                lens_uv: tuple[np.ndarray, np.ndarray] | None = None,
                matrix_world: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """World-space ray origins and unit directions through raster points (numpy twin)."""
    vp = view_plane(cam, render)
    x, y = raster_to_view(vp, render, px, py)
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    m = cam.matrix_world if matrix_world is None else matrix_world
    if lens_uv is None:
        lp = np.zeros(x.shape + (2,))
    else:
        lp = sample_aperture(cam, lens_uv[0], lens_uv[1])
    fd = cam.dof.focus_distance if cam.dof.use else 1.0
    if cam.type == "ORTHO":
        o = np.stack([x + lp[..., 0], y + lp[..., 1], np.zeros_like(x)], -1)
        target = np.stack([x, y, -np.full_like(x, fd)], -1)
    else:
        o = np.stack([lp[..., 0], lp[..., 1], np.zeros_like(x)], -1)
        target = np.stack([x * fd, y * fd, -np.full_like(x, fd)], -1)
    d = target - o
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    ow = o @ m[:3, :3].T + m[:3, 3]
    dw = d @ m[:3, :3].T
    dw /= np.linalg.norm(dw, axis=-1, keepdims=True)
    return ow, dw
