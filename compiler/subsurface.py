"""The Christensen-Burley subsurface profile as Cycles evaluates it (issue #16).

One home for the profile's constants and its two twins: :func:`burley_d` and
:func:`disk_weight` (numpy, the executable definition) and :data:`BURLEY_GLSL` (the same
arithmetic as GLSL functions, used by ``runtime/translucency.py``).

What Cycles does (read in ``kernel/closure/bssrdf.h``, ``kernel/svm/closure.h`` and
``kernel/integrator/subsurface_disk.h``; behaviour only):

* the Principled BSDF's subsurface lobe takes the diffuse slot: its weight is
  ``layer weight * Subsurface Weight * base colour`` (the diffuse lobe keeps
  ``1 - Subsurface Weight``), beneath the specular, coat and sheen layers, which are
  unchanged; its per-channel radius is ``Subsurface Radius * Subsurface Scale`` and its
  albedo the base colour;
* Burley setup (``bssrdf_setup_radius``): ``d = radius / (4 pi)`` per channel, the
  radius scaled to look like the older cubic/gaussian radii.  The albedo fit of
  Christensen and Burley (``bssrdf_burley_fitting``, ``d = l / s(A)``) is still in the
  sources but no longer called for the Burley method (measured: a 5 cm slab of albedo
  0.35 and radius 0.042 lets red through in Cycles 5.0, which ``16 l / s`` would cut);
* the radial profile ``(exp(-r/d) + exp(-r/(3d))) / (4 d)`` integrates to 1 over
  ``r``; it is truncated at ``r = 16 d`` and sampled with the truncated CDF, so a flat,
  uniformly lit surface returns exactly ``weight * E / pi`` (measured: a Burley plane
  and a diffuse plane under a sun agree to 1e-4 away from a shadow edge);
* the exit point is found on the *same object* by probe rays through a disk around the
  entry's geometric normal or one of its tangents (probabilities 1/2, 1/4, 1/4; power
  heuristic over ``pick |cos(axis, hit Ng)|``); the profile is evaluated at the real
  distance ``r`` but divided by the pdf of the *disk* radius (averaged over channels),
  and a probe only reaches ``16 d`` of the channel it sampled.  On the entry's own
  surface that is the area profile ``R(r) = (exp(-r/d) + exp(-r/(3d))) / (8 pi d r)``;
  behind a thin part it is much more (``translucency.disk_mis_factor``,
  :func:`channel_reach`; measured against Cycles on slabs: the fidelity test);
* at the exit point a Lambert BSDF of weight 1 and the exit point's normal is lit by
  the lights (direct light), so the exit radiance is ``E(x_i) / pi``;
* ``max_bounces = 0`` keeps the subsurface step (it is not a bounce): measured with
  Cycles 5.0 (the slabs of ``tests/fidelity/test_subsurface_vs_cycles.py``);
* a channel with radius below ``BSSRDF_MIN_RADIUS`` becomes diffuse;
* the random-walk methods are a different model: they fall back to this profile with a
  diagnostic.

Here each irradiance point (or hierarchy node) stands for a disk of its area ``A`` at
distance ``r`` from the shading point; its weight is the profile integrated over that
disk (:func:`disk_weight`, ring by ring against the radial CDF), so a point much
larger than ``d`` (a thin radius) still returns the local irradiance instead of the
singular ``R(r) A``.
"""

from __future__ import annotations

import math

import numpy as np

#: Cycles' truncation of the profile, in units of ``d``, and its CDF there.
BURLEY_TRUNCATE = 16.0
BURLEY_TRUNCATE_CDF = 1.0 - 0.25 * math.exp(-16.0) - 0.75 * math.exp(-16.0 / 3.0)
#: Below this per-channel radius Cycles shades the channel as diffuse.
BSSRDF_MIN_RADIUS = 1e-8
#: ``d`` used for a channel below :data:`BSSRDF_MIN_RADIUS`: tiny against any point's
#: disk, so its weight is the local irradiance (diffuse), as Cycles.
D_DIFFUSE = 1e-9
#: The methods Cycles names; every one is evaluated with the Burley profile.
METHODS = ("BURLEY", "RANDOM_WALK", "RANDOM_WALK_SKIN")


def burley_d(radius: np.ndarray) -> np.ndarray:
    """Per channel, the profile's shape parameter ``d = radius / (4 pi)``.

    ``radius``: Subsurface Radius x Scale; channels below :data:`BSSRDF_MIN_RADIUS` get
    :data:`D_DIFFUSE` (diffuse, as Cycles)."""
    r = np.asarray(radius, dtype=np.float64)
    d = r * (0.25 / math.pi)
    return np.where(r < BSSRDF_MIN_RADIUS, D_DIFFUSE, d)


#: The profile's share beyond the truncation radius, before renormalising.
_TAIL = 0.25 * math.exp(-BURLEY_TRUNCATE) + 0.75 * math.exp(-BURLEY_TRUNCATE / 3.0)


def radial_tail(x: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Share of the (truncated, renormalised) profile beyond distance ``x``: ``1 - F``,
    computed directly so that differences far out keep their precision (float32)."""
    x = np.minimum(np.asarray(x, dtype=np.float64), BURLEY_TRUNCATE * d)
    e = np.exp(-x / (3.0 * d))
    return (0.25 * e * e * e + 0.75 * e - _TAIL) / BURLEY_TRUNCATE_CDF


def radial_cdf(x: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Share of the (truncated, renormalised) profile within distance ``x`` of its centre,
    computed directly (``expm1``) so that it keeps its precision near the centre."""
    x = np.minimum(np.asarray(x, dtype=np.float64), BURLEY_TRUNCATE * d)
    return (-0.25 * np.expm1(-x / d) - 0.75 * np.expm1(-x / (3.0 * d))) / BURLEY_TRUNCATE_CDF


def ring_share(t0: np.ndarray, t1: np.ndarray, d: np.ndarray) -> np.ndarray:
    """The profile's share between distances ``t0 < t1``: from the CDF near the centre,
    from the tail far out (each where it has its precision in float32)."""
    near = radial_cdf(t1, d) < 0.5
    return np.where(near, radial_cdf(t1, d) - radial_cdf(t0, d),
                    radial_tail(t0, d) - radial_tail(t1, d))


def area_profile(r: np.ndarray, d: np.ndarray) -> np.ndarray:
    """The area density ``R(r)`` (1/m^2) of the truncated profile; integrates to 1."""
    r = np.asarray(r, dtype=np.float64)
    e = np.exp(-r / (3.0 * d))
    val = (e * e * e + e) / (8.0 * math.pi * d * np.maximum(r, 1e-30)) / BURLEY_TRUNCATE_CDF
    return np.where(r < BURLEY_TRUNCATE * d, val, 0.0)


#: Rings the disk weight splits the disk's distance range into.
DISK_RINGS = 8


def disk_weight(r: np.ndarray, area: np.ndarray, d: np.ndarray,
                rings: int = DISK_RINGS) -> np.ndarray:
    """The profile integrated over a disk of ``area`` whose centre is ``r`` away.

    With ``rho`` the disk's radius, a circle of radius ``t`` around the shading point
    lies inside the disk for the share ``acos((t^2 + r^2 - rho^2) / (2 t r)) / pi`` when
    ``|r - rho| < t < r + rho`` (all of it for ``t < rho - r``).  The weight is
    ``F(rho - r)`` (when the disk covers the point) plus that share integrated against
    the radial CDF ``F`` over ``rings`` (:data:`DISK_RINGS`) equal rings, each at its
    mid-radius share: exact for any ``d``, however small or large against the disk.
    Broadcasts; ``d`` per channel (last axis) when ``r`` and ``area`` carry one.
    """
    r = np.asarray(r, dtype=np.float64)
    rho = np.sqrt(np.asarray(area, dtype=np.float64) / math.pi)
    t0, t1 = np.abs(r - rho), r + rho
    out = np.where(r < rho, radial_cdf(np.maximum(rho - r, 0.0), d), 0.0)
    step = (t1 - t0) / rings
    for k in range(rings):
        tm = t0 + (k + 0.5) * step
        cos_a = (tm * tm + r * r - rho * rho) / np.maximum(2.0 * tm * r, 1e-300)
        share = np.arccos(np.clip(cos_a, -1.0, 1.0)) / math.pi
        out = out + share * ring_share(t0 + k * step, t0 + (k + 1) * step, d)
    return out


def channel_reach(s: np.ndarray, r: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Cycles' share of disk samples whose probe ray reaches a hit ``r`` away when its
    disk radius is ``s`` (one factor for all channels).

    Cycles picks a channel, samples the disk radius from its profile and probes along
    the axis only ``sqrt((16 d)^2 - s^2)`` deep, so a hit is found only by the channels
    with ``r < 16 d``; the estimate divides by the mean pdf of all channels.  So the
    kernel carries ``sum over reaching channels of pdf(s) / sum over all of pdf(s)``:
    1 on the entry's own surface, less behind a part thicker than a channel's reach.
    ``d``: (..., 3); ``s``, ``r``: (...)."""
    s = np.asarray(s, dtype=np.float64)[..., None]
    r = np.asarray(r, dtype=np.float64)[..., None]
    e = np.exp(-s / (3.0 * d))
    pdf = np.where(s < BURLEY_TRUNCATE * d, (e * e * e + e) / (4.0 * d), 0.0)
    total = pdf.sum(axis=-1)
    reach = np.where(r < BURLEY_TRUNCATE * d, pdf, 0.0).sum(axis=-1)
    return np.where(total > 0, reach / np.maximum(total, 1e-300), 1.0)


#: The GLSL twin of :func:`burley_d` and :func:`disk_weight` (float32 arithmetic; the
#: constants are this module's).
BURLEY_GLSL = f"""
const float BURLEY_TRUNCATE = {BURLEY_TRUNCATE:.1f};
const float BURLEY_INV_CDF = {1.0 / BURLEY_TRUNCATE_CDF:.9f};
const float BSSRDF_MIN_RADIUS = {BSSRDF_MIN_RADIUS:.1e};
const float D_DIFFUSE = {D_DIFFUSE:.1e};
uniform int u_disk_rings;  // rings of burley_disk_weight (disk_weight's ``rings``)

vec3 burley_d(vec3 radius) {{
    vec3 d = radius * {0.25 / math.pi:.9f};
    return mix(d, vec3(D_DIFFUSE), lessThan(radius, vec3(BSSRDF_MIN_RADIUS)));
}}

float burley_reach(float s, float r, vec3 d) {{
    vec3 e = exp(-vec3(s) / (3.0 * d));
    vec3 pdf = mix(vec3(0.0), (e * e * e + e) / (4.0 * d),
                   lessThan(vec3(s), BURLEY_TRUNCATE * d));
    float total = pdf.x + pdf.y + pdf.z;
    vec3 hit = mix(vec3(0.0), pdf, lessThan(vec3(r), BURLEY_TRUNCATE * d));
    return total > 0.0 ? (hit.x + hit.y + hit.z) / total : 1.0;
}}

vec3 burley_expm1(vec3 a, vec3 e) {{
    // exp(a) - 1 from e = exp(a) without the cancellation near 0 (a <= 0 here).
    vec3 series = a * (1.0 + a * (0.5 + a * (1.0 / 6.0 + a * (1.0 / 24.0))));
    return mix(e - 1.0, series, lessThan(abs(a), vec3(1e-2)));
}}

// The radial CDF and the tail 1 - CDF at x, from one pair of exponentials.
void burley_at(float x, vec3 d, out vec3 cdf, out vec3 tail) {{
    vec3 xc = min(vec3(x), BURLEY_TRUNCATE * d);
    vec3 a1 = -xc / d;
    vec3 a3 = -xc / (3.0 * d);
    vec3 e3 = exp(a3);
    cdf = (-0.25 * burley_expm1(a1, exp(a1)) - 0.75 * burley_expm1(a3, e3)) * BURLEY_INV_CDF;
    tail = (0.25 * e3 * e3 * e3 + 0.75 * e3 - {_TAIL:.9e}) * BURLEY_INV_CDF;
}}

vec3 burley_disk_weight(float r, float area, vec3 d) {{
    float rho = sqrt(area * {1.0 / math.pi:.9f});
    float t0 = abs(r - rho);
    float t1 = r + rho;
    vec3 c_lo, f_lo, c_hi, f_hi;
    // The innermost radius, t0 = rho - r when the disk covers the point (all of the
    // CDF there is inside); then a ring's outer radius is the next one's inner, so each
    // radius is evaluated once.
    burley_at(t0, d, c_lo, f_lo);
    vec3 acc = r < rho ? c_lo : vec3(0.0);
    float step = (t1 - t0) / float(u_disk_rings);
    for (int k = 0; k < u_disk_rings; ++k) {{
        float tm = t0 + (float(k) + 0.5) * step;
        float cos_a = (tm * tm + r * r - rho * rho) / max(2.0 * tm * r, 1e-30);
        float c = clamp(cos_a, -1.0, 1.0);
        float share = atan(sqrt(max(1.0 - c * c, 0.0)), c) * {1.0 / math.pi:.9f};
        burley_at(t0 + float(k + 1) * step, d, c_hi, f_hi);
        // The ring's share of the CDF: a difference of CDFs near the centre, of tails
        // far out (both lose digits the other keeps).
        acc += share * mix(f_lo - f_hi, c_hi - c_lo, lessThan(c_hi, vec3(0.5)));
        c_lo = c_hi;
        f_lo = f_hi;
    }}
    return acc;
}}
"""
