"""Adaptive shadow sampling: every light sample is traced only where the shadow is uncertain.

Most shading samples see a soft light either whole or not at all; only penumbrae need
all of its samples.  The rule, in one home for the runtime (``runtime.session``) and the
in-house reference (``compiler.reference``), so that both make the same decisions:

1. Every shading sample traces the first :meth:`AdaptiveRule.first` light samples of its
   rotated sequence (a prefix, as the coarse levels trace: sample ``j`` of point ``i``
   depends on ``j`` and ``i`` only).
2. It is *uncertain* when those disagree (some lit and some shadowed, or different
   transmittance through a transparent caster); when the light straddles its horizon
   (part of the light lies below the tangent plane of its geometric normal, where a
   neighbouring face or a contact can hide it: :func:`horizon_straddles`); or when, on
   the image, it lies within :attr:`AdaptiveRule.radius` pixels of an uncertain sample
   (through the indirect framebuffer: :class:`PixelNeighbours`).  Samples' light
   sequences are rotated, so neighbours test different subsets of the light: a caster
   that one sample's prefix misses is found by another's, and the dilation hands the
   answer to every sample around it (thin poles, small balls under a big light).
3. Uncertain samples trace the rest of their light samples (the prefix is kept); the
   others take the agreed value.

Lights with too few samples for a prefix to say anything (a point, spot or sun light
without extent has one), lights of unknown shape and the world (half of its sphere
is always below the horizon) are traced in full.  ``AdaptiveRule(enabled=False)`` is the
unbiased check: every sample traced everywhere.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

#: ``trace(index, stop, start=0)``: visibility ``(len(index), stop - start)`` float32 of
#: light samples ``start .. stop - 1`` at the shading samples ``index`` (bake order; None:
#: all of them).
TraceFn = Callable[..., np.ndarray]


@dataclass(frozen=True)
class AdaptiveRule:
    """How much of a light is traced everywhere, and how far uncertainty spreads."""

    enabled: bool = True
    min_samples: int = 8  # lights with fewer samples are traced in full
    radius: int = 2  # pixels around an uncertain sample that become uncertain

    def first(self, samples: int) -> int:
        """Light samples every shading sample traces (``samples``: traced in full)."""
        if not self.enabled or samples < self.min_samples:
            return samples
        return max(4, samples // 4)


#: The rule the runtime and the reference use unless told otherwise.
DEFAULT_RULE = AdaptiveRule()
#: The rule that traces every light sample everywhere (the unbiased check).
FULL_RULE = AdaptiveRule(enabled=False)
#: The rules by name (the command line's ``--shadow-sampling``), the default first.
RULES = {"adaptive": DEFAULT_RULE, "full": FULL_RULE}


@dataclass
class AdaptiveResult:
    """Visibility ``(n, samples)`` and what it cost."""

    visibility: np.ndarray
    rays: int  # shadow rays traced
    uncertain: int  # shading samples that traced every light sample
    first: int  # light samples traced everywhere


class PixelNeighbours:
    """Which shading samples lie near which on the image, through an indirect framebuffer.

    Each sample has a home pixel: the pixel of its largest IFB weight (ties: its first
    such entry).  :meth:`dilate` grows a set of samples by ``radius`` pixels around
    their home pixels.  Until 2026-12-21 it grew the whole footprint (every pixel whose
    list holds the sample: the filter's support, 3-4 pixels across), then took every
    sample of the grown pixels, footprints included, so a radius of 2 reached 5-6
    pixels: at 160x90 1.4 % of the demo's spot-light samples that disagreed became
    51 % uncertain.
    """

    def __init__(self, ifb: Any, n: int) -> None:
        counts = np.diff(np.asarray(ifb.offsets, np.int64))
        self.width, self.height, self.n = int(ifb.width), int(ifb.height), int(n)
        pixel = np.repeat(np.arange(len(counts), dtype=np.int64), counts)
        sample = np.asarray(ifb.sample, np.int64)
        w = np.abs(np.asarray(ifb.weight, np.float64).reshape(len(sample), -1)).sum(axis=1)
        # Ascending weight, ties by descending entry: the last write per sample is its
        # largest weight's first entry.
        order = np.lexsort((-np.arange(len(sample)), w))
        self.home = np.full(self.n, -1, np.int64)  # -1: in no pixel's list
        self.home[sample[order]] = pixel[order]

    def dilate(self, flags: np.ndarray, radius: int) -> np.ndarray:
        """``flags`` (per sample, bool) and every sample whose home pixel lies within
        ``radius`` pixels (a square window) of a flagged sample's."""
        flags = np.asarray(flags, bool)
        if not flags.any() or radius <= 0:
            return flags.copy()
        placed = self.home >= 0
        pix = np.zeros(self.width * self.height, bool)
        pix[self.home[flags & placed]] = True
        img = pix.reshape(self.height, self.width)
        for axis in (0, 1):  # a square window, separably
            grown = img.copy()
            for s in range(1, radius + 1):
                if axis == 0:
                    grown[s:] |= img[:-s]
                    grown[:-s] |= img[s:]
                else:
                    grown[:, s:] |= img[:, :-s]
                    grown[:, :-s] |= img[:, s:]
            img = grown
        out = flags.copy()
        out[placed] |= img.reshape(-1)[self.home[placed]]
        return out


def light_kind(instance: Any) -> str:
    """The light type of a light instance's program (``AREA``, ``POINT`` ...)."""
    return str(getattr(instance.program, "name", ""))


def adaptable(instance: Any, rule: AdaptiveRule = DEFAULT_RULE) -> bool:
    """Whether ``rule`` traces ``instance`` adaptively (a shaped light with enough
    samples)."""
    return (rule.first(instance.samples) < instance.samples
            and light_kind(instance) in ("AREA", "POINT", "SPOT", "SUN"))


def horizon_straddles(instance: Any, P: np.ndarray, Ng: np.ndarray) -> np.ndarray:
    """Per point, whether part of the light lies on each side of the plane through ``P``
    normal to ``Ng`` (conservative: an ellipse is tested by its rectangle, a sphere by
    its radius).  Unknown shapes straddle everywhere.  In float32 (a point within
    rounding of the plane is near the horizon either way)."""
    P = np.asarray(P, np.float32)
    Ng = np.asarray(Ng, np.float32)
    p = instance.params
    kind = light_kind(instance)
    if kind == "AREA":
        c = np.asarray(p["location"], np.float64)
        u = np.asarray(p["axis_u"], np.float64) * (0.5 * float(p["size"]))
        v = np.asarray(p["axis_v"], np.float64) * (0.5 * float(p["size_y"]))
        corners = np.stack([c + su * u + sv * v for su in (-1, 1) for sv in (-1, 1)], 1)
        d = Ng @ corners.astype(np.float32)  # (n, 4): Ng . corner
        d -= np.einsum("ij,ij->i", P, Ng)[:, None]  # minus Ng . P
        # A corner above and one below, column by column (numpy's reductions along
        # 4 columns cost ~15 ms per 1M rows each); NaN is on neither side, as max/min.
        above, below = d[:, 0] > 0, d[:, 0] < 0
        for c in range(1, 4):
            above |= d[:, c] > 0
            below |= d[:, c] < 0
        return above & below
    if kind in ("POINT", "SPOT"):
        c = np.asarray(p["location"], np.float32)
        r = np.float32(p.get("radius", 0.0))
        norm = np.sqrt(np.einsum("ij,ij->i", Ng, Ng))
        return np.abs(Ng @ c - np.einsum("ij,ij->i", P, Ng)) < r * np.maximum(norm, 1e-30)
    if kind == "SUN":
        axis = -np.asarray(p["direction"], np.float32)
        norm = np.maximum(np.sqrt(np.einsum("ij,ij->i", Ng, Ng)), 1e-30)
        return np.abs(Ng @ axis) / norm < np.sin(0.5 * float(p.get("angle", 0.0)))
    return np.ones(len(P), bool)


def adaptive_visibility(trace: TraceFn, instance: Any, P: np.ndarray, Ng: np.ndarray,
                        neighbours: PixelNeighbours | None,
                        rule: AdaptiveRule = DEFAULT_RULE) -> AdaptiveResult:
    """Visibility ``(n, samples)`` of one light at every shading sample, by ``rule``
    (see the module docstring).  ``trace``: see :data:`TraceFn`; ``P``/``Ng``: the
    shading points and their geometric normals, in bake order; ``neighbours``: the
    image neighbourhood (None: no dilation)."""
    n, total = len(P), int(instance.samples)
    if not adaptable(instance, rule) or n == 0:
        vis = np.asarray(trace(None, total), np.float32)
        return AdaptiveResult(vis, n * total, n, total)
    k = rule.first(total)
    head = np.asarray(trace(None, k), np.float32)
    # Some column differs from the first (max != min; NaN counts as a difference),
    # column by column: numpy's reductions over 4 columns of 1M rows cost 50 ms.
    uncertain = np.zeros(n, bool)
    for c in range(1, k):
        uncertain |= head[:, c] != head[:, 0]
    uncertain |= horizon_straddles(instance, P, Ng)
    if neighbours is not None and rule.radius > 0:
        uncertain = neighbours.dilate(uncertain, rule.radius)
    idx = np.nonzero(uncertain)[0]
    vis = np.empty((n, total), np.float32)
    vis[:, :k] = head
    vis[:, k:] = head[:, :1]  # the agreed value
    if len(idx):  # the rest of their samples: the prefix's rays are not traced again
        vis[idx, k:] = np.asarray(trace(idx, total, start=k), np.float32)
    return AdaptiveResult(vis, n * k + len(idx) * (total - k), int(len(idx)), k)
