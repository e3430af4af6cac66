"""A session's per-level contributions, current exactly while the graph says they are,
and how a light's factor edits recombine them (:func:`factor_terms`, :func:`next_basis`).

Per refinement level a relighting session keeps what it computed for the *unfrozen*
light (the one being edited; the light cache holds the others) and the images it
gathered from it:

* :class:`UnfrozenColors`: the unfrozen light's colours over the shading samples, patched
  material by material as the graph's shade nodes go stale, and, when they are exactly
  a weighted sum of unit contributions, those weights (the gather is linear, so the
  image is then the cache's image plus each weight times that unit's image);
* :class:`UnitContributions`: the unfrozen light shaded at unit colour and energy, one
  :class:`UnitContribution` per factor basis (``session.factor_terms``), each with its
  gathered image;
* the light cache's gathered image (keyed by its array: the light cache makes a new one
  on every change) and the display's image.

Nothing here is reset by hand.  Every entry is keyed by graph node versions
(:meth:`Graph.version <lightspeed.runtime.graph.Graph.version>`): an edit marks the graph,
the mark gives the nodes it reaches a new version, and an entry whose key no longer
matches is replaced the next time it is asked for.  Versions come from one clock per
graph, so a light removed and added again under its name never finds the old light's
entries (the bug of a re-added light reusing old shadows and contributions).  The
materials whose light-cache slice is stale are the graph's reasons for the
``light_cache`` node (:meth:`LevelContributions.edited_materials`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Hashable

import numpy as np

from lightspeed.compiler.bake.graphgen import SHAPE_ASPECT

from .graph import Graph

#: Aspects of a light node's marks (``graphgen.SHAPE_ASPECT`` moves and reshapes it and
#: reaches its shadows).  ``RESCALE_ASPECT``: only what the contribution is linear in
#: changed (colour, energy, exposure, diffuse and specular factors); ``SHADING_ASPECT``:
#: anything else that needs shading again; ``UNFREEZE_ASPECT``: it left or entered the
#: light cache (its parameters did not change).
RESCALE_ASPECT = "rescale"
SHADING_ASPECT = "shading"
UNFREEZE_ASPECT = "unfreeze"

Factors = tuple[float, float]  # (diffuse_factor, specular_factor)


def light_node(name: str) -> str:
    """The graph name of light ``name``'s node."""
    return f"light:{name}"


@dataclass
class UnitContribution:
    """The unfrozen light at unit colour and energy and one factor basis."""

    colors: np.ndarray  # (n, 3) float32, zero outside ``shaded``
    shaded: set[int] = field(default_factory=set)  # materials whose samples hold colours
    image: np.ndarray | None = None  # the gather of ``colors``...
    image_of: frozenset[int] | None = None  # ...when ``shaded`` was this


@dataclass
class UnitContributions:
    """One level's unit contributions of the unfrozen light, valid for ``key``."""

    key: Hashable
    bases: dict[Factors, UnitContribution] = field(default_factory=dict)


#: (unit contributions, [(basis, weight)]): colours that are sum(weight x unit colours).
Scaled = tuple[UnitContributions, list[tuple[Factors, np.ndarray]]]


@dataclass
class UnfrozenColors:
    """One level's colours of the unfrozen light, valid for ``key``."""

    key: Hashable
    colors: np.ndarray  # (n, 3) float32
    scaled: Scaled | None = None


class LevelContributions:
    """The per-level contributions of a session over ``graph`` (see the module docstring).

    ``levels`` refinement levels, ``n`` shading samples.
    """

    def __init__(self, graph: Graph, levels: int, n: int) -> None:
        self.graph = graph
        self.levels = levels
        self.n = n
        self._unfrozen: list[UnfrozenColors | None] = [None] * levels
        self._units: list[UnitContributions | None] = [None] * levels
        self._cache_images: list[tuple[np.ndarray, np.ndarray] | None] = [None] * levels
        #: The display's image per level (current while the graph's display node is).
        self.images: list[np.ndarray | None] = [None] * levels

    # ------------------------------------------------------------------ keys

    def shape_key(self, light: str) -> tuple[str, int]:
        """What a light's shadows depend on: its node's version of moves and reshapes
        (with its name: versions are per node)."""
        return light, self.graph.version(light_node(light), aspects=(SHAPE_ASPECT,))

    def config_key(self, light: str) -> int:
        """A light's configuration: its node's version of every edit (entering or leaving
        the light cache is no edit).  Versions are per node: pair it with the name."""
        return self.graph.version(light_node(light), ignore=(UNFREEZE_ASPECT,))

    def unfrozen_key(self, light: str) -> Hashable:
        """What the unfrozen light's colours belong to: this unfreezing of the light."""
        return light, self.graph.version(light_node(light), aspects=(UNFREEZE_ASPECT,))

    def unit_key(self, light: str, full_shadows: bool) -> Hashable:
        """What unit contributions depend on: every edit of the light but those they are
        linear in, every material input, and whether its shadows were traced in full
        (a coarse level traced before the full trace has coarse shadows)."""
        desc = self.graph.desc
        materials = max((self.graph.version(m.name) for m in desc.of_kind("material")),
                        default=0)
        light_version = self.graph.version(light_node(light),
                                           ignore=(RESCALE_ASPECT, UNFREEZE_ASPECT))
        return light, light_version, materials, full_shadows

    # ------------------------------------------------------------------ entries

    def unfrozen(self, level: int, light: str) -> tuple[UnfrozenColors, bool]:
        """The unfrozen light's colours at ``level`` and whether they were made now
        (zero: every material must be shaded into them)."""
        key = self.unfrozen_key(light)
        entry = self._unfrozen[level]
        if entry is not None and entry.key == key:
            return entry, False
        entry = UnfrozenColors(key, np.zeros((self.n, 3), np.float32))
        self._unfrozen[level] = entry
        return entry, True

    def current_unfrozen(self, level: int, light: str | None) -> UnfrozenColors | None:
        """The unfrozen light's colours at ``level`` if they are current (None: there
        are none, or they belong to another light or unfreezing)."""
        entry = self._unfrozen[level]
        if light is None or entry is None or entry.key != self.unfrozen_key(light):
            return None
        return entry

    def units(self, level: int, light: str, full_shadows: bool) -> UnitContributions:
        """The unit contributions of ``light`` at ``level`` (empty when made now)."""
        key = self.unit_key(light, full_shadows)
        entry = self._units[level]
        if entry is None or entry.key != key:
            entry = UnitContributions(key)
            self._units[level] = entry
        return entry

    def current_units(self, level: int, light: str) -> UnitContributions | None:
        """The unit contributions held at ``level`` if they belong to ``light`` as it is
        now (shaded with coarse or with full shadows); None otherwise."""
        entry = self._units[level]
        if entry is None or entry.key not in (self.unit_key(light, False),
                                              self.unit_key(light, True)):
            return None
        return entry

    def unit_bases(self, level: int) -> dict[Factors, UnitContribution]:
        """The factor bases held at ``level`` (for inspection; no validity check)."""
        entry = self._units[level]
        return {} if entry is None else dict(entry.bases)

    def cache_image(self, level: int, colors: np.ndarray,
                    gather: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        """The gather of the light cache's ``colors``, redone only for a new array."""
        held = self._cache_images[level]
        if held is not None and held[0] is colors:
            return held[1]
        image = gather(colors)
        self._cache_images[level] = (colors, image)
        return image

    @staticmethod
    def unit_image(unit: UnitContribution,
                   gather: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        """The gather of one unit contribution, redone only when materials were shaded
        into it since."""
        if unit.image is None or unit.image_of != unit.shaded:
            unit.image_of = frozenset(unit.shaded)
            unit.image = gather(unit.colors)
        return unit.image

    def edited_materials(self, level: int) -> set[int]:
        """Indices of the materials whose light-cache slice at ``level`` is stale: those
        whose material node's marks made the ``light_cache`` node stale there."""
        desc = self.graph.desc
        out: set[int] = set()
        for reason in self.graph.reasons("light_cache", level):
            node = desc.get(reason)
            if node is None or node.kind != "material":
                continue
            out.update(int(desc.node(s).attr("index")) for s in desc.successors(reason)
                       if desc.node(s).kind == "shade")
        return out


def factor_terms(f: Factors, bases: list[Factors], tol: float = 1e-9
                 ) -> list[tuple[Factors, float]] | None:
    """How factors ``f`` combine from contributions shaded at factors ``bases``.

    A light's contribution at factors ``(d, s)`` is ``d D + s S``, so the one shaded at
    ``b`` is ``b . (D, S)``; returns ``[(basis, coefficient)]`` with
    ``sum coefficient * basis == f`` (``[]`` for zero factors: no contribution), or None
    when ``bases`` do not span ``f`` (shade :func:`next_basis` first).  One basis
    parallel to ``f`` (a factor edit that scales both, or a scene where one component
    is zero) is a plain rescale; otherwise the best-conditioned independent pair.
    """
    if f[0] == 0.0 and f[1] == 0.0:
        return []
    nf = math.hypot(*f)
    for b in bases:
        nb_ = math.hypot(*b)
        if abs(b[0] * f[1] - b[1] * f[0]) <= tol * nb_ * nf:
            return [(b, (b[0] * f[0] + b[1] * f[1]) / (b[0] * b[0] + b[1] * b[1]))]
    best = None
    for i, b1 in enumerate(bases):
        for b2 in bases[i + 1:]:
            det = b1[0] * b2[1] - b1[1] * b2[0]
            q = abs(det) / (math.hypot(*b1) * math.hypot(*b2))
            if q > tol and (best is None or q > best[0]):
                best = (q, b1, b2, det)
    if best is None:
        return None
    _, b1, b2, det = best
    terms = [(b1, (f[0] * b2[1] - f[1] * b2[0]) / det),
             (b2, (b1[0] * f[1] - b1[1] * f[0]) / det)]
    return [(b, a) for b, a in terms if a != 0.0]


def next_basis(f: Factors, bases: list[Factors]) -> Factors:
    """The factors to shade next so that :func:`factor_terms` can make ``f``.

    The first is ``f`` itself (one pass, as an edit that reshades anyway costs); the
    second is the unit vector of the factor that changed (``f = b + (f - b)_k e_k``),
    or, when both changed, the one better conditioned against the first.
    """
    if not bases:
        return f
    b = bases[0]
    if f[0] == b[0]:
        return (0.0, 1.0)
    if f[1] == b[1]:
        return (1.0, 0.0)
    return (0.0, 1.0) if abs(b[0]) >= abs(b[1]) else (1.0, 0.0)
