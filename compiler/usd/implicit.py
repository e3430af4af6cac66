"""UsdGeom implicit surfaces (Sphere, Cube, Cylinder, Cone, Capsule, Plane and the
``Cylinder_1``/``Capsule_1`` revisions) as polygon meshes, tessellated the way Blender's
USD importer builds them, so that a bake and a Cycles render of Blender's import see the
same geometry.

Measured with bpy 5.0.1's ``wm.usd_import`` (vertex positions, polygon order and winding,
shading), which meshes these prims through OpenUSD's imaging mesh generators:

* every curved surface has 10 segments around its axis, starting on the first axis
  perpendicular to the spine and turning counter-clockwise about it; the axis frames are
  cyclic: spine X -> (Y, Z), spine Y -> (Z, X), spine Z -> (X, Y);
* Sphere: 10 segments from pole to pole (92 points, 10 + 80 + 10 faces); Capsule: 4
  segments on each hemispherical cap (82 points, 90 faces); Cylinder: separate rings for
  the caps and the side (42 points, 30 faces); Cone: a base cap and a side whose apex is
  a ring of 10 coincident points (31 points, 20 faces); Cube: 8 points, 6 quads; Plane:
  one quad facing +axis;
* all are smooth shaded except the Cube, which is flat; smooth normals are Blender's
  vertex normals (face normals weighted by the corner angle; no custom normals).

Polygons are returned as faces (counts, indices) in Blender's order and winding (counter-
clockwise seen from outside); the caller triangulates them like any mesh.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pxr import Usd

__all__ = ["IMPLICIT_TYPES", "ImplicitMesh", "tessellate", "vertex_normals"]

#: Prim type names read as meshes here.
IMPLICIT_TYPES = ("Sphere", "Cube", "Cylinder", "Cone", "Capsule", "Plane", "Cylinder_1",
                  "Capsule_1")
#: Segments around the spine (OpenUSD's generators' default, which Blender uses).
RADIAL = 10
#: Segments from pole to pole of a sphere.
SPHERE_AXIAL = 10
#: Segments on each hemispherical cap of a capsule.
CAPSULE_CAP_AXIAL = 4

# Spine axis -> (u, v, spine) column indices of the frame (cyclic).
_FRAMES = {"X": (1, 2, 0), "Y": (2, 0, 1), "Z": (0, 1, 2)}


class ImplicitError(ValueError):
    """An implicit prim whose attributes give no surface (the message says which)."""


@dataclass
class ImplicitMesh:
    """A tessellated implicit surface in the prim's own space."""

    points: np.ndarray  # (P, 3) float32
    counts: np.ndarray  # (F,) int64, vertices per face
    indices: np.ndarray  # (sum(counts),) int64
    smooth: bool  # smooth shaded (vertex normals) or flat


def _ring_uv() -> tuple[np.ndarray, np.ndarray]:
    theta = 2.0 * math.pi * np.arange(RADIAL) / RADIAL
    return np.cos(theta), np.sin(theta)


def _place(uvw: np.ndarray, axis: str) -> np.ndarray:
    """Points given as (u, v, spine) columns, in the prim's frame for ``axis``."""
    out = np.zeros_like(uvw)
    iu, iv, iw = _FRAMES[axis]
    out[:, iu], out[:, iv], out[:, iw] = uvw[:, 0], uvw[:, 1], uvw[:, 2]
    return out


def _rings(radii: list[float], heights: list[float]) -> np.ndarray:
    """Rings of RADIAL points (u, v, spine), one per (radius, height), in order."""
    cu, sv = _ring_uv()
    return np.concatenate([np.stack([r * cu, r * sv, np.full(RADIAL, z)], axis=1)
                           for r, z in zip(radii, heights)])


def _faces(bottom: int | None, first_ring: int, n_rings: int, top: int | None,
           bands: list[tuple[int, int]] | None = None) -> list[list[int]]:
    """Bottom-cap fan to point ``bottom`` (on the first ring), quad bands between
    consecutive rings (or between the ring pairs ``bands``), top-cap fan to ``top`` (on
    the last ring)."""
    faces: list[list[int]] = []
    nxt = [(j + 1) % RADIAL for j in range(RADIAL)]
    if bottom is not None:
        r0 = first_ring
        faces += [[r0 + nxt[j], r0 + j, bottom] for j in range(RADIAL)]
    pairs = bands if bands is not None else [
        (first_ring + k * RADIAL, first_ring + (k + 1) * RADIAL) for k in range(n_rings - 1)]
    for a, b in pairs:
        faces += [[a + j, a + nxt[j], b + nxt[j], b + j] for j in range(RADIAL)]
    if top is not None:
        r1 = first_ring + (n_rings - 1) * RADIAL
        faces += [[r1 + j, r1 + nxt[j], top] for j in range(RADIAL)]
    return faces


def _mesh(uvw: np.ndarray, axis: str, faces: list[list[int]], smooth: bool) -> ImplicitMesh:
    counts = np.array([len(f) for f in faces], np.int64)
    indices = np.array([i for f in faces for i in f], np.int64)
    return ImplicitMesh(_place(uvw, axis).astype(np.float32), counts, indices, smooth)


def sphere(radius: float) -> ImplicitMesh:
    """A UsdGeom.Sphere: poles on the spine (Z), 9 latitude rings."""
    lat = [-math.pi / 2 + math.pi * i / SPHERE_AXIAL for i in range(1, SPHERE_AXIAL)]
    pts = np.concatenate([[[0.0, 0.0, -radius]],
                          _rings([radius * math.cos(a) for a in lat],
                                 [radius * math.sin(a) for a in lat]),
                          [[0.0, 0.0, radius]]])
    n = SPHERE_AXIAL - 1
    return _mesh(pts, "Z", _faces(0, 1, n, 1 + n * RADIAL), True)


def capsule(radius: float, height: float, axis: str) -> ImplicitMesh:
    """A UsdGeom.Capsule: a cylinder of ``height`` with hemispherical caps of
    ``radius`` (4 segments each), poles on the spine."""
    half = height / 2.0
    k = CAPSULE_CAP_AXIAL
    radii, heights = [], []
    for i in range(1, k + 1):  # bottom cap, from the pole to the equator
        a = math.pi / 2 * i / k
        radii.append(radius * math.sin(a))
        heights.append(-half - radius * math.cos(a))
    for i in range(k):  # top cap, from the equator to the pole
        a = math.pi / 2 * i / k
        radii.append(radius * math.cos(a))
        heights.append(half + radius * math.sin(a))
    n = 2 * k
    pts = np.concatenate([[[0.0, 0.0, -half - radius]], _rings(radii, heights),
                          [[0.0, 0.0, half + radius]]])
    return _mesh(pts, axis, _faces(0, 1, n, 1 + n * RADIAL), True)


def cylinder(r_bottom: float, r_top: float, height: float, axis: str) -> ImplicitMesh:
    """A UsdGeom.Cylinder (``Cylinder_1``: two radii): caps with rings of their own."""
    half = height / 2.0
    pts = np.concatenate([[[0.0, 0.0, -half]],
                          _rings([r_bottom, r_bottom, r_top, r_top], [-half, -half, half, half]),
                          [[0.0, 0.0, half]]])
    top = 1 + 4 * RADIAL
    faces = _faces(0, 1, 1, None)
    faces += _faces(None, 0, 0, None, bands=[(1 + RADIAL, 1 + 2 * RADIAL)])
    last = 1 + 3 * RADIAL
    nxt = [(j + 1) % RADIAL for j in range(RADIAL)]
    faces += [[last + j, last + nxt[j], top] for j in range(RADIAL)]
    return _mesh(pts, axis, faces, True)


def cone(radius: float, height: float, axis: str) -> ImplicitMesh:
    """A UsdGeom.Cone: base cap at -height/2, apex (a ring of coincident points) at
    +height/2."""
    half = height / 2.0
    pts = np.concatenate([[[0.0, 0.0, -half]],
                          _rings([radius, radius, 0.0], [-half, -half, half])])
    faces = _faces(0, 1, 1, None)
    faces += _faces(None, 0, 0, None, bands=[(1 + RADIAL, 1 + 2 * RADIAL)])
    return _mesh(pts, axis, faces, True)


def cube(size: float) -> ImplicitMesh:
    """A UsdGeom.Cube: 8 points, 6 flat quads."""
    h = size / 2.0
    signs = [(1, 1, 1), (-1, 1, 1), (-1, -1, 1), (1, -1, 1),
             (-1, -1, -1), (-1, 1, -1), (1, 1, -1), (1, -1, -1)]
    faces = [[0, 1, 2, 3], [4, 5, 6, 7], [0, 6, 5, 1], [4, 7, 3, 2], [0, 3, 7, 6], [4, 2, 1, 5]]
    return _mesh(np.array(signs, np.float64) * h, "Z", faces, False)


def plane(width: float, length: float, axis: str) -> ImplicitMesh:
    """A UsdGeom.Plane: one quad through the origin facing +axis (width along X for
    axes Z and Y, along Z for X; length along Y for Z and X, along Z for Y)."""
    s = np.array([(1, 1), (-1, 1), (-1, -1), (1, -1)], np.float64)
    pts = np.zeros((4, 3))
    if axis == "Z":
        pts[:, 0], pts[:, 1] = s[:, 0] * width / 2, s[:, 1] * length / 2
    elif axis == "X":
        pts[:, 1], pts[:, 2] = s[:, 0] * length / 2, s[:, 1] * width / 2
    else:
        pts[:, 0], pts[:, 2] = -s[:, 0] * width / 2, s[:, 1] * length / 2
    return ImplicitMesh(pts.astype(np.float32), np.array([4], np.int64),
                        np.arange(4, dtype=np.int64), True)


def _positive(prim: Usd.Prim, **values: float) -> None:
    for name, v in values.items():
        if not (math.isfinite(v) and v > 0.0):
            raise ImplicitError(f"{prim.GetTypeName()} {name} {v} is not a positive number")


def tessellate(prim: Usd.Prim, time: Usd.TimeCode) -> ImplicitMesh:
    """The mesh Blender's importer makes of implicit prim ``prim`` at ``time``.

    Raises :class:`ImplicitError` for a size that is not positive or a ``Capsule_1``
    with different radii (which the importer shapes in a way not reproduced here)."""
    t = prim.GetTypeName()

    def get(name: str, fallback: float) -> float:
        a = prim.GetAttribute(name)
        v = a.Get(time) if a else None
        return float(fallback if v is None else v)

    def axis() -> str:
        a = prim.GetAttribute("axis")
        v = str(a.Get(time)) if a and a.Get(time) is not None else "Z"
        if v not in _FRAMES:
            raise ImplicitError(f"{t} axis '{v}' is not X, Y or Z")
        return v

    if t == "Sphere":
        r = get("radius", 1.0)
        _positive(prim, radius=r)
        return sphere(r)
    if t == "Cube":
        s = get("size", 2.0)
        _positive(prim, size=s)
        return cube(s)
    if t == "Plane":
        w, ln = get("width", 2.0), get("length", 2.0)
        _positive(prim, width=w, length=ln)
        return plane(w, ln, axis())
    if t in ("Cylinder", "Cylinder_1"):
        h = get("height", 2.0)
        if t == "Cylinder":
            rb = rt = get("radius", 1.0)
        else:
            rb, rt = get("radiusBottom", 1.0), get("radiusTop", 1.0)
        _positive(prim, height=h)
        if not (rb >= 0 and rt >= 0 and rb + rt > 0):
            raise ImplicitError(f"{t} radii {rb}, {rt} are not positive")
        return cylinder(rb, rt, h, axis())
    if t == "Cone":
        r, h = get("radius", 1.0), get("height", 2.0)
        _positive(prim, radius=r, height=h)
        return cone(r, h, axis())
    if t in ("Capsule", "Capsule_1"):
        h = get("height", 1.0)
        if t == "Capsule":
            r = get("radius", 0.5)
        else:
            r, rt = get("radiusBottom", 0.5), get("radiusTop", 0.5)
            if not math.isclose(r, rt, rel_tol=1e-9):
                raise ImplicitError(f"Capsule_1 with radiusBottom {r} != radiusTop {rt} is "
                                    f"not supported")
        _positive(prim, radius=r, height=h)
        return capsule(r, h, axis())
    raise ImplicitError(f"type '{t}' is not an implicit surface")


def vertex_normals(points: np.ndarray, counts: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """Blender's vertex normals of a polygon mesh: each face's Newell normal, weighted at
    each of its corners by the corner angle, summed per vertex, normalised ((P, 3)
    float32; a vertex without area gets its faces' plain sum, or (0, 0, 1))."""
    p = points.astype(np.float64)
    counts = np.asarray(counts, np.int64)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    face = np.repeat(np.arange(len(counts)), counts)
    local = np.arange(len(indices)) - start[face]
    nxt = start[face] + (local + 1) % counts[face]
    prv = start[face] + (local - 1) % counts[face]
    cur_p, nxt_p, prv_p = p[indices], p[indices[nxt]], p[indices[prv]]
    # Newell's normal per face.
    cross = np.cross(cur_p, nxt_p)
    fn = np.zeros((len(counts), 3))
    np.add.at(fn, face, cross)
    length = np.linalg.norm(fn, axis=1, keepdims=True)
    fn = np.where(length > 0, fn / np.where(length > 0, length, 1.0), 0.0)

    def unit(v: np.ndarray) -> np.ndarray:
        n = np.linalg.norm(v, axis=1, keepdims=True)
        return np.where(n > 0, v / np.where(n > 0, n, 1.0), 0.0)

    d1, d2 = unit(prv_p - cur_p), unit(nxt_p - cur_p)
    angle = np.arccos(np.clip(np.sum(d1 * d2, axis=1), -1.0, 1.0))
    vn = np.zeros_like(p)
    np.add.at(vn, indices, fn[face] * angle[:, None])
    length = np.linalg.norm(vn, axis=1, keepdims=True)
    out = np.where(length > 0, vn / np.where(length > 0, length, 1.0), [0.0, 0.0, 1.0])
    return out.astype(np.float32)
