"""Content-adaptive dicing (issue #14): shade more where the static shading has detail.

A fixed shading rate interpolates the cached (static) values of a micro-triangle's three
micro-vertices across it, which blurs whatever is finer than a micro-polygon: checker
edges, texel steps of a ``Closest`` image, mortar joints, small sharp highlights.  The
shading rate stays the coarse floor; :class:`DetailRefiner` decides, per micro-triangle,
whether that interpolation is good enough, and otherwise refines it down to the hit:

* *static detail*: the material's static outputs, evaluated at the micro-triangle's
  corners and centre (display space: :func:`display_signature`), are not linear across
  it: the centre is more than the tolerance away from the corners' mean.  A step
  between corners always moves the centre by at least a third of it; a smooth gradient
  (noise-driven roughness, a ``Linear`` image magnified) does not, and interpolates;
* *glossy*: the highlight on it -- as wide as its narrowest static glossy lobe or the
  smallest light that reaches it, whichever is wider -- is narrower than the spread of
  its reflection directions (shading normals and view directions at the corners), so
  interpolation would smear or miss it.  Such a micro-triangle is diced finer (by a
  power of two up to :data:`GLOSSY_MAX_SPLIT`) and each hit takes the nearest finer
  micro-vertex alone: a highlight is point-sampled, not smeared, and the finer vertices
  are shared by its hits in every pass;
* *contact*: other geometry lies close above it -- a ray from its centre, on the side
  of the surface that faces the viewer, in one of :data:`CONTACT_DIRECTIONS` (low
  elevations all around the normal) meets a shadow caster within
  :data:`CONTACT_REACH` times the micro-triangle's own world-space size (its longest
  edge, from its corners' positions).  Shadows are computed per micro-vertex and
  interpolated, so a contact shadow a micro-polygon or two wide (an object resting on a
  floor, a crate beside a wall) would be blurred and too light.  Such a micro-triangle
  is diced :data:`CONTACT_SPLIT` times finer and each hit takes the nearest finer
  micro-vertex, as a glossy one does.  The probe is the baker's CPU ray tracer (a
  :data:`ContactFn`); a scene with nothing close to anything pays only its rays;
* *light*: one of the bake's lights, on a white diffuse surface with its shadow (its
  first sample, :data:`LightFn`), is not linear across it in display space: a shadow
  edge, a spot's cone edge, a terminator.  The runtime shades and shadows per shading
  sample, so a hard edge between micro-vertices is blurred over a micro-polygon where
  Cycles resolves it per path.  Lights move after the bake: the criterion refines the
  edges the bake's lighting has (what F12 and the first look show), and a moved light's
  edges fall back to the floor rate; it never decides what a sample is worth, only
  where samples are.
  Opt-in (``BakeOptions.light_edges``): without it no light is probed.
  Such a micro-triangle is diced :data:`LIGHT_SPLIT` times finer, nearest vertex.

None holds on flat walls and smooth diffuse objects away from others, which keep the
floor rate.  In a micro-triangle refined for static detail each hit is evaluated too
and *coalesced* (the paper's visibility compression): a hit whose static values agree
with a corner (or the centre) within the tolerance uses that micro-vertex alone, the
corner its interpolation weight favours; only a hit that agrees with none takes the
nearest micro-vertex of its triangle diced :data:`STATIC_SPLIT` times finer.  Every reference
is a point of the dice grid (the hider's keys), so refined hits are shading samples like
any other: each hit's weights still sum to one, a pixel's entries to its coverage, and
the same keys give the same samples in every pass (deterministic; the reference renders
the same samples).  The decision is made once per micro-triangle (cached with its
centre), so all its hits, in every pass, agree; a micro-triangle with several reasons
is counted under the first of :data:`REASONS`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

#: Why a micro-triangle was refined (the order of the codes stored per centre).
REASONS = ("static", "glossy", "contact", "light")
#: The glossy criterion refines where the highlight (the wider of the GGX alpha and the
#: smallest light's angular radius, radians) is narrower than this share of the
#: reflection directions' spread over the micro-triangle.
GLOSSY_SPREAD = 1.0
#: Lobes wider than this (alpha) never trigger the glossy criterion: their highlights
#: span many micro-polygons and interpolate well.
GLOSSY_MAX_ALPHA = 0.25
#: A hit of a micro-triangle with static detail that agrees with none of its corners
#: nor its centre takes the nearest micro-vertex of its triangle diced this many times
#: finer (a noise texture's hits would otherwise each be a shading sample).  Measured on
#: textured (160x90, 16 spp, tolerance 0.02; fixed rate 18.1k samples, 1.87 / 15.7):
#: every such hit its own sample 93.8k, 0.52 / 3.92; split 2: 50.6k, 0.85 / 8.24;
#: split 4: 78.0k, 0.59 / 4.31 (tolerance 0.05: 46.0k, 0.73 / 4.71; 0.1: 36.7k,
#: 0.98 / 5.88).
STATIC_SPLIT = 4
#: A glossy micro-triangle is diced this many times finer at most (a power of two), and
#: each of its hits takes its nearest finer micro-vertex.  Measured on small_lights
#: (160x90, 16 spp; fixed rate 22.6k samples, 1.05 / 27.1): every hit its own sample
#: 59.7k, 0.55 / 8.6; split 4 interpolated 77.6k, 0.57 / 8.2; split 2 interpolated
#: 40.1k, 0.64 / 12.6; nearest vertex at split 2: 35.1k, 0.63 / 11.0, at 4: 50.6k,
#: 0.55 / 8.2; 4 only where the spread is over 5.7 highlight widths (below): 43.7k,
#: 0.57 / 8.2.
GLOSSY_MAX_SPLIT = 4
#: The contact criterion looks this many micro-triangle sizes (longest edge, world
#: space) away from the centre for other geometry.  Measured on the USD stages of
#: ``tests/cli/test_cycles_usd_foreign.py`` (96x54, against 4096 spp; split 2, the
#: directions below): scenegraph (fixed rate 6119 samples, 0.232 / 3.14): reach 2:
#: 8001, 0.178 / 1.96; 3: 9089, 0.163 / 1.57; 4: 9997, 0.164 / 1.57.  lights (5124,
#: 0.633 / 5.49): reach 2: 5793, 0.602 / 4.71; 3: 6270, 0.581 / 4.31; 4: 6749, 0.551 /
#: 4.31.  On the bundled scenes (``bench/detail_bench.py``, 160x90, default bake's
#: samples as a multiple of the fixed rate's, against Cycles 2048 spp): reach 3: basic
#: 1.46x, 0.40 / 3.53, textured 2.13x, 0.95 / 5.49, transparency 1.38x, 0.37 / 2.75,
#: demo 1.77x, 0.51 / 4.71; reach 2: 1.40x, 0.40 / 3.53; 2.08x, 0.97 / 5.88; 1.32x,
#: 0.38 / 3.14; 1.67x, 0.53 / 5.10 (without the criterion: 1.27x, 0.44 / 4.31; 2.02x,
#: 0.98 / 5.88; 1.25x, 0.38 / 2.75; 1.44x, 0.55 / 5.10).
CONTACT_REACH = 3.0
#: A contact micro-triangle is diced this many times finer, each hit taking its
#: nearest finer micro-vertex.  Measured as :data:`CONTACT_REACH` (reach 3): split 4
#: (the static criterion's finer vertex): scenegraph 15787 samples, 0.155 / 1.57;
#: lights 8599, 0.564 / 4.31; split 2: 9089, 0.163 / 1.57 and 6270, 0.581 / 4.31 (reach
#: 2, split 4: 12039, 0.164 / 1.57 and 7089, 0.594 / 4.31).
CONTACT_SPLIT = 2


def _contact_directions(elevations: tuple[float, ...], azimuths: int) -> np.ndarray:
    """Unit directions in the frame (tangent, bitangent, normal): ``azimuths`` evenly
    spaced around the normal at each elevation (radians above the surface)."""
    out = [(np.cos(a) * np.cos(e), np.sin(a) * np.cos(e), np.sin(e))
           for e in elevations
           for a in np.linspace(0.0, 2.0 * np.pi, azimuths, endpoint=False)]
    return np.array(out)


#: The contact probe's directions, (k, 3) in the frame (tangent, bitangent, normal) of
#: the micro-triangle's viewer-facing geometric normal: low elevations all around,
#: where geometry resting on or standing beside the surface is (a shadow straight
#: above is wide, and interpolates).  Measured as :data:`CONTACT_REACH` (reach 3,
#: split 2; scenegraph, lights): 8 at 0.1 rad: 8896 samples, 0.167 / 1.57; 6040, 0.614
#: / 4.71; 8 at 0.2: 8979, 0.169 / 1.96; 6185, 0.585 / 4.31; 16 at 0.1: 9144, 0.159 /
#: 1.57; 6137, 0.568 / 4.31; 8 each at 0.1, 0.35 and 0.8: 9109, 0.161 / 1.57; 6323,
#: 0.551 / 4.31; 8 each at 0.1 and 0.35 (these): 9089, 0.163 / 1.57; 6270, 0.581 /
#: 4.31.  16 rays per new micro-triangle that no other reason refines.
CONTACT_DIRECTIONS = _contact_directions((0.1, 0.35), 8)
#: Micro-triangles probed at once (their rays' arrays are the probe's memory: 16 rays
#: each; all of the demo's at 960x540 at once added 0.55 GB to the bake's peak).
CONTACT_CHUNK = 1 << 15
#: The light criterion refines a micro-triangle where one of the bake's lights, on a
#: white diffuse surface in display space (:data:`LightFn`), is not linear across it:
#: its centre is more than this away from the corners' mean, or its shadow changes
#: between the four points and the lit points show more than this.  Finer than the
#: static tolerance: a light's edge is the sharpest thing in most frames.
LIGHT_TOLERANCE = 0.02
#: A light micro-triangle is diced this many times finer, each hit taking its nearest
#: finer micro-vertex (a shadow or cone edge then steps by a quarter micro-polygon).
LIGHT_SPLIT = 4


@dataclass
class PointValues:
    """What :class:`DetailRefiner` reads at a point (from the baker's static programs).

    ``signature``: (n, C) display-space static values (:func:`display_signature`),
    zero-padded to the scene's widest material; ``group``: (n,) material index;
    ``alpha``: (n,) the narrowest static glossy lobe there (GGX alpha; inf: none);
    ``reflect``: (n, 3) the mirror direction of the view ray about the shading normal;
    ``position``, ``normal``: (n, 3) the world-space point and its geometric normal
    facing the viewer (for the contact criterion; None: no contact criterion);
    ``light``, ``lit``: (n, K) each of the bake's K lights on a white diffuse surface
    there (linear), and whether its first sample reaches the point (for the light
    criterion: :data:`LightFn`; None: no light criterion).
    """

    signature: np.ndarray
    group: np.ndarray
    alpha: np.ndarray
    reflect: np.ndarray
    position: np.ndarray | None = None
    normal: np.ndarray | None = None
    light: np.ndarray | None = None
    lit: np.ndarray | None = None


# values(instance index, triangle, barycentrics) -> PointValues
ValuesFn = Callable[[np.ndarray, np.ndarray, np.ndarray], PointValues]
# points(keys) -> (instance index, triangle, barycentrics) of dice-grid keys
PointsFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]
# contact(P, Ng, D, distance) -> (n,) bool: whether a ray from the surface point P
# (geometric normal Ng, on D's side) along the unit direction D meets a shadow caster
# within distance (the baker's CPU tracer, ``shade.shadow_rays`` origins)
ContactFn = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]
# light(P, N, Ng) -> ((n, K) linear shade of each of the bake's K lights on a white
# diffuse surface at P (shading normal N, geometric normal Ng facing the viewer), first
# light sample, shadowed; (n, K) bool: that sample is unoccluded)
LightFn = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


def display_signature(values: dict[str, np.ndarray], channels: list[tuple[str, str]],
                      width: int) -> np.ndarray:
    """The static values that show, in display space, as an (n, ``width``) array.

    ``channels``: (name, IR type).  Colours are compared after the sRGB transfer
    function on [0, 1] (what the 8-bit metrics and the eye see); other values (scalars:
    roughness, factors, masks; vectors: bumped normals) as they are, clamped to [-1, 1]
    so a huge intermediate cannot dominate (a normal turning by 0.02 rad moves a
    diffuse shade by at most 2 % of its light).
    Geometry (``geom.*``: positions, view vectors) varies smoothly and is interpolated
    exactly enough; its effect on highlights is the glossy criterion's.
    """
    from .. import ir
    from ..metrics import srgb_encode

    cols: list[np.ndarray] = []
    n = None
    for name, typ in channels:
        if name.startswith("geom.") or name not in values:
            continue
        v = np.asarray(values[name], dtype=np.float64)
        n = len(v)
        v = v.reshape(n, -1)
        cols.append(srgb_encode(v) if typ == ir.COLOR else np.clip(v, -1.0, 1.0))
    if n is None:
        n = len(next(iter(values.values()))) if values else 0
    out = np.zeros((n, width))
    if cols:
        sig = np.concatenate(cols, axis=1)[:, :width]
        out[:, :sig.shape[1]] = sig
    return out


class _KeyTable:
    """Sorted int64 keys, each with a row of values computed once (on first sight)."""

    def __init__(self) -> None:
        self.keys = np.zeros(0, np.int64)
        self.rows: dict[str, np.ndarray] = {}

    def missing(self, keys: np.ndarray) -> np.ndarray:
        """The distinct ``keys`` not in the table, sorted."""
        uk = np.unique(keys)
        pos = np.searchsorted(self.keys, uk)
        known = pos < len(self.keys)
        known[known] = self.keys[pos[known]] == uk[known]
        return uk[~known]

    def insert(self, new: np.ndarray, rows: dict[str, np.ndarray]) -> None:
        """Add the sorted, distinct, unknown keys ``new`` with their rows."""
        if not len(new):
            return
        allk = np.concatenate([self.keys, new])
        order = np.argsort(allk, kind="stable")
        self.keys = allk[order]
        if not self.rows:
            self.rows = {k: v[:0] for k, v in rows.items()}
        self.rows = {k: np.concatenate([self.rows[k], v])[order] for k, v in rows.items()}

    def get(self, keys: np.ndarray, names: tuple[str, ...] | None = None
            ) -> dict[str, np.ndarray]:
        """The rows of ``keys`` (all in the table): the columns ``names`` (default all)."""
        pos = np.searchsorted(self.keys, keys)
        return {k: v[pos] for k, v in self.rows.items() if names is None or k in names}


def _srgb_slope(x: np.ndarray) -> np.ndarray:
    """The sRGB transfer function's derivative at linear ``x`` (clamped to [0, 1])."""
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92,
                    (1.055 / 2.4) * np.power(np.maximum(x, 0.0031308), 1.0 / 2.4 - 1.0))


def _light_edges(centre: np.ndarray, centre_lit: np.ndarray, corners: np.ndarray,
                 corners_lit: np.ndarray) -> np.ndarray:
    """Per micro-triangle (``centre`` (m, K) and ``corners`` (m, 3, K) linear shades of
    K lights on a white diffuse surface, ``*_lit`` whether each is unoccluded): whether
    a light is not linear across it (the centre more than :data:`LIGHT_TOLERANCE` from
    the corners' mean: a cone edge, a terminator) or its shadow changes between the
    four points by more than that (an edge crossing near a corner moves the centre by
    only a third of its step).  Differences are measured in display space at the
    micro-triangle's total light (the sRGB slope there): a dim light beside a bright
    one shows little of its edges."""
    if not len(centre):
        return np.zeros(0, bool)
    shade = np.concatenate([corners, centre[:, None]], axis=1)  # (m, 4, K)
    slope = _srgb_slope(shade.sum(axis=2).mean(axis=1))[:, None]  # (m, 1)
    bent = np.abs(centre - corners.mean(axis=1)) * slope > LIGHT_TOLERANCE
    lit = np.concatenate([corners_lit, centre_lit[:, None]], axis=1)
    changes = lit.any(axis=1) & ~lit.all(axis=1)
    step = (shade.max(axis=1) - shade.min(axis=1)) * slope > LIGHT_TOLERANCE
    return (bent | (changes & step)).any(axis=1)


class DetailRefiner:
    """Per-hit refinement of the hider's micro-triangles (see the module docstring).

    ``tolerance``: display-space tolerance (sRGB units of colour, plain units of
    scalars); ``values``: the static values at points; ``points``: grid keys to points;
    ``groups``: number of materials (for the statistics); ``contact``: the ray probe of
    the contact criterion (None: no contact criterion; it also needs the points'
    ``position`` and ``normal`` from ``values``).
    """

    def __init__(self, tolerance: float, values: ValuesFn, points: PointsFn,
                 groups: int, contact: ContactFn | None = None) -> None:
        self.tolerance = float(tolerance)
        self.values = values
        self.points = points
        self.groups = max(int(groups), 1)
        self.contact = contact
        self.probe_rays = 0
        self._corners = _KeyTable()
        self._centres = _KeyTable()
        self.hits_seen = 0
        self.hits_refined = 0
        self.hits_finer = 0
        self.evaluated = 0

    def refine(self, ii: np.ndarray, tt: np.ndarray, bb: np.ndarray, corner_keys: np.ndarray,
               iw: np.ndarray, centre_keys: np.ndarray, finer_keys: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """New (keys, weights), both (h, 3), for hits with micro-triangle corners
        ``corner_keys`` (h, 3) weighted ``iw`` (``centre_keys``: their centres,
        ``finer_keys``: their nearest micro-vertex at :data:`STATIC_SPLIT` times the
        level), and per hit the factor (a power of two, 1: none) by which the hider
        dices its micro-triangle finer.  Static-detail hits refer to one key alone (in
        all three slots, weight 1 on the first); glossy ones keep their keys here: the
        hider dices them ``split`` times finer and gives each its nearest finer
        micro-vertex, and so are contact ones (``split`` :data:`CONTACT_SPLIT`) and
        light ones (:data:`LIGHT_SPLIT`).  Last, per hit, why its micro-triangle is
        refined (0 not, then :data:`REASONS`' order: 1 static, 2 glossy, 3 contact,
        4 light)."""
        h = len(ii)
        self.hits_seen += h
        ones = np.ones(h, np.int64)
        if not h or self.tolerance <= 0:
            return corner_keys, iw, ones, np.zeros(h, np.int64)
        tol = self.tolerance
        # Micro-triangles not seen before, and those of their corners not seen before
        # (a corner is only ever read for a micro-triangle that was new once): one
        # evaluation for both.
        new_m = self._centres.missing(centre_keys)
        if len(new_m):
            uk, first = np.unique(centre_keys, return_index=True)
            at = first[np.searchsorted(uk, new_m)]  # one hit of each new micro-triangle
            new_c = self._corners.missing(corner_keys[at])
            inst, tri, bary = self.points(np.concatenate([new_c, new_m]))
            pv = self.values(inst, tri, bary)
            self.evaluated += len(tri)
            k = len(new_c)
            probe = self.contact is not None and pv.position is not None \
                and pv.normal is not None
            lights = pv.light is not None and pv.lit is not None and pv.light.shape[1] > 0
            self._corners.insert(new_c, {"sig": pv.signature[:k], "alpha": pv.alpha[:k],
                                         "reflect": pv.reflect[:k],
                                         **({"P": pv.position[:k]} if probe else {}),
                                         **({"light": pv.light[:k], "lit": pv.lit[:k]}
                                            if lights else {})})
            # Decided once, from the corners and the centre.
            corners = self._corners.get(corner_keys[at].reshape(-1))
            m = len(at)
            msig = pv.signature[k:]
            cm = corners["sig"].reshape(m, 3, -1).mean(axis=1)
            static = np.abs(msig - cm).max(axis=1) > tol
            refl = corners["reflect"].reshape(m, 3, 3)
            cos = np.min([np.einsum("ij,ij->i", refl[:, a], refl[:, b])
                          for a, b in ((0, 1), (0, 2), (1, 2))], axis=0)
            spread = np.arccos(np.clip(cos, -1.0, 1.0))
            width = np.minimum(corners["alpha"].reshape(m, 3).min(axis=1), pv.alpha[k:])
            ratio = GLOSSY_SPREAD * spread / np.maximum(width, 1e-9)
            glossy = (width < GLOSSY_MAX_ALPHA) & (ratio > 1.0)
            # Finer by the power of two nearest to half the spread in highlight widths
            # (2 up to a ratio of 2^2.5, then 4): the nearest vertex is then within
            # about a highlight width of every hit.
            split = 2 ** np.clip(np.rint(np.log2(np.maximum(ratio, 1.0)) - 1.0), 1,
                                 np.log2(GLOSSY_MAX_SPLIT)).astype(np.int64)
            why = np.where(static, 1, np.where(glossy, 2, 0))
            split = np.where(why == 2, split, 1)
            if probe:
                # Only what no other reason refines is probed (one reason each).
                free = np.flatnonzero(why == 0)
                near = self._near(pv.position[k:][free], pv.normal[k:][free],
                                  corners["P"].reshape(m, 3, 3)[free])
                why[free[near]] = 3
                split[free[near]] = CONTACT_SPLIT
            if lights:
                free = np.flatnonzero(why == 0)
                edge = _light_edges(pv.light[k:][free], pv.lit[k:][free],
                                    corners["light"].reshape(m, 3, -1)[free],
                                    corners["lit"].reshape(m, 3, -1)[free])
                why[free[edge]] = 4
                split[free[edge]] = LIGHT_SPLIT
            self._centres.insert(new_m, {"sig": msig, "group": pv.group[k:].astype(np.int64),
                                         "why": why, "split": split})
        centre = self._centres.get(centre_keys, ("why", "split"))
        split = centre["split"]
        ref = np.flatnonzero(centre["why"] == 1)
        self.hits_refined += int((centre["why"] > 0).sum())
        if not len(ref):
            return corner_keys, iw, split, centre["why"]
        keys, wts = corner_keys.copy(), iw.copy()
        # Each hit judged by its own static values: judging it by those of the finer
        # vertex it would take instead (one evaluation per vertex, fewer than hits)
        # puts hits near an edge on its other side (measured on detail_textures:
        # 1.33 / 8.24 instead of 0.76 / 5.10).
        self.evaluated += len(ref)
        hv = self.values(ii[ref], tt[ref], bb[ref]).signature
        cs = self._corners.get(corner_keys[ref].reshape(-1), ("sig",))["sig"] \
            .reshape(len(ref), 3, -1)
        msig = self._centres.get(centre_keys[ref], ("sig",))["sig"]
        # Coalescing: the heaviest corner that agrees, else the centre, else the hit.
        agree = np.abs(hv[:, None] - cs).max(axis=2) <= tol  # (r, 3)
        best = np.argmax(np.where(agree, iw[ref], -1.0), axis=1)
        has = agree.any(axis=1)
        at_centre = ~has & (np.abs(hv - msig).max(axis=1) <= tol)
        pick = np.where(has, corner_keys[ref, best],
                        np.where(at_centre, centre_keys[ref], finer_keys[ref]))
        self.hits_finer += int((~has & ~at_centre).sum())
        keys[ref] = pick[:, None]
        wts[ref] = np.array([1.0, 0.0, 0.0])
        return keys, wts, split, centre["why"]

    def _near(self, centre: np.ndarray, normal: np.ndarray, corners: np.ndarray
              ) -> np.ndarray:
        """Per micro-triangle (``centre`` (m, 3), viewer-facing geometric ``normal``,
        ``corners`` (m, 3, 3) world space): whether a probe ray in one of
        :data:`CONTACT_DIRECTIONS` meets other geometry within :data:`CONTACT_REACH`
        times its longest edge."""
        m = len(centre)
        if m > CONTACT_CHUNK:  # the rays' arrays are the memory: a chunk at a time
            return np.concatenate([self._near(centre[a:a + CONTACT_CHUNK],
                                              normal[a:a + CONTACT_CHUNK],
                                              corners[a:a + CONTACT_CHUNK])
                                   for a in range(0, m, CONTACT_CHUNK)])
        if not m:
            return np.zeros(0, bool)
        edge = np.max([np.linalg.norm(corners[:, a] - corners[:, b], axis=1)
                       for a, b in ((0, 1), (1, 2), (2, 0))], axis=0)
        reach = CONTACT_REACH * edge
        n = normal / np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
        # A tangent frame fixed by the normal alone (deterministic).
        helper = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        t = np.cross(n, helper)
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        b = np.cross(n, t)
        d = (CONTACT_DIRECTIONS[None, :, :1] * t[:, None] + CONTACT_DIRECTIONS[None, :, 1:2]
             * b[:, None] + CONTACT_DIRECTIONS[None, :, 2:] * n[:, None])  # (m, k, 3)
        kd = len(CONTACT_DIRECTIONS)
        self.probe_rays += m * kd
        hit = self.contact(np.repeat(centre, kd, axis=0), np.repeat(n, kd, axis=0),
                           d.reshape(-1, 3), np.repeat(reach, kd))
        return np.asarray(hit, bool).reshape(m, kd).any(axis=1)

    def stats(self, names: list[str] | None = None) -> dict:
        """Per material: micro-triangles seen and the share refined, by reason; and the
        totals (hits refined, hits that took a finer micro-vertex, points evaluated,
        contact probe rays traced, micro-triangles refined by each reason)."""
        why = self._centres.rows.get("why", np.zeros(0, np.int64))
        grp = self._centres.rows.get("group", np.zeros(0, np.int64))
        per: dict[str, dict] = {}
        seen = np.bincount(grp, minlength=self.groups)
        for g in range(self.groups):
            if not seen[g]:
                continue
            sel = grp == g
            name = (names[g] or "(default)") if names else str(g)
            per[name] = {"micro_polygons": int(seen[g]), **{
                f"refined_{r}": round(float(np.mean(why[sel] == k + 1)), 4)
                for k, r in enumerate(REASONS)}}
        return {"tolerance": self.tolerance, "hits": self.hits_seen,
                "hits_refined": self.hits_refined, "hits_finer": self.hits_finer,
                "evaluated_points": self.evaluated, "probe_rays": self.probe_rays,
                "refined": {r: int(np.sum(why == k + 1)) for k, r in enumerate(REASONS)},
                "materials": per}


def _static(node, dynamic: frozenset[str]) -> bool:
    """Whether an IR node depends on nothing that changes after the bake."""
    from .. import ir

    return not any(n.op == "light" or (n.op == "param" and (
        n.attr("kind") == "light" or n.attr("name") in dynamic)) for n in ir.topo_order([node]))


def _lobe_program(cm):
    """The static GGX lobes of a material: a program with outputs ``alpha<k>`` (each
    lobe's narrower alpha) and ``N`` (the first such lobe's shading normal); None when
    it has none (diffuse materials, or roughness the artist edits live)."""
    from .. import ir

    prog = cm.source  # closures are still closures here (lowering expands them)
    outs = []
    normal = None
    for node in ir.topo_order([prog.output(n) for n in prog.output_names]):
        if node.op != "bsdf_ggx":
            continue
        params = [p for p, _ in ir.closure_params(node.op, dict(node.attrs))]
        alphas = [node.args[params.index(a)] for a in ("alpha_x", "alpha_y") if a in params]
        if not all(_static(a, frozenset(cm.dynamic_params)) for a in alphas):
            continue
        outs += [(f"alpha{len(outs)}", a) for a in alphas]
        n = node.args[params.index("N")]
        if normal is None and _static(n, frozenset(cm.dynamic_params)):
            normal = n
    if not outs:
        return None
    if normal is not None:
        outs.append(("N", normal))
    return prog.with_outputs(outs)


def light_angles(scene, P: np.ndarray) -> np.ndarray:
    """Per point, the angular radius (radians) of the smallest light that can light it
    (lights that reach no glossy lobe, and the world, excluded; inf: none)."""
    out = np.full(len(P), np.inf)
    for lt in scene.lights:
        if lt.specular_factor == 0 or not lt.visible_glossy:
            continue
        if lt.type == "SUN":
            out = np.minimum(out, 0.5 * lt.angle)
            continue
        half = lt.radius if lt.type in ("POINT", "SPOT") else 0.5 * min(lt.size, lt.size_y
                                                                        if lt.shape in (
                                                                            "RECTANGLE",
                                                                            "ELLIPSE")
                                                                        else lt.size)
        dist = np.linalg.norm(P - np.asarray(lt.location, np.float64), axis=1)
        out = np.minimum(out, np.arctan2(half, np.maximum(dist, 1e-9)))
    return out


def material_values(scene, instances: tuple[str, ...], names: list[str], compiled: dict,
                    image_cache: dict, light: LightFn | None = None) -> ValuesFn:
    """The baker's :data:`ValuesFn`: each point's material's static program (its cached
    channels, as :func:`display_signature`), its static GGX lobes and the mirror
    direction of the view about their shading normal; with ``light``, the bake's lights
    at each point (the light criterion)."""
    from .. import ir
    from ..backends.numpy_backend import Env, full, run
    from .baker import STATIC_CHUNK, _geom_names, _images, load_images, sample_materials
    from .geometry import geometry_inputs

    chans = {n: [c for c in compiled[n].layout.channels if not c.name.startswith("geom.")]
             for n in names}
    width = max([sum(c.size for c in ch) for ch in chans.values()] + [1])
    # Per material, what one evaluation runs: the static channels that show and the
    # lobes, in one topological order (sorted once: the hider asks many times).
    plans = {}
    for n in names:
        cm = compiled[n]
        roots = [(c.name, cm.static.output(c.name)) for c in chans[n]]
        lp = _lobe_program(cm)
        if lp is not None:
            roots += [(o, lp.output(o)) for o in lp.output_names]
        progs = [cm.static] + ([lp] if lp is not None else [])
        plans[n] = (roots, ir.topo_order([r for _, r in roots]),
                    set().union(*(_geom_names(p) for p in progs)),
                    set().union(*(_images(p) for p in progs)))

    def values(inst: np.ndarray, tri: np.ndarray, bary: np.ndarray) -> PointValues:
        # STATIC_CHUNK points at a time: the programs' intermediates are the memory.
        parts = [chunk(inst[a:a + STATIC_CHUNK], tri[a:a + STATIC_CHUNK],
                       bary[a:a + STATIC_CHUNK]) for a in range(0, len(tri), STATIC_CHUNK)]
        if len(parts) == 1:
            return parts[0]
        return PointValues(*(None if getattr(parts[0], f) is None else
                             np.concatenate([getattr(p, f) for p in parts]) for f in (
            "signature", "group", "alpha", "reflect", "position", "normal", "light", "lit")))

    def chunk(inst: np.ndarray, tri: np.ndarray, bary: np.ndarray) -> PointValues:
        k = len(tri)
        mat = sample_materials(scene, instances, inst, tri, names)
        sig = np.zeros((k, width))
        alpha = np.full(k, np.inf)
        geo = geometry_inputs(scene, instances, inst, tri, bary, {"N", "I", "P", "Ng"},
                              float64=True)  # the contact probe's origins
        nrm = np.asarray(geo["N"], np.float64)
        for g in np.unique(mat).tolist():
            name = names[g]
            sel = np.flatnonzero(mat == g)
            roots, order, gnames, images = plans[name]
            geom = geometry_inputs(scene, instances, inst[sel], tri[sel], bary[sel], gnames)
            memo = run(order, Env(n=len(sel), geom=geom,
                                  images=load_images(scene, images, image_cache)), {})
            out = {o: full(np.asarray(memo[r]), len(sel)) for o, r in roots}
            sig[sel] = display_signature(out, [(c.name, c.type) for c in chans[name]], width)
            a = [out[o].astype(np.float64).reshape(len(sel)) for o, _ in roots
                 if o.startswith("alpha")]
            if a:
                alpha[sel] = np.min(a, axis=0)
            if "N" in out:
                nrm[sel] = out["N"].astype(np.float64).reshape(-1, 3)
        view = np.asarray(geo["I"], np.float64)
        refl = 2.0 * np.einsum("ij,ij->i", nrm, view)[:, None] * nrm - view
        refl /= np.maximum(np.linalg.norm(refl, axis=1, keepdims=True), 1e-12)
        # A highlight is as wide as the lobe or the light, whichever is wider.
        wide = np.where(np.isfinite(alpha), np.maximum(alpha, light_angles(
            scene, np.asarray(geo["P"], np.float64))), np.inf)
        P, Ng = np.asarray(geo["P"], np.float64), np.asarray(geo["Ng"], np.float64)
        shade, lit = light(P, np.asarray(geo["N"], np.float64), Ng) if light is not None \
            else (None, None)
        return PointValues(signature=sig, group=mat, alpha=wide, reflect=refl,
                           position=P, normal=Ng, light=shade, lit=lit)

    return values
