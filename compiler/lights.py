"""Light shaders as IR: Blender's point, spot, area and sun lights (Cycles conventions).

A light program maps its parameters (``param(kind="light")``, all dynamic), the shading
position ``geom("P")`` and the sample's random numbers ``light_sample()`` to
:data:`ir.LIGHT_OUTPUTS`: the unit direction ``L`` toward the sampled point, the
``radiance`` arriving from it divided by the sample pdf (so that
``BSDF * cos * radiance`` averaged over samples estimates the reflected light), the
``distance`` and the light's diffuse/specular factors.  Light programs are not split
(they are dynamic); both backends translate them directly, and the GLSL backend emits
one ``light_<type>`` function per program.

Conventions (Cycles, ``scene/light.cpp`` and ``kernel/light/*.h``): strength is
``color * energy * 2**exposure`` (W, or W/m^2 for suns).  Point and spot lights are
spheres of radiance ``strength / (4 pi^2 r^2)`` sampled uniformly in the visible cone, so
that ``r -> 0`` gives ``strength / (4 pi d^2)`` (used exactly when ``radius == 0``); with
Blender's soft falloff (the default) they are disks of that radiance facing the shading
point instead.
Spots multiply by ``smoothstep((cos - cos(size/2)) / ((1 - cos(size/2)) * blend))``.
Area lights are one-sided rectangles or ellipses emitting along the light's -Z with
radiance ``strength / (pi A)`` when normalized (measured against Cycles 5.0: a diffuse
plane under a square area light matches to 0.1%; ``strength / 4`` would be pi/4 dark),
sampled by area through a bilinear warp toward where they shine brightest on the shading
point (:func:`area_light`).  Suns give ``strength * 2 / (1 + cos(angle/2))`` over a
uniformly sampled cone (exactly ``strength`` for a zero angle).  Sample ``(0.5, 0.5)``,
the first of the runtime's R2 sequence, is the centre of point, spot and sun lights (an
area light's warp moves it toward the brighter corners).  Not modelled: area spread < 180
degrees, non-uniformly scaled spots, shading points inside the light, light node trees.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

import numpy as np

from . import ir
from .backends.numpy_backend import LightInstance
from .blackbody import blackbody_rgb
from .ir import COLOR, FLOAT, VEC3, Node, Program

PI = math.pi


def _p(name: str, t: str, default: Any) -> Node:
    return ir.param(name, t, default, kind="light")


def _strength() -> Node:
    energy = _p("energy", FLOAT, 10.0) * ir.exp2(_p("exposure", FLOAT, 0.0))
    return _p("color", COLOR, (1.0, 1.0, 1.0)) * energy


def _factors() -> dict[str, Node]:
    return {"diffuse_factor": _p("diffuse_factor", FLOAT, 1.0),
            "specular_factor": _p("specular_factor", FLOAT, 1.0)}


def concentric_disk(u: Node) -> tuple[Node, Node]:
    """Shirley-Chiu concentric map of ``u`` in [0,1)^2 to the unit disk (as Cycles)."""
    a = 2.0 * ir.component(u, 0) - 1.0
    b = 2.0 * ir.component(u, 1) - 1.0
    wide = ir.gt(a * a, b * b)
    r = ir.select(wide, a, b)
    phi = ir.select(wide, (PI / 4) * (b / a), PI / 2 - (PI / 4) * (a / b))
    centre = ir.and_(ir.eq(a, 0.0), ir.eq(b, 0.0))
    x = ir.select(centre, ir.const(0.0), r * ir.cos(phi))
    y = ir.select(centre, ir.const(0.0), r * ir.sin(phi))
    return x, y


def orthonormal_basis(n: Node) -> tuple[Node, Node]:
    """Two unit vectors orthogonal to unit ``n`` (Duff et al. 2017, branchless)."""
    nx, ny, nz = (ir.component(n, i) for i in range(3))
    s = ir.select(ir.ge(nz, 0.0), ir.const(1.0), ir.const(-1.0))
    a = -1.0 / (s + nz)
    b = nx * ny * a
    t = ir.vec3(1.0 + s * nx * nx * a, s * b, -s * nx)
    bt = ir.vec3(b, s + ny * ny * a, -ny)
    return t, bt


def sample_cone(axis: Node, one_minus_cos: Node, u: Node) -> Node:
    """Uniform direction in the cone around unit ``axis`` (Cycles' sample_uniform_cone)."""
    x, y = concentric_disk(u)
    r2 = x * x + y * y
    cos_t = 1.0 - r2 * one_minus_cos
    s = ir.sqrt(ir.maximum(one_minus_cos * (2.0 - one_minus_cos * r2), 0.0))
    t, b = orthonormal_basis(axis)
    return ir.normalize(t * (x * s) + b * (y * s) + axis * cos_t)


#: Shortest shading-point-to-light-sample distance (m): a light sample closer than this
#: (a light placed exactly on a surface) is taken at this distance, along ``fallback``,
#: so that 1/d^2 and the direction stay finite (1e9 W at 1e-6 m is ~8e19, far from the
#: float32 limit).
MIN_LIGHT_DISTANCE = 1e-6


def _safe_offset(v: Node, fallback: Node) -> Node:
    """``v``, or ``MIN_LIGHT_DISTANCE`` along the unit ``fallback`` when ``v`` is
    shorter (a zero vector has no direction and 1/|v|^2 no value)."""
    short = ir.lt(ir.dot(v, v), MIN_LIGHT_DISTANCE * MIN_LIGHT_DISTANCE)
    return ir.select(short, fallback * MIN_LIGHT_DISTANCE, v)


def _sphere(P: Node, u: Node, strength: Node
            ) -> tuple[Node, Node, Node, Node, tuple[Node, Node, Node, Node]]:
    """Direction, radiance/pdf and distance of a point/spot light sample, d^2, and the
    light's :data:`ir.MIS_OUTPUTS` (pdf, eval_radiance, eval_pdf, eval_mis).

    Blender's soft falloff (on by default) makes Cycles treat the light as a disk of the
    same radius facing the shading point instead of a sphere (measured: irradiance
    ``strength / (4 pi (d^2 + r^2))`` rather than ``/ (4 pi d^2)``), sampled uniformly
    by area; without it, the sphere's visible cone is sampled uniformly.
    """
    to_light = _safe_offset(_p("location", VEC3, (0.0, 0.0, 0.0)) - P,
                            ir.const((0.0, 0.0, 1.0), VEC3))
    d2 = ir.dot(to_light, to_light)
    d = ir.sqrt(d2)
    axis = to_light / d
    radius = _p("radius", FLOAT, 0.0)
    r2 = radius * radius
    x = ir.minimum(r2 / d2, 0.999999)  # inside the sphere: treat as touching it
    omc = x / (1.0 + ir.sqrt(1.0 - x))  # 1 - cos(half angle), without cancellation
    has_radius = ir.gt(radius, 0.0)
    # Sphere: uniform in the visible cone.
    L_sphere = sample_cone(axis, omc, u)
    rad_sphere = strength * (omc / (2.0 * PI * r2))
    # Disk facing P (soft falloff): uniform by area; radiance/pdf = Le A cos / t^2 with
    # Le = strength / (4 pi^2 r^2) and A = pi r^2.
    dx, dy = concentric_disk(u)
    t_axis, b_axis = orthonormal_basis(axis)
    to_sample = _safe_offset(to_light + (t_axis * dx + b_axis * dy) * radius, axis)
    t2 = ir.dot(to_sample, to_sample)
    t = ir.sqrt(t2)
    L_disk = to_sample / t
    rad_disk = strength * (ir.dot(L_disk, axis) / (4.0 * PI * t2))
    soft = ir.gt(_p("soft_falloff", FLOAT, 1.0), 0.5)
    L = ir.select(has_radius, ir.select(soft, L_disk, L_sphere), axis)
    radiance = ir.select(has_radius, ir.select(soft, rad_disk, rad_sphere),
                         strength * (1.0 / (4.0 * PI * d2)))
    dist = ir.select(ir.and_(has_radius, soft), t, d)
    # Solid-angle pdfs (ir.MIS_OUTPUTS): the disk's area pdf 1 / (pi r^2) times
    # t^2 / cos, the cone's 1 / (2 pi (1 - cos)); a point has none to combine.
    area = PI * ir.maximum(r2, 1e-30)
    pdf = ir.select(soft, t2 / ir.maximum(area * ir.dot(L_disk, axis), 1e-30),
                    1.0 / (2.0 * PI * ir.maximum(omc, 1e-30)))
    # Toward Wi: both shapes show the radiance strength / (4 pi^2 r^2).
    Wi = ir.geom("Wi")
    cos_w = ir.dot(Wi, axis)
    t_disk = ir.dot(to_light, axis) / ir.maximum(cos_w, 1e-30)
    off = Wi * t_disk - to_light
    on_disk = ir.and_(ir.gt(cos_w, 0.0), ir.le(ir.dot(off, off), r2))
    in_cone = ir.ge(cos_w, 1.0 - omc)
    hit = ir.and_(has_radius, ir.select(soft, on_disk, in_cone))
    eval_pdf = ir.select(soft, t_disk * t_disk / ir.maximum(area * cos_w, 1e-30),
                         1.0 / (2.0 * PI * ir.maximum(omc, 1e-30)))
    le = strength * (1.0 / (4.0 * PI * area))
    zero = ir.const((0.0, 0.0, 0.0), COLOR)
    mis = (ir.select(has_radius, pdf, ir.const(0.0)), ir.select(hit, le, zero),
           ir.select(hit, eval_pdf, ir.const(0.0)), _exact_flag(has_radius))
    return L, radiance, dist, d2, mis


#: Margin, in cosine units, by which a light's extent must clear the horizon of a
#: Lambertian receiver (or a spot's cone edge) for its closed-form irradiance to be
#: used: near grazing the two estimators are equal to a few float32 ulps anyway.
EXACT_MARGIN = 1e-4

#: Smallest side of an area light, over its distance, whose polygon irradiance is used.
#: The formula sums four edge terms of size ``side/distance`` to a result of size
#: ``(side/distance)^2``: float32 cancellation is ``~1e-7 distance/side`` relative (3e-6
#: at this span); farther away the sampled estimate has little variance to remove.
EXACT_MIN_SPAN = 0.02


def _sphere_irradiance(P: Node, strength: Node) -> tuple[Node, Node, Node, Node]:
    """A point/spot light's unshadowed Lambertian irradiance at ``P`` about ``geom('N')``
    (before the spot's cone and the diffuse factor), whether it is exact, the unit axis
    toward the light and the sine^2 of the half angle its extent subtends.

    Both of Blender's shapes present a cone of uniform radiance: the disk facing the
    point (soft falloff, ``sin^2 = r^2 / (d^2 + r^2)``) and the sphere (``r^2 / d^2``);
    with the cone wholly above the horizon the irradiance is ``pi Le sin^2 cos``, i.e.
    ``strength cos / (4 pi (d^2 + r^2))`` and ``strength cos / (4 pi d^2)``, what the
    samples average to.  Zero radius is one sample and not worth the ratio."""
    N = ir.geom("N")
    to_light = _safe_offset(_p("location", VEC3, (0.0, 0.0, 0.0)) - P,
                            ir.const((0.0, 0.0, 1.0), VEC3))
    d2 = ir.dot(to_light, to_light)
    axis = to_light / ir.sqrt(d2)
    radius = _p("radius", FLOAT, 0.0)
    r2 = radius * radius
    soft = ir.gt(_p("soft_falloff", FLOAT, 1.0), 0.5)
    spread = ir.select(soft, d2 + r2, d2)
    sin2 = r2 / spread
    cos_n = ir.dot(axis, N)
    E = strength * (ir.maximum(cos_n, 0.0) / (4.0 * PI * spread))
    inside = ir.ge(r2, 0.999999 * d2)  # the sphere's cone is clamped there
    clear = ir.and_(ir.gt(cos_n, EXACT_MARGIN), ir.gt(cos_n * cos_n, sin2 + EXACT_MARGIN))
    exact = ir.and_(ir.and_(ir.gt(radius, 0.0), clear),
                    ir.or_(soft, ir.not_(inside)))
    return E, exact, axis, sin2


def _exact_flag(b: Node) -> Node:
    return ir.select(b, ir.const(1.0), ir.const(0.0))


@lru_cache(maxsize=None)
def point_light() -> Program:
    """Blender's point light (a sphere of radius ``radius``; a point when it is zero)."""
    P, u = ir.geom("P"), ir.light_sample()
    strength = _strength()
    L, radiance, d, _, mis = _sphere(P, u, strength)
    E, exact, _, _ = _sphere_irradiance(P, strength)
    factors = _factors()
    return ir.light_program("POINT", L=L, radiance=radiance, distance=d, **factors,
                            irradiance=(E * factors["diffuse_factor"], _exact_flag(exact)),
                            mis=mis)


@lru_cache(maxsize=None)
def spot_light() -> Program:
    """Blender's spot light: a point light with Cycles' smoothstep cone attenuation."""
    P, u = ir.geom("P"), ir.light_sample()
    strength = _strength()
    L, radiance, d, _, (pdf, le, eval_pdf, mis) = _sphere(P, u, strength)
    direction = _p("direction", VEC3, (0.0, 0.0, -1.0))
    cos_half = ir.cos(0.5 * _p("spot_size", FLOAT, math.radians(45.0)))
    smooth = ir.maximum((1.0 - cos_half) * _p("spot_blend", FLOAT, 0.15), 1e-30)

    def cone(w: Node) -> Node:
        t = ir.saturate((ir.dot(-w, direction) - cos_half) / smooth)
        return t * t * (3.0 - 2.0 * t)

    attenuation = cone(L)
    # Closed form where every sample's attenuation is the same: the light's cone of
    # directions from P wholly inside the spot's full-strength core (1) or outside its
    # cone (0); the blend ring is sampled.  The extremes over the cone of half angle a
    # around the axis at angle b from the spot direction are cos(b -+ a).
    E, exact, axis, sin2 = _sphere_irradiance(P, strength)
    c = ir.dot(-axis, direction)
    sin_b = ir.sqrt(ir.maximum(1.0 - c * c, 0.0))
    cos_a = ir.sqrt(ir.maximum(1.0 - sin2, 0.0))
    sin_a = ir.sqrt(ir.maximum(sin2, 0.0))
    worst = c * cos_a - sin_b * sin_a
    # Within a of the spot's axis (b < a) some sample looks straight down it.
    best = ir.select(ir.gt(c, cos_a), ir.const(1.0), c * cos_a + sin_b * sin_a)
    core = ir.gt(worst, cos_half + smooth + EXACT_MARGIN)
    dark = ir.lt(best, cos_half - EXACT_MARGIN)
    factors = _factors()
    E_spot = ir.select(core, E, ir.const((0.0, 0.0, 0.0), COLOR)) * factors["diffuse_factor"]
    exact_spot = ir.and_(exact, ir.or_(core, dark))
    return ir.light_program("SPOT", L=L, radiance=radiance * attenuation, distance=d,
                            **factors, irradiance=(E_spot, _exact_flag(exact_spot)),
                            mis=(pdf, le * cone(ir.geom("Wi")), eval_pdf, mis))


#: Share of the bilinear warp's density kept uniform, relative to the largest corner
#: weight: the warp follows the corners' ``cos / t^2``, which is 0 at corners behind
#: the shading point's view of the light, and this keeps radiance/pdf bounded there.
BILINEAR_FLOOR = 0.02

#: Uniform weight added to every corner, in units of a cosine (the weights are the
#: corners' ``cos / t^2`` scaled by the nearest corner's ``t^2``, so in [0, 1]).  It
#: bounds what float32 noise in a cosine (~1e-7, different per backend) can move a
#: sample, to a relative ~1e-5 of the weights, so the warp goes over to uniform
#: sampling continuously as a light turns edge-on (at 1e-3 a 1000 m x 1 um light a
#: few cm off the floor differed between GL and numpy by 3e-4 of the image max).
WARP_UNIFORM = 0.005

#: Corner cosines at or below this count as 0: a shading point in the light's plane
#: (cosines that are rounding noise of either sign) samples it exactly uniformly.
WARP_COS_EPSILON = 1e-5


def sample_linear(a: Node, b: Node, u: Node) -> Node:
    """``x`` in [0, 1] with density proportional to ``a (1 - x) + b x`` (``a, b >= 0``,
    not both 0) for a uniform ``u``: the inverse CDF in the form without cancellation,
    ``u (a + b) / (a + sqrt(lerp(a^2, b^2, u)))``."""
    root = ir.sqrt(a * a + (b * b - a * a) * u)
    return ir.clamp(u * (a + b) / ir.maximum(a + root, 1e-30), 0.0, 1.0)  # 0/0 at a = u = 0


def bilinear_warp(w: tuple[Node, Node, Node, Node], u: Node) -> tuple[Node, Node, Node]:
    """``(x, y, pdf)`` in the unit square sampled with density proportional to the
    bilinear interpolation of the corner weights ``w = (w00, w10, w01, w11)`` (corner
    ``ij`` at ``x = i, y = j``): ``x`` from the marginal, then ``y`` given ``x``
    (Hart, Pharr, Mueller et al. 2020, "Practical product sampling by fitting and
    composing warps").  ``pdf`` is the density at the sample (1 for equal weights)."""
    w00, w10, w01, w11 = w
    x = sample_linear(w00 + w01, w10 + w11, ir.component(u, 0))
    c0 = w00 + (w10 - w00) * x
    c1 = w01 + (w11 - w01) * x
    y = sample_linear(c0, c1, ir.component(u, 1))
    density = c0 + (c1 - c0) * y
    return x, y, density * 4.0 / (w00 + w10 + w01 + w11)


def bilinear_pdf(w: tuple[Node, Node, Node, Node], x: Node, y: Node) -> Node:
    """The density :func:`bilinear_warp` samples ``(x, y)`` with."""
    w00, w10, w01, w11 = w
    c0 = w00 + (w10 - w00) * x
    c1 = w01 + (w11 - w01) * x
    return (c0 + (c1 - c0) * y) * 4.0 / (w00 + w10 + w01 + w11)


@lru_cache(maxsize=None)
def area_light() -> Program:
    """Blender's area light (rectangle, or ellipse when ``ellipse`` > 0.5), one-sided.

    Rectangles are sampled by area through a bilinear warp whose corner weights are
    what each corner would give a receiver, ``cos cos' / t^2`` with ``cos'`` the
    receiver's ``|cos|`` about its geometric normal ``geom('Ng')`` (plus
    :data:`BILINEAR_FLOOR` of the largest, and :data:`WARP_UNIFORM` so that an edge-on
    light is sampled uniformly): near a big light radiance/pdf then varies several
    times less than under uniform sampling, at the cost of a few multiplies, and with
    no step whose float32 rounding differs between backends more than plain arithmetic
    does (solid-angle sampling, Cycles' choice, loses that at small or grazing lights).
    The receiver's cosine halved the demo's Key-light noise (16 against 256 samples,
    diffuse part: 0.21 -> 0.09 ``mean_8bit_pct``); its absolute value keeps the warp for
    lobes lit from behind (translucent) and makes the normal's side irrelevant.  Ellipses are
    warped the same way before the concentric disk map (area-preserving), with the
    weights of the points the square's corners map to."""
    P, u = ir.geom("P"), ir.light_sample()
    size = _p("size", FLOAT, 0.25)
    size_y = _p("size_y", FLOAT, 0.25)
    ellipse = ir.gt(_p("ellipse", FLOAT, 0.0), 0.5)
    location = _p("location", VEC3, (0.0, 0.0, 0.0))
    axis_u, axis_v = _p("axis_u", VEC3, (1.0, 0.0, 0.0)), _p("axis_v", VEC3, (0.0, 1.0, 0.0))
    direction = _p("direction", VEC3, (0.0, 0.0, -1.0))
    # The warp acts on the light's unit square: a rectangle's own, or the square the
    # concentric map takes onto an ellipse, whose corners land on its diagonals.
    corner = ir.select(ellipse, ir.const(0.5 * math.sqrt(0.5)), ir.const(0.5))
    half_u, half_v = axis_u * (corner * size), axis_v * (corner * size_y)

    Ng = ir.geom("Ng")

    def cos_and_t2(c: Node) -> tuple[Node, Node]:
        d = P - c
        t2 = ir.maximum(ir.dot(d, d), 1e-30)
        t = ir.sqrt(t2)
        cos = ir.dot(d, direction) / t
        # The receiver's |cos| toward the corner: the product with the light's cosine
        # follows what a diffuse receiver gets from each part of the light (on either
        # side of it: translucent lobes), where the light's cosine alone does not.
        receiver = ir.abs_(ir.dot(d, Ng)) / t
        return ir.maximum(cos - WARP_COS_EPSILON, 0.0) * receiver, t2

    corners = [cos_and_t2(location + su * half_u + sv * half_v)
               for su, sv in ((-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0))]
    nearest = ir.minimum(ir.minimum(corners[0][1], corners[1][1]),
                         ir.minimum(corners[2][1], corners[3][1]))
    # cos cos' / t^2 scaled by the nearest corner's t^2: in [0, 1], no division by
    # its max.
    raw = tuple(cos * (nearest / t2) for cos, t2 in corners)
    top = ir.maximum(ir.maximum(raw[0], raw[1]), ir.maximum(raw[2], raw[3]))
    w = tuple(r + (BILINEAR_FLOOR * top + WARP_UNIFORM) for r in raw)
    wx, wy, pdf = bilinear_warp(w, u)  # type: ignore[arg-type]
    dx, dy = concentric_disk(ir.vec2(wx, wy))
    lx = ir.select(ellipse, dx * (0.5 * size), (wx - 0.5) * size)
    ly = ir.select(ellipse, dy * (0.5 * size_y), (wy - 0.5) * size_y)
    point = location + axis_u * lx + axis_v * ly
    to_light = _safe_offset(point - P, -direction)
    t2 = ir.dot(to_light, to_light)
    t = ir.sqrt(t2)
    L = to_light / t
    cos_l = ir.maximum(-ir.dot(L, direction), 0.0)
    area = size * size_y * ir.select(ellipse, ir.const(PI / 4), ir.const(1.0))
    scale = ir.select(ir.gt(_p("normalize", FLOAT, 1.0), 0.5), ir.const(1.0), area)
    inv_pdf = 1.0 / pdf
    strength = _strength()
    radiance = strength * ((1.0 / PI) * cos_l / t2 * scale * inv_pdf)
    factors = _factors()
    E, exact = _rectangle_irradiance(P, location, half_u, half_v, direction, size, size_y,
                                     ellipse)
    # Radiance is strength / (pi area) when normalized: a zero-area light has none to
    # speak of, and where it is "exact" (behind it) the projected solid angle is 0.
    per_area = ir.select(ir.gt(_p("normalize", FLOAT, 1.0), 0.5),
                         1.0 / ir.maximum(area, 1e-30), ir.const(1.0))
    E = ir.select(exact, strength * ((1.0 / PI) * per_area) * E * factors["diffuse_factor"],
                  ir.const((0.0, 0.0, 0.0), COLOR))
    # For glossy lobes' own samples (rectangles: the warp's density is known anywhere
    # on the light; an ellipse's would need the concentric map inverted).
    pdf_w = pdf * t2 / ir.maximum(cos_l * area, 1e-30)
    mis = ir.and_(ir.not_(ellipse), ir.and_(ir.gt(size, 0.0), ir.gt(size_y, 0.0)))
    Wi = ir.geom("Wi")
    facing = ir.dot(Wi, direction)
    t_hit = ir.dot(location - P, direction) / ir.minimum(facing, -1e-30)
    rel = P + Wi * t_hit - location
    hx = ir.dot(rel, axis_u) / ir.maximum(size, 1e-30) + 0.5
    hy = ir.dot(rel, axis_v) / ir.maximum(size_y, 1e-30) + 0.5
    inside = ir.and_(ir.and_(ir.ge(hx, 0.0), ir.le(hx, 1.0)),
                     ir.and_(ir.ge(hy, 0.0), ir.le(hy, 1.0)))
    hit = ir.and_(ir.and_(mis, ir.lt(facing, 0.0)), ir.and_(ir.gt(t_hit, 0.0), inside))
    eval_pdf = bilinear_pdf(w, hx, hy) * (t_hit * t_hit) / ir.maximum(-facing * area, 1e-30)
    zero = ir.const((0.0, 0.0, 0.0), COLOR)
    eval_radiance = ir.select(hit, strength * ((1.0 / PI) * scale / ir.maximum(area, 1e-30)),
                              zero)
    return ir.light_program("AREA", L=L, radiance=radiance, distance=t, **factors,
                            irradiance=(E, _exact_flag(exact)),
                            mis=(pdf_w, eval_radiance,
                                 ir.select(hit, eval_pdf, ir.const(0.0)), _exact_flag(mis)))


def _edge_term(a: Node, b: Node, cr: Node, N: Node) -> Node:
    """One edge's ``theta n . N`` in Lambert's polygon formula, for the edge from ``a``
    to ``b`` (relative to the shading point) with ``cr = cross(a, b)``; 0 for a
    degenerate edge."""
    s = ir.length(cr)
    theta = ir.atan2(s, ir.dot(a, b))
    return ir.select(ir.gt(s, 0.0), theta * (ir.dot(cr, N) / ir.maximum(s, 1e-30)),
                     ir.const(0.0))


def _rectangle_irradiance(P: Node, location: Node, half_u: Node, half_v: Node,
                          direction: Node, size: Node, size_y: Node,
                          ellipse: Node) -> tuple[Node, Node]:
    """The projected solid angle of a rectangle light about ``geom('N')`` at ``P``
    (Lambert's polygon formula: ``1/2 sum_i theta_i n_i . N`` over the edges of the part
    of the light above the receiver's horizon, ``theta_i`` the angle an edge subtends and
    ``n_i`` the unit normal of the plane through P and the edge), so the irradiance is
    the light's radiance times it, and whether that is exact: the light not edge-on or
    too far (:data:`EXACT_MIN_SPAN`), not an ellipse.  Behind the one-sided light it is
    0, exactly.

    The horizon clips the rectangle (Sutherland-Hodgman, branchless): each edge keeps
    its part above the plane, and the segment of the horizon between the point where the
    boundary leaves it and where it comes back closes the polygon.  The edge planes'
    normals come from ``cross(corner - P, edge)`` and the angles from ``atan2``, each
    accurate to float32 at small angles, where ``acos`` of a dot product is not."""
    N = ir.geom("N")
    corners = [location + half_u * su + half_v * sv
               for su, sv in ((-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0))]
    edges = [half_u * 2.0, half_v * 2.0, half_u * -2.0, half_v * -2.0]
    ds = [c - P for c in corners]
    hs = [ir.dot(d, N) for d in ds]
    up = [ir.gt(h, 0.0) for h in hs]
    zero = ir.const((0.0, 0.0, 0.0), VEC3)
    total = None
    leave, enter = zero, zero
    for i in range(4):
        k = (i + 1) % 4
        d, e = ds[i], edges[i]
        crosses = ir.or_(ir.and_(up[i], ir.not_(up[k])), ir.and_(ir.not_(up[i]), up[k]))
        t = ir.select(crosses, hs[i] / ir.select(crosses, hs[i] - hs[k], ir.const(1.0)),
                      ir.const(0.0))
        t0 = ir.select(up[i], ir.const(0.0), t)
        t1 = ir.select(up[k], ir.const(1.0), t)
        a = d + e * t0
        b = d + e * t1
        # cross(a, b) = (t1 - t0) cross(a, e): no difference of large values.
        term = ir.select(ir.or_(up[i], up[k]), _edge_term(a, b, ir.cross(a, e) * (t1 - t0), N),
                         ir.const(0.0))
        total = term if total is None else total + term
        x = d + e * t  # where the edge crosses the horizon (when it does)
        leave = ir.select(ir.and_(up[i], ir.not_(up[k])), x, leave)
        enter = ir.select(ir.and_(ir.not_(up[i]), up[k]), x, enter)
    total = total + _edge_term(leave, enter, ir.cross(leave, enter), N)
    to_p = P - location
    front = ir.gt(ir.dot(to_p, direction), 0.0)
    span = ir.minimum(size, size_y)
    near = ir.gt(span, EXACT_MIN_SPAN * ir.length(to_p))
    value = ir.select(front, 0.5 * ir.abs_(total), ir.const(0.0))
    exact = ir.and_(ir.not_(ellipse), ir.or_(ir.not_(front), near))
    return value, exact


@lru_cache(maxsize=None)
def sun_light() -> Program:
    """Blender's sun: irradiance ``strength`` from a cone of angular diameter ``angle``."""
    u = ir.light_sample()
    half = 0.5 * _p("angle", FLOAT, math.radians(0.526))
    s = ir.sin(0.5 * half)
    omc = 2.0 * s * s
    axis = -_p("direction", VEC3, (0.0, 0.0, -1.0))
    L = sample_cone(axis, omc, u)
    strength = _strength()
    radiance = strength * (2.0 / (1.0 + ir.cos(half)))
    # A cone of uniform radiance above the horizon gives pi Le sin^2 cos: ``strength cos``.
    cos_n = ir.dot(axis, ir.geom("N"))
    sin_h = ir.sin(half)
    exact = ir.and_(ir.gt(half, 0.0), ir.and_(ir.gt(cos_n, EXACT_MARGIN),
                                             ir.gt(cos_n * cos_n, sin_h * sin_h + EXACT_MARGIN)))
    factors = _factors()
    E = strength * (ir.maximum(cos_n, 0.0) * factors["diffuse_factor"])
    return ir.light_program("SUN", L=L, radiance=radiance, distance=ir.const(1e30),
                            **factors, irradiance=(E, _exact_flag(exact)))


#: Share of a world light's samples spread uniformly over the sphere; the rest are
#: cosine-distributed about the shading sample's geometric normal (facing the viewer).
#: Uniform alone wastes half the samples below a surface and weighs the rest by cos.
#: The uniform share keeps every direction sampled (translucent and refractive lobes,
#: bumped normals past the geometric horizon: they get 1.2 of 16 samples, 8 before),
#: and the estimate stays unbiased (one-sample mixture: the radiance is divided by the
#: mixture's pdf).  A white Lambertian's 16-sample estimate under a white world
#: (``test_world_light_samples_about_the_normal_without_bias``), standard deviation
#: over its mean, facing up / down / +x / tilted: 0.088 / 0.092 / 0.054 / 0.074 at
#: 0.15, 0.066 / 0.072 / 0.057 / 0.062 at 0.1, 0.108 / 0.098 / 0.039 / 0.084 at 0.2,
#: 0.117 / 0.075 / 0.067 / 0.083 at 0.3; uniform 0.207 / 0.207 / 0.068 / 0.171.
WORLD_UNIFORM_SHARE = 0.15
#: The frame of the cosine-distributed directions is built from the normal and this
#: fixed direction: it turns with the normal everywhere except near this axis (no
#: modelled surface faces it; Duff's basis flips between hemispheres at z = 0, on every
#: wall), where :data:`WORLD_FRAME_SPARE` takes over.
WORLD_FRAME_AXIS = (0.2672612419124244, 0.5345224838248488, 0.8017837257372732)
WORLD_FRAME_SPARE = (0.8017837257372732, -0.2672612419124244, -0.5345224838248488)


@lru_cache(maxsize=None)
def world_light() -> Program:
    """A uniform world (Cycles' background light) of radiance ``color``.

    Directions: with probability :data:`WORLD_UNIFORM_SHARE` uniform over the sphere,
    else cosine-distributed about ``geom('Ng')`` (the shading sample's geometric normal
    facing the viewer; the runtime, the reference and the shadow rays pass the same
    one); ``radiance`` is the colour over the mixture's pdf.  Directions below a
    surface add nothing through the closures' cosine.  Its Lambertian irradiance is
    ``pi color`` about any normal, exact: the open sky of a receiver has no noise left,
    only the visible share of its samples (ambient occlusion) does."""
    u = ir.light_sample()
    n = ir.normalize(ir.geom("Ng"))
    share = WORLD_UNIFORM_SHARE
    u0, u1 = ir.component(u, 0), ir.component(u, 1)
    phi = (2.0 * PI) * u1
    cphi, sphi = ir.cos(phi), ir.sin(phi)
    uniform = ir.lt(u0, share)
    # Uniform over the sphere from u0 / share.
    z = 1.0 - 2.0 * (u0 * (1.0 / share))
    r = ir.sqrt(ir.maximum(1.0 - z * z, 0.0))
    Lu = ir.vec3(r * cphi, r * sphi, z)
    # Cosine-distributed about n from (u0 - share) / (1 - share).
    c = ir.maximum((u0 - share) * (1.0 / (1.0 - share)), 0.0)
    rc = ir.sqrt(c)
    c1 = ir.cross(ir.const(WORLD_FRAME_AXIS), n)
    t = ir.normalize(ir.select(ir.lt(ir.dot(c1, c1), 1e-4), ir.cross(
        ir.const(WORLD_FRAME_SPARE), n), c1))
    b = ir.cross(n, t)
    Lc = ir.normalize(t * (rc * cphi) + b * (rc * sphi) + n * ir.sqrt(ir.maximum(1.0 - c, 0.0)))
    L = ir.select(uniform, Lu, Lc)
    pdf = (1.0 - share) / PI * ir.maximum(ir.dot(L, n), 0.0) + share / (4.0 * PI)
    color = _p("color", COLOR, (0.0, 0.0, 0.0))
    radiance = color / pdf
    factors = _factors()
    # Unshadowed, a uniform world gives any normal pi * color: exact everywhere, so the
    # Lambertian lobes keep only the sampled share of it that is visible.
    E = color * (PI * factors["diffuse_factor"])
    # No evaluation for glossy lobes' own samples (ir.MIS_OUTPUTS): their visibility is
    # the light samples' mean, which for the world is an ambient occlusion, not what
    # one direction sees (the demo's glazed vase mirrored the sky where a wall is:
    # level 3 against Cycles 0.270 -> 0.284, at 256 samples too).
    return ir.light_program("WORLD", L=L, radiance=radiance, distance=ir.const(1e30),
                            **factors, irradiance=(E, ir.const(1.0)))


LIGHT_BUILDERS = {"POINT": point_light, "SPOT": spot_light, "AREA": area_light,
                  "SUN": sun_light, "WORLD": world_light}


def light_program_for(light_type: str) -> Program:
    """The light program of a Blender light type (``POINT``, ``SPOT``, ``AREA``, ``SUN``)."""
    try:
        return LIGHT_BUILDERS[light_type]()
    except KeyError:
        raise ir.IRError(f"unsupported light type '{light_type}'") from None


def emitted_color(light: Any) -> tuple[float, float, float]:
    """The light's colour as it emits: ``color``, times ``temperature_color`` when
    ``use_temperature`` is on (Blender 4.x+).

    ``temperature_color`` is what Blender computed for ``temperature`` (the exporter
    copies it; the USD importer computes it): :func:`compiler.blackbody.blackbody_rgb`,
    the fit Cycles uses.  A light without one gets that function of its temperature.
    """
    c = tuple(float(x) for x in light.color)
    if getattr(light, "use_temperature", False):
        t = getattr(light, "temperature_color", None)
        if t is None:
            t = blackbody_rgb(float(getattr(light, "temperature", 6500.0)))
        c = tuple(a * float(b) for a, b in zip(c, t))
    return c  # type: ignore[return-value]


def area_size_y(light: Any) -> float:
    """An area light's second side before scaling: ``size`` for the square and disk
    shapes, ``size_y`` for the rectangle and ellipse."""
    return float(light.size if light.shape in ("SQUARE", "DISK") else light.size_y)


def light_params(light: Any) -> dict[str, Any]:
    """Parameter values of a :class:`compiler.scene.Light` for its light program."""
    m = np.asarray(light.matrix_world, dtype=np.float64)
    values: dict[str, Any] = {
        "color": emitted_color(light), "energy": float(light.energy),
        "exposure": float(getattr(light, "exposure", 0.0)),
        "diffuse_factor": float(light.diffuse_factor),
        "specular_factor": float(light.specular_factor),
    }
    if light.type != "SUN":
        values["location"] = tuple(float(v) for v in m[:3, 3])
    if light.type != "POINT":
        values["direction"] = tuple(float(v) for v in light.direction)
    if light.type in ("POINT", "SPOT"):
        values["radius"] = float(light.radius)
        values["soft_falloff"] = 1.0 if getattr(light, "use_soft_falloff", True) else 0.0
    if light.type == "SPOT":
        values["spot_size"] = float(light.spot_size)
        values["spot_blend"] = float(light.spot_blend)
    if light.type == "AREA":
        su, sv = np.linalg.norm(m[:3, 0]), np.linalg.norm(m[:3, 1])
        values.update(
            axis_u=tuple(m[:3, 0] / max(su, 1e-30)), axis_v=tuple(m[:3, 1] / max(sv, 1e-30)),
            size=float(light.size) * su,
            size_y=area_size_y(light) * sv,
            ellipse=1.0 if light.shape in ("DISK", "ELLIPSE") else 0.0,
            normalize=1.0 if getattr(light, "normalize", True) else 0.0)
    if light.type == "SUN":
        values["angle"] = float(light.angle)
    return values


#: Samples over the shape of a light that has one (an area light, a point or spot light
#: of non-zero radius, a sun of non-zero angle): its soft shadows and shaped highlights
#: need them.  A light without an extent is exact with one.  Until 2026-12-21 only area
#: lights had 16: a 0.25 m point light's penumbra was one random sample per shading
#: sample (the bundled demo at 160x90 against Cycles, p99 4.71 -> 3.14 % 8-bit).  The
#: adaptive shadow rule (``bake.shadow_sampling``) traces all 16 only in penumbrae.
SOFT_LIGHT_SAMPLES = 16

#: The command line's and the add-on's words for the default (one home for its help).
LIGHT_SAMPLES_HELP = (f"samples over each light's shape (default: {SOFT_LIGHT_SAMPLES} for "
                      f"a light with a size, radius or angle, 1 for one without)")


def light_extent(light: Any) -> float:
    """What makes a light soft: an area light's larger side, a point or spot light's
    radius (m), a sun's angular diameter (radians); 0 for a light without extent."""
    if light.type == "AREA":
        return max(float(light.size), area_size_y(light))
    if light.type == "SUN":
        return float(light.angle)
    return float(light.radius)


def default_light_samples(light: Any) -> int:
    """Samples over ``light``'s shape unless told otherwise (:data:`SOFT_LIGHT_SAMPLES`
    for a light with an extent, else 1)."""
    return SOFT_LIGHT_SAMPLES if light_extent(light) > 0 else 1


def light_instance(light: Any, samples: int | None = None) -> LightInstance:
    """A snapshot light as a :class:`LightInstance` with ``samples`` over its shape
    (None: :func:`default_light_samples`)."""
    n = samples if samples is not None else default_light_samples(light)
    return LightInstance(light_program_for(light.type), light_params(light), n, light.name)
