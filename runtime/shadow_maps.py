"""Shadow maps for the runtime: the rasterised alternative to the shadow-ray tracer.

:class:`ShadowMaps` uploads the bake's shadow geometry (every shadow-casting triangle,
world space, with its object id: ``compiler.bake.bvh.shadow_geometry``) once, renders
per light a *map* from the light's centre and answers
:meth:`ShadowMaps.visibility` -- the same ``(n, samples)`` float32 array that
``compiler.bake.shade.light_visibility`` (the ray tracer) returns -- with a compute
shader (GLSL 4.30) over the shading points.

Maps, by light type (the projection is described by a plain :class:`MapView`):

* SPOT: one perspective map along the spot's axis whose field of view is the cone plus
  a margin (the spot's cone is tested per light sample, and the soft taps below leave
  the axis); spots wider than :data:`MAX_SPOT_HALF_FOV` get a cube;
* POINT: a cube (six 90-degree faces) in world axes;
* AREA: a cube in the light's axes without the face behind the light (a one-sided
  emitter lights nothing behind its plane, for any of its samples);
* SUN: an orthographic map along the sun's axis, fitted to the receivers (the shading
  points the light reaches) in light space, its top plane above every caster.

Each map stores, per texel, the distance from the light of the nearest caster (radial
from the centre for perspective and cube maps, along the axis for the sun) and that
caster's object id, in an RG32F atlas (faces side by side, 3 x 2 for a cube).  The
depth test runs on the linear distance (``gl_FragDepth``), so precision does not fall
off with distance as with a projective depth buffer.

Per-object cast and shadow linking.  Objects with ``cast_shadow`` off are not in the
shadow geometry, so they are never drawn.  A light with a ``blockers`` set draws only
the objects of the set (the fragment shader discards the others by object id), so
each light's map holds exactly the casters the ray tracer would test; receivers the
light does not reach (``receive``: light linking) get 0 as from the ray tracer.

Lookups: **one value per light-sample column, from that sample's own rays.**  Column
``j`` evaluates the light function at the shading point with sample ``j``'s numbers
(``fract(0.5 + j R2)``, the shading kernel's), which gives the direction ``L`` and the
distance to the sampled point on the light, and tests that ray against the map.  A
point is *behind* the map when it is farther from the light than the stored distance
at its texel; for the shading point itself that is the classical shadow-map test.  A
ray that starts in the map's shadow may still reach an
off-centre light point, and one that starts lit may still be blocked, so the ray is
marched toward the sampled light point (points about one texel apart as the map sees
them, up to ``max_steps``): it is blocked where it leaves the map's shadow *through a
surface* -- the boundary is bisected and told from a silhouette wall by depth
continuity -- and a march point whose texel shows a surface between the ray's depths
at two consecutive points is probed at that depth (a thin plate has no inside for the
march points to land in).  Every point of a ray toward the centre projects onto one
texel, so hard lights (zero radius, size or angle) cost one fetch and need no march.

A light with fewer samples than ``taps`` averages ``ceil(taps / samples)`` rays per column, spread over the column's stratum of
the light (sample ``j``'s numbers jittered by R2 offsets within ``1 / sqrt(samples)``):
so one-sample lights still get soft shadows whose width follows the radius, size or
sun angle (a filtered value), and lights with ``samples >= taps`` get exactly one ray
per column, that of the shading's own sample -- as the sample count grows the average
over columns converges to the ray-traced answer (up to the map's resolution and the
one approximation below).  Chosen over one filtered value replicated across columns
because per-sample rays keep the penumbra correlated with the light sample the
shading weights it with (an area light's shadow darkens where its samples are) and
make the final level converge to the reference; the cost is ``max(taps, samples)``
rays per point rather than ``taps``.

Approximation: the map sees only the surfaces visible from the light's centre.  A ray
toward an off-centre light point that passes *behind* such a surface (inside its
shadow from the centre) is judged by the surfaces the centre sees; casters thinner
than the march's spacing that no march point's texel shows are missed (small casters
under large lights: the bench's scene of many small balls differs from the rays on
about 2.5-4 % of its rays at 16 samples, the test scenes on under 0.3 %); casters within
``near`` of the light are clipped; the march ends ``march_gap`` (of the light's size)
short of the light, so occluders hugging the light are missed.

Cost: map rendering is one draw of the shadow geometry per face; a lookup costs one
fetch per hard ray and up to ``max_steps`` (+ bisection) fetches per soft ray, whatever
the triangle count (``bench/shadow_maps_bench.py``).

Depth bias (world units, from the texel's world size ``w`` at the point and the angle
``theta`` between the receiver's geometric normal and the direction to the light):
the shading point is moved ``normal_offset * w * sin(theta)`` along the normal toward
the light (normal offset), and a point counts as behind the map only when it is more
than ``w * (depth_bias + slope_bias * min(tan(theta), max_slope))`` farther than the
stored distance (constant + slope-scaled).  Too little bias gives acne (lit surfaces
shadowing themselves in a moire of texel-sized stripes, worst at grazing angles);
too much gives peter-panning (shadows detached from their casters near contact and
light leaking under objects that touch the receiver).  The defaults (normal offset 1,
constant 1, slope 1 texel, slope clamped at 8) measured on the test scenes at 1024
texels (``tests/gl/test_shadow_maps.py``): no acne on lit floors, hard shadows equal
to the rays except on the rays grazing a caster's edge (0-0.2 % of the points).

Transparent casters (materials that cast coloured, partial shadows) are not modelled
by maps: a shadow context with transparency is refused; trace such scenes with rays.

Every GL object is released by :meth:`ShadowMaps.release` (never by a finaliser).
"""

from __future__ import annotations

import math
import time
import weakref
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np

from lightspeed.compiler.backends.glsl import (GlslLightModule, float_literal,
                                               generate_light_glsl)
from lightspeed.compiler.backends.glsl_runner import set_uniform
from lightspeed.compiler.backends.numpy_backend import R2_STEP

from . import shader_files

LOCAL_SIZE = 256
MAX_GROUPS = 65535  # the GL minimum for GL_MAX_COMPUTE_WORK_GROUP_COUNT[0]
MAP_TYPES = ("POINT", "SPOT", "AREA", "SUN")
#: Spots whose half cone (plus margin) exceeds this get a cube rather than one frustum.
MAX_SPOT_HALF_FOV = math.radians(70.0)
SPOT_MARGIN = math.radians(8.0)  # beyond the half cone: soft taps leave the axis
KIND_CUBE, KIND_PERSPECTIVE, KIND_ORTHO = 0, 1, 2
FAR_VALUE = 3.0e38  # stored where no caster was drawn
BISECT_STEPS = 5  # halvings of a march step bracketing a shadow boundary
WALL_TEXELS = 3.0  # texels of depth gap below which a boundary counts as a surface
CUBE_FACES = ("+x", "-x", "+y", "-y", "+z", "-z")  # in the map's basis; forward axis


class ShadowMapError(ValueError):
    """Inputs shadow maps cannot serve (sizes, light types, transparency); says which."""


# --------------------------------------------------------------------------- views


def _face_rotation(forward: np.ndarray) -> np.ndarray:
    """Rows: right, up, back (= -forward) of a face looking along unit ``forward``."""
    up = np.array([0.0, 0.0, 1.0]) if abs(forward[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    back = -forward
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    return np.stack([right, up, back])


def _basis_from_z(z: np.ndarray) -> np.ndarray:
    """An orthonormal basis (rows x, y, z) whose third axis is unit ``z``."""
    z = z / np.linalg.norm(z)
    a = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(a, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


def _unit(v: Any, what: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(3)
    n = float(np.linalg.norm(a))
    if not math.isfinite(n) or n == 0.0:
        raise ShadowMapError(f"{what}: expected a non-zero finite vector, got {tuple(a)}")
    return a / n


@dataclass(frozen=True)
class MapView:
    """Where a light's map looks from and how it projects (plain data, no GL).

    ``basis`` rows are the map's axes in world space (cube faces are along them; for
    a spot and the sun the third axis points back toward the light); ``rotations``
    the world-to-eye rotation of each face (rows right, up, back), ``slots`` the
    atlas slot of each face (-1: not rendered).  Eye coordinates of a point ``X`` are
    ``rotation @ (X - origin)``; the face looks along ``-z``.
    """

    light_type: str
    kind: int
    origin: tuple[float, float, float]
    basis: tuple[tuple[float, ...], ...]
    rotations: tuple[tuple[tuple[float, ...], ...], ...]
    slots: tuple[int, ...]
    resolution: int
    near: float
    far: float
    tan_half: float = 1.0  # perspective and cube faces
    half_extent: tuple[float, float] = (1.0, 1.0)  # ortho: half width and height
    blockers: bytes = b""  # packed blocker mask (empty: every caster)

    @property
    def faces(self) -> int:
        """Number of rendered faces."""
        return sum(1 for s in self.slots if s >= 0)

    @property
    def atlas_size(self) -> tuple[int, int]:
        """Atlas texture size: faces in a 3 x 2 grid (one face: just the face)."""
        r = self.resolution
        f = self.faces
        return (r * min(f, 3), r * (1 if f <= 3 else 2))

    def key(self) -> tuple:
        """What the map's pixels depend on (equal keys: the map can be reused)."""
        return (self.light_type, self.kind, self.origin, self.basis, self.slots,
                self.resolution, self.near, self.far, self.tan_half, self.half_extent,
                self.blockers)


def _param(params: dict, name: str, light_name: str) -> Any:
    if name not in params:
        raise ShadowMapError(f"light '{light_name}': its light instance has no '{name}' "
                             f"parameter (expected the parameters of compiler.lights."
                             f"light_params)")
    return params[name]


def light_size(light_type: str, params: dict) -> float:
    """The light's extent that softens its shadows (0: a hard light needing one ray)."""
    if light_type in ("POINT", "SPOT"):
        return max(float(params.get("radius", 0.0)), 0.0)
    if light_type == "AREA":
        return max(float(params.get("size", 0.0)), float(params.get("size_y", 0.0)), 0.0)
    if light_type == "SUN":
        return max(float(params.get("angle", 0.0)), 0.0)
    return 0.0


def map_view(light_type: str, params: dict, light_name: str, resolution: int,
             geometry_bounds: tuple[np.ndarray, np.ndarray],
             receivers: np.ndarray | None = None, blockers: bytes = b"") -> MapView:
    """The :class:`MapView` of one light (see the module docstring for each type).

    ``geometry_bounds``: (min, max) corners of the shadow geometry; ``receivers``: the
    shading points the light reaches ``(k, 3)`` (the sun's map is fitted to them).
    """
    lo, hi = (np.asarray(b, np.float64) for b in geometry_bounds)
    if light_type not in MAP_TYPES:
        raise ShadowMapError(f"light '{light_name}': shadow maps serve {', '.join(MAP_TYPES)}"
                             f" lights, not {light_type} (trace its shadows with rays)")
    if light_type == "SUN":
        return _sun_view(params, light_name, resolution, lo, hi, receivers, blockers)
    origin = np.asarray(_param(params, "location", light_name), np.float64).reshape(3)
    if not np.all(np.isfinite(origin)):
        raise ShadowMapError(f"light '{light_name}': location {tuple(origin)} is not finite")
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])
    pts = corners if receivers is None or not len(receivers) else \
        np.concatenate([corners, np.asarray(receivers, np.float64)])
    reach = float(np.max(np.linalg.norm(pts - origin, axis=1))) if len(pts) else 1.0
    far = max(reach * 1.01, 1e-3)
    near = max(far * 1e-5, 1e-5)
    kind, tan_half = KIND_CUBE, 1.0
    if light_type == "POINT":
        basis = np.eye(3)
        faces = list(range(6))
    elif light_type == "SPOT":
        direction = _unit(_param(params, "direction", light_name), f"light '{light_name}'"
                          f" direction")
        basis = _basis_from_z(-direction)
        half = 0.5 * float(_param(params, "spot_size", light_name)) + SPOT_MARGIN
        if half <= MAX_SPOT_HALF_FOV:
            kind, tan_half, faces = KIND_PERSPECTIVE, math.tan(half), [5]
        else:
            faces = list(range(6))
    else:  # AREA: the light's axes; +z (behind the one-sided emitter) is not needed
        u = _unit(_param(params, "axis_u", light_name), f"light '{light_name}' axis_u")
        d = _unit(_param(params, "direction", light_name), f"light '{light_name}' direction")
        v = np.cross(-d, u)
        v /= max(np.linalg.norm(v), 1e-30)
        basis = np.stack([np.cross(v, -d), v, -d])
        faces = [0, 1, 2, 3, 5]
    rotations, slots = [], []
    slot = 0
    for f in range(6):
        axis = np.zeros(3)
        axis[f // 2] = 1.0 if f % 2 == 0 else -1.0
        rot = _face_rotation(axis) @ basis  # world -> face eye
        rotations.append(tuple(tuple(float(x) for x in row) for row in rot))
        if f in faces:
            slots.append(slot)
            slot += 1
        else:
            slots.append(-1)
    return MapView(light_type, kind, tuple(float(x) for x in origin),
                   tuple(tuple(float(x) for x in row) for row in basis), tuple(rotations),
                   tuple(slots), int(resolution), float(near), float(far), float(tan_half),
                   blockers=blockers)


def _sun_view(params: dict, light_name: str, resolution: int, lo: np.ndarray,
              hi: np.ndarray, receivers: np.ndarray | None, blockers: bytes) -> MapView:
    direction = _unit(_param(params, "direction", light_name),
                      f"light '{light_name}' direction")
    basis = _basis_from_z(-direction)  # z: toward the sun
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])
    rec = corners if receivers is None or not len(receivers) else \
        np.asarray(receivers, np.float64)
    lr = rec @ basis.T
    lc = corners @ basis.T
    top = float(max(lc[:, 2].max(), lr[:, 2].max()))
    bottom = float(lr[:, 2].min())
    height = max(top - bottom, 1e-6)
    # The soft taps march toward the sun's disk: their points leave the receivers'
    # footprint by up to height * tan(angle / 2).
    half_angle = 0.5 * float(params.get("angle", 0.0))
    margin = height * math.tan(min(half_angle, math.radians(60.0)))
    x0, y0 = lr[:, 0].min() - margin, lr[:, 1].min() - margin
    x1, y1 = lr[:, 0].max() + margin, lr[:, 1].max() + margin
    span = max(x1 - x0, y1 - y0, 1e-6)
    hx, hy = max(0.5 * (x1 - x0), 1e-3 * span), max(0.5 * (y1 - y0), 1e-3 * span)
    # Pad by a texel so that receivers on the border are inside.
    hx *= 1.0 + 2.0 / resolution
    hy *= 1.0 + 2.0 / resolution
    top += 1e-3 * height
    origin = basis.T @ np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1), top])
    rot = _face_rotation(np.array([0.0, 0.0, -1.0])) @ basis
    rotations = [tuple(tuple(float(x) for x in row) for row in rot)] * 6
    return MapView("SUN", KIND_ORTHO, tuple(float(x) for x in origin),
                   tuple(tuple(float(x) for x in row) for row in basis), tuple(rotations),
                   (-1, -1, -1, -1, -1, 0), int(resolution), 0.0,
                   float((top - bottom) * 1.01 + 1e-6), 1.0, (float(hx), float(hy)),
                   blockers=blockers)


# --------------------------------------------------------------------------- GLSL
# The sources are package files (shaders/shadow_map_render_vs.glsl, _fs.glsl and
# shadow_map_lookup.glsl; shader_files.render fills their placeholders).


def render_sources() -> tuple[str, str]:
    """The vertex and fragment shaders that render a light's map."""
    return (shader_files.render("shadow_map_render_vs.glsl"),
            shader_files.render("shadow_map_render_fs.glsl"))


def lookup_source(module: GlslLightModule, kind: int, local_size: int = LOCAL_SIZE) -> str:
    """The lookup compute shader for one light type (its light function inlined) and
    map kind (a constant, so that the compiler drops the other projections)."""
    r2 = f"vec2({float_literal(R2_STEP[0])}, {float_literal(R2_STEP[1])})"
    return shader_files.render(
        "shadow_map_lookup.glsl", local_size=int(local_size), kind=int(kind),
        light_function=shader_files.light_function(module), prep=module.prep_function,
        prep_struct=module.prep_struct, sample=module.sample_function, r2=r2, cube=KIND_CUBE, ortho=KIND_ORTHO, far=float_literal(FAR_VALUE),
        bisect=BISECT_STEPS, wall=float_literal(WALL_TEXELS))


# --------------------------------------------------------------------------- maps


@dataclass(frozen=True)
class ShadowMapsDescription:
    """What a :class:`ShadowMaps` holds (plain data, no GL objects)."""

    triangles: int
    object_ids: int  # max object id + 1 (a blocker mask's length)
    resolution: int
    bounds: tuple[tuple[float, float, float], tuple[float, float, float]]
    max_resident: int

    @property
    def geometry_bytes(self) -> int:
        """Bytes of the vertex buffer (three vertices of 4 floats per triangle)."""
        return self.triangles * 3 * 16


@dataclass
class _Map:
    view: MapView
    texture: Any
    framebuffer: Any

    def release(self) -> None:
        self.framebuffer.release()
        self.texture.release()


def _geometry_of(source: Any) -> tuple[Any, Any]:
    """(ShadowGeometry, transparent flags or None) of a context, BVH or geometry."""
    if hasattr(source, "transparent") and hasattr(source, "geometry"):  # a ShadowContext
        return source.geometry, source.transparent
    if hasattr(source, "geometry") and hasattr(source, "node_count"):  # a BVH
        return source.geometry, None
    if hasattr(source, "v0") and hasattr(source, "object_id"):  # a ShadowGeometry
        return source, None
    raise ShadowMapError(f"expected a shade.ShadowContext, a bvh.BVH or a "
                         f"bvh.ShadowGeometry, got {type(source).__name__}")


class ShadowMaps:
    """Shadow maps of a bake's shadow geometry, and visibility looked up in them.

    ``ctx``: a moderngl context (OpenGL 4.3); ``source``: the session's
    ``shade.ShadowContext`` (or a ``bvh.BVH`` / ``bvh.ShadowGeometry``).
    ``resolution``: texels per map face.  ``taps``: rays per shading point per light
    (spread over the columns, at least one per column).  ``max_steps``: march points
    per ray beyond the shading point.  ``max_resident``: maps kept on the GPU (least
    recently used ones are dropped and re-rendered when needed).  The bias parameters
    are in texels (module docstring).  Call :meth:`release` when done.
    """

    def __init__(self, ctx: Any, source: Any, resolution: int = 1024, taps: int = 16,
                 max_steps: int = 16, normal_offset: float = 1.0, depth_bias: float = 1.0,
                 slope_bias: float = 1.0, max_slope: float = 8.0, march_gap: float = 1.0,
                 max_resident: int = 8, local_size: int = LOCAL_SIZE) -> None:
        geom, transparent = _geometry_of(source)
        if transparent is not None and np.any(transparent):
            raise ShadowMapError("the scene has materials that cast transparent shadows; "
                                 "shadow maps treat every caster as opaque: use ray-traced "
                                 "shadows (shadow_mode='rays') for this scene")
        for name, value in (("resolution", resolution), ("taps", taps),
                            ("max_resident", max_resident)):
            if int(value) < 1:
                raise ShadowMapError(f"{name} must be >= 1, got {value}")
        if int(max_steps) < 0:
            raise ShadowMapError(f"max_steps must be >= 0, got {max_steps}")
        limit = int(ctx.info.get("GL_MAX_TEXTURE_SIZE", 16384))
        if 3 * int(resolution) > limit:
            raise ShadowMapError(f"resolution {resolution}: a cube map atlas is "
                                 f"{3 * int(resolution)} texels wide, this GL allows "
                                 f"{limit}; expected at most {limit // 3}")
        t = geom.triangle_count
        v0 = np.asarray(geom.v0, np.float32).reshape(t, 3)
        v1 = v0 + np.asarray(geom.e1, np.float32).reshape(t, 3)
        v2 = v0 + np.asarray(geom.e2, np.float32).reshape(t, 3)
        ids = np.asarray(geom.object_id, np.int64).reshape(t)
        if t and ids.min() < 0:
            raise ShadowMapError("object ids must be >= 0")
        if t and ids.max() >= 2 ** 24:
            raise ShadowMapError(f"object id {int(ids.max())} does not fit the map's "
                                 f"float id channel (expected < 2**24)")
        corners = np.concatenate([v0, v1, v2]) if t else np.zeros((1, 3), np.float32)
        self._lo = corners.min(axis=0).astype(np.float64)
        self._hi = corners.max(axis=0).astype(np.float64)
        self.object_names: dict[int, str] = dict(geom.object_names)
        n_ids = max([int(ids.max()) + 1 if t else 0] + [k + 1 for k in self.object_names])
        self.desc = ShadowMapsDescription(t, n_ids, int(resolution),
                                          (tuple(map(float, self._lo)),
                                           tuple(map(float, self._hi))), int(max_resident))
        self.ctx = ctx
        self.taps = int(taps)
        self.max_steps = int(max_steps)
        self.bias = {"normal_offset": float(normal_offset), "depth_bias": float(depth_bias),
                     "slope_bias": float(slope_bias), "max_slope": float(max_slope),
                     "march_gap": float(march_gap)}
        self.local_size = int(local_size)
        self.stats: dict[str, Any] = {"maps_rendered": 0, "faces_rendered": 0,
                                      "maps_reused": 0, "lookups": 0, "render_s": 0.0,
                                      "lookup_s": 0.0}
        self._res: list = []
        self._programs: dict[str, Any] = {}
        self._maps: OrderedDict[tuple, _Map] = OrderedDict()
        self._depth: dict[tuple[int, int], Any] = {}
        self._points: dict[str, tuple[Any, Any]] = {}  # "P"/"Ng" -> (weakref, buffer)
        self._fits: dict[tuple, np.ndarray] = {}
        try:
            verts = np.zeros((t * 3, 4), np.float32)
            if t:
                verts[:, :3] = np.stack([v0, v1, v2], axis=1).reshape(-1, 3)
                verts[:, 3] = np.repeat(ids.astype(np.float32), 3)
            self._vbo = self._keep(ctx.buffer(verts.tobytes() or b"\0" * 16))
            vs, fs = render_sources()
            self._render_prog = self._keep(ctx.program(vertex_shader=vs, fragment_shader=fs))
            self._vao = self._keep(ctx.vertex_array(
                self._render_prog, [(self._vbo, "3f 1f", "in_pos", "in_obj")]))
            self._no_mask = self._keep(ctx.buffer(np.zeros(1, np.uint32).tobytes()))
        except Exception:
            self.release()
            raise

    # ------------------------------------------------------------------ resources

    def _keep(self, obj):
        self._res.append(obj)
        return obj

    @property
    def resident(self) -> int:
        """Number of maps held on the GPU."""
        return len(self._maps)

    def release(self) -> None:
        """Release every GL object (maps, buffers, programs)."""
        for m in self._maps.values():
            m.release()
        self._maps.clear()
        for rb in self._depth.values():
            rb.release()
        self._depth.clear()
        for _, buf in self._points.values():
            buf.release()
        self._points.clear()
        for prog in self._programs.values():
            prog.release()
        self._programs.clear()
        for obj in reversed(self._res):
            obj.release()
        self._res.clear()

    # ------------------------------------------------------------------ maps

    def blocker_bytes(self, light: Any) -> bytes:
        """The light's blocker mask (shadow linking) as packed bytes; b"" for all."""
        if getattr(light, "blockers", None) is None:
            return b""
        mask = np.zeros(max(self.desc.object_ids, 1), np.uint32)
        for oid, name in self.object_names.items():
            mask[oid] = 1 if light.blockers.contains(name) else 0
        return mask.tobytes()

    def view_for(self, light: Any, instance: Any, points: dict | None = None,
                 receive: np.ndarray | None = None) -> MapView:
        """The :class:`MapView` a light's map has (no GL work)."""
        params = dict(instance.params)
        receivers = None
        if light.type == "SUN" and points is not None:
            receivers = self._receiver_fit(points, receive)
        return map_view(light.type, params, light.name, self.desc.resolution,
                        (self._lo, self._hi), receivers, self.blocker_bytes(light))

    def _receiver_fit(self, points: dict, receive: np.ndarray | None) -> np.ndarray:
        """Corners of the receivers' bounding box (what the sun's map is fitted to)."""
        P = points["P"]
        key = (id(P), None if receive is None else id(receive))
        hit = self._fits.get(key)
        if hit is not None and hit[0]() is P:
            return hit[1]
        pts = np.asarray(P, np.float64)
        if receive is not None:
            pts = pts[np.asarray(receive, bool)]
        if len(pts) == 0:
            out = np.zeros((0, 3))
        else:
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            out = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                            for z in (lo[2], hi[2])])
        self._fits = {k: v for k, v in self._fits.items() if v[0]() is not None}
        self._fits[key] = (weakref.ref(P), out)
        return out

    def _depth_for(self, size: tuple[int, int]):
        rb = self._depth.get(size)
        if rb is None:
            rb = self.ctx.depth_renderbuffer(size)
            self._depth[size] = rb
        return rb

    def map_for(self, view: MapView) -> _Map:
        """The rendered map of ``view`` (rendered now unless resident)."""
        key = view.key()
        m = self._maps.get(key)
        if m is not None:
            self._maps.move_to_end(key)
            self.stats["maps_reused"] += 1
            return m
        while len(self._maps) >= self.desc.max_resident:
            self._maps.popitem(last=False)[1].release()
        t0 = time.perf_counter()
        size = view.atlas_size
        tex = self.ctx.texture(size, 2, dtype="f4")
        try:
            tex.filter = (self.ctx.NEAREST, self.ctx.NEAREST)
            fbo = self.ctx.framebuffer([tex], self._depth_for(size))
        except Exception:
            tex.release()
            raise
        m = _Map(view, tex, fbo)
        try:
            self._render(m)
        except Exception:
            m.release()
            raise
        self._maps[key] = m
        self.stats["maps_rendered"] += 1
        self.stats["faces_rendered"] += view.faces
        self.stats["render_s"] += time.perf_counter() - t0
        return m

    def _render(self, m: _Map) -> None:
        import moderngl

        view, ctx, prog = m.view, self.ctx, self._render_prog
        mask = None
        prev_viewport = ctx.viewport
        m.framebuffer.use()
        m.framebuffer.clear(FAR_VALUE, -1.0, 0.0, 0.0, depth=1.0)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.disable(moderngl.CULL_FACE)  # shadows are cast by both sides
        try:
            if view.blockers:
                mask = ctx.buffer(view.blockers)
                mask.bind_to_storage_buffer(0)
            else:
                self._no_mask.bind_to_storage_buffer(0)
            _set(prog, "u_use_blockers", 1 if view.blockers else 0)
            _set(prog, "u_ortho", 1 if view.kind == KIND_ORTHO else 0)
            _set(prog, "u_origin", view.origin)
            _set(prog, "u_tan_half", view.tan_half)
            _set(prog, "u_half", view.half_extent)
            _set(prog, "u_near", view.near)
            _set(prog, "u_far", view.far)
            r = view.resolution
            for f, slot in enumerate(view.slots):
                if slot < 0 or self.desc.triangles == 0:
                    continue
                rot = np.asarray(view.rotations[f], np.float32)
                prog["u_rot"].write(np.ascontiguousarray(rot.T).tobytes())  # column-major
                ctx.viewport = ((slot % 3) * r, (slot // 3) * r, r, r)
                self._vao.render(moderngl.TRIANGLES)
        finally:
            if mask is not None:
                mask.release()
            ctx.disable(moderngl.DEPTH_TEST)
            ctx.viewport = prev_viewport

    def read_map(self, view: MapView) -> np.ndarray:
        """A light's atlas as ``(H, W, 2)`` float32: distance and object id (-1: none).

        Row 0 is the bottom row (GL order).  For tests and tools.
        """
        m = self.map_for(view)
        w, h = view.atlas_size
        return np.frombuffer(m.texture.read(), np.float32).reshape(h, w, 2).copy()

    # ------------------------------------------------------------------ lookups

    def _lookup_program(self, module: GlslLightModule, kind: int):
        key = f"{kind}:{module.source}"
        prog = self._programs.get(key)
        if prog is None:
            prog = self.ctx.compute_shader(lookup_source(module, kind, self.local_size))
            self._programs[key] = prog
        return prog

    def _resident_points(self, name: str, a: np.ndarray):
        entry = self._points.get(name)
        if entry is not None and entry[0]() is a:
            return entry[1]
        if entry is not None:
            entry[1].release()
        buf = self.ctx.buffer(np.ascontiguousarray(a, np.float32).tobytes() or b"\0" * 12)
        self._points[name] = (weakref.ref(a), buf)
        return buf

    def visibility(self, light: Any, instance: Any, points: dict,
                   receive: np.ndarray | None = None, idx: np.ndarray | None = None
                   ) -> np.ndarray | None:
        """Visibility ``(k, instance.samples)`` float32 of one light at shading points.

        ``light``: the snapshot ``Light`` (type, ``cast_shadow``, ``blockers``);
        ``instance``: its ``LightInstance`` (program, parameters, samples);
        ``points``: ``{"P": (n, 3), "Ng": (n, 3)}`` (``shade.shading_points``, float32;
        kept on the GPU while the same arrays are passed); ``receive``: bool ``(n,)``,
        which points the light reaches (light linking; None: all); ``idx``: the rows
        to evaluate (a coarse level's samples), None for all ``n``.  ``k`` is
        ``len(idx)`` or ``n``.  Returns None when the light casts no shadow and
        reaches every point (the ray tracer's convention: fully visible); a light
        with ``cast_shadow`` off gets no map.
        """
        P, Ng = points.get("P"), points.get("Ng")
        if P is None or Ng is None:
            raise ShadowMapError(f"light '{light.name}': points must hold 'P' and 'Ng', "
                                 f"got keys {sorted(points)}")
        n = len(P)
        if np.shape(P) != (n, 3) or np.shape(Ng) != (n, 3):
            raise ShadowMapError(f"light '{light.name}': P and Ng must both be (n, 3), got "
                                 f"{np.shape(P)} and {np.shape(Ng)}")
        if receive is not None and np.shape(receive) != (n,):
            raise ShadowMapError(f"light '{light.name}': receive has shape "
                                 f"{np.shape(receive)}, expected ({n},) (one per point)")
        if idx is not None:
            idx = np.asarray(idx)
            if idx.ndim != 1 or (len(idx) and (idx.min() < 0 or idx.max() >= n)):
                raise ShadowMapError(f"light '{light.name}': idx must be a 1-d array of "
                                     f"indices in [0, {n})")
        samples = int(instance.samples)
        if samples < 1:
            raise ShadowMapError(f"light '{light.name}': samples must be >= 1, got {samples}")
        k = n if idx is None else len(idx)
        if not light.cast_shadow:
            if receive is None:
                return None
            r = np.asarray(receive, bool) if idx is None else np.asarray(receive, bool)[idx]
            return np.repeat(r.astype(np.float32)[:, None], samples, axis=1)
        module = generate_light_glsl(instance.program)
        if module.light_type.upper() != light.type:
            raise ShadowMapError(f"light '{light.name}': its light program is "
                                 f"{module.light_type.upper()}, expected {light.type} (the "
                                 f"light's type); maps serve {', '.join(MAP_TYPES)} lights")
        if k * samples >= 2 ** 31:
            raise ShadowMapError(f"light '{light.name}': {k} points x {samples} samples is "
                                 f"too many for one call (expected fewer than 2**31)")
        if k == 0:
            return np.zeros((0, samples), np.float32)
        view = self.view_for(light, instance, points, receive)
        m = self.map_for(view)
        t0 = time.perf_counter()
        params = dict(instance.params)
        size = light_size(light.type, params)
        taps = 1 if size <= 0.0 else max(1, -(-self.taps // samples))
        prog = self._lookup_program(module, view.kind)
        temps: list = []
        try:
            temps.append(self.ctx.buffer(module.pack(params).tobytes()))
            temps[-1].bind_to_storage_buffer(0)
            self._resident_points("P", P).bind_to_storage_buffer(1)
            self._resident_points("Ng", Ng).bind_to_storage_buffer(2)
            if idx is not None:
                temps.append(self.ctx.buffer(idx.astype(np.uint32).tobytes()))
                temps[-1].bind_to_storage_buffer(3)
            else:
                self._no_mask.bind_to_storage_buffer(3)
            if receive is not None:
                temps.append(self.ctx.buffer(np.asarray(receive, bool).astype(np.uint32)
                                             .tobytes()))
                temps[-1].bind_to_storage_buffer(4)
            else:
                self._no_mask.bind_to_storage_buffer(4)
            out = self.ctx.buffer(reserve=4 * k * samples)
            temps.append(out)
            out.bind_to_storage_buffer(5)
            m.texture.use(location=0)
            self._set_lookup(prog, view, samples, taps, size, idx is not None,
                             receive is not None, params, light.type)
            step = MAX_GROUPS * self.local_size
            total = k * samples
            _set(prog, "u_total", total)
            for first in range(0, total, step):
                _set(prog, "u_first", first)
                count = min(step, total - first)
                prog.run(group_x=(count + self.local_size - 1) // self.local_size)
            vis = np.frombuffer(out.read(), np.float32).reshape(k, samples).copy()
        finally:
            for b in temps:
                b.release()
        self.stats["lookups"] += 1
        self.stats["lookup_s"] += time.perf_counter() - t0
        return vis

    def _set_lookup(self, prog, view: MapView, samples: int, taps: int, size: float,
                    use_index: bool, use_receivers: bool, params: dict,
                    light_type: str) -> None:
        _set(prog, "u_map", 0)
        _set(prog, "u_samples", samples)
        _set(prog, "u_use_index", 1 if use_index else 0)
        _set(prog, "u_use_receivers", 1 if use_receivers else 0)
        _set(prog, "u_origin", view.origin)
        basis = np.asarray(view.basis, np.float32)
        if prog.get("u_basis", None) is not None:
            prog["u_basis"].write(np.ascontiguousarray(basis.T).tobytes())
        if prog.get("u_rot", None) is not None:
            rots = np.stack([np.asarray(r, np.float32).T for r in view.rotations])
            prog["u_rot"].write(np.ascontiguousarray(rots).tobytes())
        if prog.get("u_slot", None) is not None:
            prog["u_slot"].write(np.asarray(view.slots, np.int32).tobytes())
        _set(prog, "u_res", view.resolution)
        _set(prog, "u_near", view.near)
        _set(prog, "u_tan_half", view.tan_half)
        _set(prog, "u_half", view.half_extent)
        _set(prog, "u_axis", tuple(float(x) for x in view.basis[2]))
        _set(prog, "u_taps", taps)
        _set(prog, "u_stratum", 1.0 / math.sqrt(samples))
        _set(prog, "u_max_steps", self.max_steps if size > 0.0 else 0)
        # The march stops short of the light point by march_gap of the light's size
        # (sun: unused; its march ends at the map's top plane).
        extent = size if light_type != "SUN" else 0.0
        _set(prog, "u_march_gap", max(self.bias["march_gap"] * extent, 2.0 * view.near))
        _set(prog, "u_normal_offset", self.bias["normal_offset"])
        _set(prog, "u_depth_bias", self.bias["depth_bias"])
        _set(prog, "u_slope_bias", self.bias["slope_bias"])
        _set(prog, "u_max_slope", self.bias["max_slope"])


_set = set_uniform  # unused uniforms are optimised away
