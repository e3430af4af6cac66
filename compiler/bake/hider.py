"""The reference hider: subpixel visibility to shading samples and filter weights.

For every pass (one jitter, lens position and shutter time) the rasteriser returns the
depth layers under each pixel of an image with a guard band.  Layers are composited
front to back: a layer's weight is the transmittance reaching it (its shaded colour
already carries the closure weights, as Cycles' transparent-closure mix does), and its
static opacity (scalar or RGB: ``1 - transparency``) scales what passes on, until the
accumulated opacity reaches the threshold; what is left sees the background.  Each hit refers to
shading samples: itself when the shading rate is 0, otherwise the three micro-vertices
of the micro-triangle it falls in, with interpolation weights.  Dicing is local, as
Reyes' split-then-dice is: around each hit the triangle is diced into ``n`` segments per
edge so that there is about one micro-vertex per ``rate x rate`` pixels there (``n``
from the screen derivatives at the hit, the nearest level of a ladder whose levels all
divide one grid), so a floor quad reaching behind the camera is as dense on screen near
the camera as far from it; vertices that two levels share are one shading sample.  Every
subpixel sample then contributes to the pixels its filter reaches; weights are
normalised per pixel by the filter mass of all subpixel samples (hit or not), so the
result is the same linear combination Cycles estimates with its filter.  Entries are
coalesced as they are made: each layer's pixel by pixel (a pixel's few candidates sorted
on their own), the layers' sorted runs merged, so the cost is linear in the entries.

The outputs are plain arrays, ready for the indirect framebuffer: shading samples
(instance, triangle, barycentrics of the micro-vertex) and entries
``(pixel, shading sample, weight)``, with a background entry list and the per-pixel
coverage (alpha).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..scene import SceneSnapshot
from ..stats import StageMeter
from .camera import projection_matrix
from .filters import pixel_filter
from .detail import REASONS, STATIC_SPLIT, ContactFn, DetailRefiner, ValuesFn
from .raster import PassSample, Rasterizer

# opacity(instance_index, triangle, bary) -> (N,) or (N, 3) opacity in [0, 1]
OpacityFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]

#: Every dice level divides this grid, so a micro-vertex is keyed by its grid coordinates
#: and vertices shared by two levels are one shading sample; a micro-triangle's centre
#: is a grid point too (the grid step of every level is a multiple of 3), and a refined
#: hit (``detail``) is the grid point nearest to it.
DICE_GRID = 9 * 2 ** 14
#: Allowed segments per edge: 2^k and 3 * 2^k (from 2 on, consecutive levels differ by
#: at most 1.5x, so the nearest is within sqrt(1.5) of the segments a hit needs).
DICE_LEVELS = np.array(sorted({2 ** k for k in range(15)} | {3 * 2 ** k for k in range(15)}),
                       dtype=np.int64)
MAX_DICE = int(DICE_LEVELS[-1])  # == DICE_GRID / 3: segments per edge at most


@dataclass
class HiderOptions:
    """Sampling options of the hider (the bake's visibility knobs)."""

    spp: int = 16
    shading_rate: float = 0.0  # pixels per micro-polygon edge; 0 = one sample per hit
    max_layers: int = 8  # transparency depth
    opacity_threshold: float = 0.996
    seed: int = 0
    # Content-adaptive dicing (``detail``): display-space tolerance; 0 = fixed rate.
    detail_tolerance: float = 0.0
    # Adaptive antialiasing: subpixel samples of the pixels whose first ``spp`` disagree
    # (:class:`_Agreement`); 0 (or at most ``spp``) = every pixel ``spp``.
    adaptive_spp: int = 0


@dataclass
class Visibility:
    """What the hider found, as plain arrays (before IFB compression and ordering)."""

    width: int
    height: int
    instances: tuple[str, ...]  # instance index -> name
    # Shading samples: the micro-vertices (or hits) that some pixel uses.
    sample_instance: np.ndarray  # (S,) int32
    sample_triangle: np.ndarray  # (S,) int32
    sample_bary: np.ndarray  # (S, 2) float64: weights of triangle corners 1 and 2
    # Entries: pixel index (y * width + x), shading sample, weight ((E,) or (E, 3)).
    entry_pixel: np.ndarray
    entry_sample: np.ndarray
    entry_weight: np.ndarray
    # Background: per pixel, the weight of what no surface covers ((P,) or (P, 3)).
    background_weight: np.ndarray
    alpha: np.ndarray  # (H, W) coverage
    stats: dict = field(default_factory=dict)

    @property
    def colored(self) -> bool:
        """Whether weights are RGB (coloured transparency somewhere)."""
        return self.entry_weight.ndim == 2


#: A micro-triangle edge may stretch to this many times the shading rate where the
#: surface is foreshortened (the area rule alone would leave grazing strips undiced).
MAX_STRETCH = 4.0


def _hit_levels(scene: SceneSnapshot, rast: Rasterizer, inst_idx: np.ndarray,
                tri: np.ndarray, bary: np.ndarray, rate: float) -> np.ndarray:
    """Segments per edge around each hit: the ladder level nearest to one micro-vertex
    per ``rate x rate`` pixels there (Reyes' shading rate is an area).

    The pixel-space derivatives of the hit's position along the two barycentric
    directions come from the perspective projection at the hit, so the level follows
    the triangle's local size on screen.  With ``Ju``, ``Jv`` those derivatives, the
    unit barycentric triangle covers ``|Ju x Jv| / 2`` pixels and ``n`` segments per edge
    put ``n^2 / 2`` vertices in it: ``n = sqrt(|Ju x Jv|) / rate``; no micro-edge is
    allowed to be longer than ``MAX_STRETCH`` rates.
    """
    cam = scene.camera
    view = np.linalg.inv(cam.matrix_world)
    proj = projection_matrix(cam, scene.render)
    w, h = scene.render.width, scene.render.height
    need = np.ones(len(tri))
    # Hits grouped by instance in one stable sort (each group ascending, as nonzero gives).
    order = np.argsort(inst_idx, kind="stable")
    kinds, starts = np.unique(inst_idx[order], return_index=True)
    for k, lo, hi in zip(kinds.tolist(), starts.tolist(), starts[1:].tolist() + [len(order)]):
        sel = order[lo:hi]
        inst = rast._by_name[rast.layout.instances[k]]
        mesh = scene.meshes[inst.mesh]
        c = mesh.positions[mesh.triangles[tri[sel]]].astype(np.float64)  # (n, 3, 3)
        m = proj @ view @ np.asarray(inst.matrix_world, np.float64)
        e1, e2 = c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]
        p = c[:, 0] + bary[sel, :1] * e1 + bary[sel, 1:2] * e2
        hom = p @ m[:, :3].T + m[:, 3]
        wc = np.maximum(hom[:, 3:4], 1e-12)
        jac = []
        for e in (e1, e2):
            d = e @ m[:, :3].T  # derivative of the clip position along e
            dndc = (d[:, :2] * wc - hom[:, :2] * d[:, 3:4]) / (wc * wc)
            jac.append(dndc * np.array([0.5 * w, -0.5 * h]))
        ju, jv = jac
        area = np.abs(ju[:, 0] * jv[:, 1] - ju[:, 1] * jv[:, 0])
        longest = np.max([np.hypot(*ju.T), np.hypot(*jv.T), np.hypot(*(ju - jv).T)], axis=0)
        need[sel] = np.maximum(np.sqrt(area), longest / MAX_STRETCH) / rate
    need = np.clip(np.nan_to_num(need, nan=1.0, posinf=float(MAX_DICE)), 1.0, MAX_DICE)
    # The nearest level in log scale: above the geometric mean of the two around it.
    lo = np.clip(np.searchsorted(DICE_LEVELS, need) - 1, 0, len(DICE_LEVELS) - 1)
    hi = np.minimum(lo + 1, len(DICE_LEVELS) - 1)
    up = need * need > DICE_LEVELS[lo] * DICE_LEVELS[hi]
    return np.where(up, DICE_LEVELS[hi], DICE_LEVELS[lo])


def _microvertex_refs(bary: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The 3 micro-vertex grid coordinates (i, j) and weights of each hit."""
    u = bary[:, 0] * n
    v = bary[:, 1] * n
    i = np.clip(np.floor(u), 0, n - 1)
    j = np.clip(np.floor(v), 0, n - 1)
    over = i + j > n - 1  # on the far edge: step back into the last row
    j = np.where(over, np.maximum(n - 1 - i, 0), j)
    fu = u - i
    fv = v - j
    upper = (fu + fv > 1.0) & (i + j < n - 1)
    ij = np.empty((len(u), 3, 2))
    wts = np.empty((len(u), 3))
    # Lower micro-triangle: (i, j), (i+1, j), (i, j+1).
    ij[:, 0] = np.stack([i, j], -1)
    ij[:, 1] = np.stack([i + 1, j], -1)
    ij[:, 2] = np.stack([i, j + 1], -1)
    wts[:, 0] = 1.0 - fu - fv
    wts[:, 1] = fu
    wts[:, 2] = fv
    # Upper micro-triangle: (i+1, j+1), (i, j+1), (i+1, j).
    ij[upper, 0] = np.stack([i[upper] + 1, j[upper] + 1], -1)
    ij[upper, 1] = np.stack([i[upper], j[upper] + 1], -1)
    ij[upper, 2] = np.stack([i[upper] + 1, j[upper]], -1)
    wts[upper, 0] = fu[upper] + fv[upper] - 1.0
    wts[upper, 1] = 1.0 - fu[upper]
    wts[upper, 2] = 1.0 - fv[upper]
    return ij, wts


#: Coalesced entries gathered before they are merged into the run: at least this many,
#: and at least half as many as the run holds, so each merge is paid for by new entries.
FLUSH_ENTRIES = 4_000_000
#: Candidate entries (pixel x filter tap x micro-vertex) built at once by _splat_layer.
SPLAT_CANDIDATES = 1 << 21
#: With content-adaptive dicing, hits gathered (over layers and passes) before the
#: refiner evaluates their static values at once: each evaluation of a material's static
#: program has a fixed cost (~30 ms for the detail_textures materials), and a batch of
#: this many hits holds ~100 MB.
DETAIL_BATCH_HITS = 1 << 19
#: The refinement reasons (``detail.REASONS``) whose pixels adaptive antialiasing samples
#: further: a texture edge inside a pixel is as much an edge as a silhouette is.  Glossy
#: refinement is left out: on the demo at 160x90 it flagged 3,293 more pixels (37 % in
#: all instead of 28 %) for a level 3 no closer to Cycles (0.300 against 0.289 mean).
ADAPTIVE_REASONS = ("static",)
#: The added passes are seeded apart from the first ones (``seed + ADAPTIVE_SEED``).
ADAPTIVE_SEED = 7919


class _Entries:
    """IFB entries ``(pixel, shading-sample id, weight)`` summed per (pixel, id).

    Each layer brings one run of entries sorted by ``pixel * id_span + id`` and already
    coalesced (``_splat_layer``); pending runs are merged into the run of everything
    before them by a stable sort, which on sorted runs is a linear merge (timsort), and
    equal entries summed.  Pending runs grow with the run, so each entry is merged a
    bounded number of times: the cost is linear in the entries.

    ``keyed``: shading samples are sparse int64 keys (micro-vertices), which
    :meth:`ids` numbers densely in the order they arrive through a sorted key table;
    otherwise they are hit indices, already dense, and their own ids.  Weights have one
    column while every weight added is grey and three once one is not (earlier grey
    rows are repeated, which is exact).
    """

    def __init__(self, npix: int, keyed: bool, meter: StageMeter | None = None) -> None:
        self.npix = npix
        self.keyed = keyed
        self.meter = meter or StageMeter()
        # Ids take the low bits of an int64 below the pixel.
        self.id_span = 1 << (62 - max(int(npix), 1).bit_length())
        self.comb: list[np.ndarray] = []
        self.w: list[np.ndarray] = []
        self.pending = 0
        self.raw = 0
        self.flushes = 0
        self.n_ids = 0
        # Sorted distinct keys and their dense ids (keyed only).
        self._table_key = np.zeros(0, np.int64)
        self._table_id = np.zeros(0, np.int64)
        # The merged run: sorted distinct ``pixel * id_span + id`` and summed weights.
        self._run = np.zeros(0, np.int64)
        self._run_w = np.zeros((0, 1))

    def ids(self, key: np.ndarray) -> np.ndarray:
        """Dense ids of ``key`` (any shape), adding keys not seen before to the table."""
        if not self.keyed:
            self.n_ids = max(self.n_ids, int(key.max()) + 1 if key.size else 0)
            self._check_span()
            return key
        flat = key.reshape(-1)
        tk = self._table_key
        pos = np.searchsorted(tk, flat)
        known = pos < len(tk)
        known[known] = tk[pos[known]] == flat[known]
        if not known.all():
            new = np.unique(flat[~known])
            at = np.searchsorted(tk, new)
            first = len(self._table_id)
            self._table_key = np.insert(tk, at, new)
            self._table_id = np.insert(self._table_id, at,
                                       np.arange(first, first + len(new), dtype=np.int64))
            # Every key moves up by the new keys before it; a new key lands at its
            # place in the old table plus its rank among the new ones: one search in
            # the (small) new keys instead of the whole table.
            pos += np.searchsorted(new, flat)
            self.n_ids = len(self._table_id)
            self._check_span()
        return self._table_id[pos].reshape(key.shape)

    def _check_span(self) -> None:
        if self.n_ids > self.id_span:
            raise ValueError(f"{self.n_ids} shading samples at {self.npix} pixels: the "
                             f"hider handles at most {self.id_span}")

    def add(self, comb: np.ndarray, w: np.ndarray, raw: int) -> None:
        """Queue one sorted, coalesced run (``_splat_layer``'s) made of ``raw`` entries;
        ``w`` is (n, 1) for grey weights or (n, 3)."""
        self.comb.append(comb)
        self.w.append(w)
        self.pending += len(comb)
        self.raw += raw
        if self.pending >= max(FLUSH_ENTRIES, len(self._run) // 2):
            with self.meter.stage("coalesce"):
                self._flush()

    def _flush(self) -> None:
        """Merge the pending runs into the run, summing equal entries."""
        if not self.comb:
            return
        self.flushes += 1
        runs, ws = [self._run] + self.comb, [self._run_w] + self.w
        self.comb, self.w, self.pending = [], [], 0
        cols = max(x.shape[1] for x in ws)
        comb = np.concatenate(runs)
        w = np.concatenate([_columns(x, cols) for x in ws])
        del runs, ws
        self._run = self._run_w = None  # type: ignore[assignment] - freed before the merge
        # Sorted runs: the stable sort (timsort) merges them in linear time.
        order = np.argsort(comb, kind="stable")
        comb = comb[order]
        w = w[order]
        del order
        self._run, self._run_w = _sum_equal(comb, w)

    def result(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The entries: pixel, shading sample (index into the sorted distinct keys that
        some entry uses), weight ((E, 1) or (E, 3)); and those keys.  Called once: the
        entries are handed over."""
        self._flush()
        run, self._run = self._run, np.zeros(0, np.int64)
        pix, ids = np.divmod(run, self.id_span)
        del run
        # A hit in the guard band registers keys no pixel uses: those are no samples.
        used = np.bincount(ids, minlength=self.n_ids) > 0
        if self.keyed:  # ids are in arrival order, samples in key order
            used_sorted = used[self._table_id]
            keys = self._table_key[used_sorted]
            by_key = self._table_id[used_sorted]
        else:
            by_key = np.flatnonzero(used)
            keys = by_key
        rank = np.zeros(self.n_ids, dtype=np.int64)
        rank[by_key] = np.arange(len(by_key), dtype=np.int64)
        return pix, rank[ids], self._run_w, keys


def _sum_equal(comb: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct values of the sorted ``comb`` and the sums of their weights."""
    if len(comb) < 2:
        return comb, w
    first = np.empty(len(comb), dtype=bool)
    first[0] = True
    np.not_equal(comb[1:], comb[:-1], out=first[1:])
    starts = np.flatnonzero(first)
    del first
    if len(starts) == len(comb):
        return comb, w
    return comb[starts], np.add.reduceat(w, starts, axis=0)


def _columns(w: np.ndarray, cols: int) -> np.ndarray:
    """``w`` with ``cols`` columns (a grey column repeated)."""
    return w if w.shape[1] == cols else np.repeat(w, cols, axis=1)


def _splat_layer(flt, offs: np.ndarray, margin: int, sx: np.ndarray, sy: np.ndarray,
                 w: int, h: int, ids: np.ndarray, iw: np.ndarray, lw: np.ndarray,
                 id_span: int) -> tuple[np.ndarray, np.ndarray, int]:
    """One layer's entries, coalesced: for every pixel, each micro-vertex (or hit) its
    filter reaches, with the summed weight ``lw * (f * iw)``.

    The layer's hits lie on the raster grid, one per subpixel sample: ``ids``, ``iw``
    (``(gh, gw, K)``: shading-sample ids, -1 where no hit, and interpolation weights)
    and ``lw`` (``(gh, gw, C)`` transmittance; ``iw`` and ``lw`` 0 where no hit) per
    grid cell, ``sx``/``sy`` the raster position of each column/row.  The hit of cell
    ``(gy, gx)`` lies in ``[gx - margin, gx - margin + 1]`` (its jitter is in [0, 1)),
    so pixel ``px`` sees, through tap ``ox``, the hit of column ``px - ox + margin``:
    the same pixels and filter weights (``f = weight_1d(px + 0.5 - hx) *
    weight_1d(py + 0.5 - hy)``, kept where positive) as splatting hit by hit from
    ``floor(hx)``, gathered pixel by pixel so that each pixel's few candidates are
    sorted on their own instead of all entries at once.  Returns ``pixel * id_span +
    id`` sorted, the weights (n, C) and the number of raw (uncoalesced) entries.
    """
    pad = max(int(offs[-1]) - margin, 0)  # taps may reach one cell past the guard band
    if pad:
        ids = np.pad(ids, ((pad, pad), (pad, pad), (0, 0)), constant_values=-1)
        iw = np.pad(iw, ((pad, pad), (pad, pad), (0, 0)))
        lw = np.pad(lw, ((pad, pad), (pad, pad), (0, 0)))
        sx, sy = np.pad(sx, pad, mode="edge"), np.pad(sy, pad, mode="edge")
    base = margin + pad  # the cell of pixel 0's own hit
    k, cols = ids.shape[2], lw.shape[2]
    px, py = np.arange(w), np.arange(h)
    fx = {int(o): flt.weight_1d(px + 0.5 - sx[px - o + base]) for o in offs}
    fy = {int(o): flt.weight_1d(py + 0.5 - sy[py - o + base]) for o in offs}
    taps = [(oy, ox) for oy in fy for ox in fx if (fy[oy] > 0).any() and (fx[ox] > 0).any()]
    n_cand = len(taps) * k
    hit = (ids >= 0).any(axis=2)
    hit_rows, hit_cols = np.flatnonzero(hit.any(axis=1)), np.flatnonzero(hit.any(axis=0))
    none = np.zeros(0, np.int64), np.zeros((0, cols)), 0
    if not n_cand or not len(hit_rows):
        return none
    # Only the pixels some hit reaches (a deep transparency layer may cover a corner):
    # cell g serves pixel g - base + o through tap o.
    oy_lo, oy_hi = min(t[0] for t in taps), max(t[0] for t in taps)
    ox_lo, ox_hi = min(t[1] for t in taps), max(t[1] for t in taps)
    y_lo, y_hi = max(0, hit_rows[0] - base + oy_lo), min(h, hit_rows[-1] - base + oy_hi + 1)
    x_lo, x_hi = max(0, hit_cols[0] - base + ox_lo), min(w, hit_cols[-1] - base + ox_hi + 1)
    if y_lo >= y_hi or x_lo >= x_hi:
        return none
    bw = x_hi - x_lo
    rows = max(1, SPLAT_CANDIDATES // (bw * n_cand))
    out_comb, out_w, raw = [], [], 0
    for y0 in range(y_lo, y_hi, rows):
        y1 = min(y_hi, y0 + rows)
        if not hit[y0 - oy_hi + base:y1 - oy_lo + base].any():
            continue
        cid = np.empty((y1 - y0, bw, len(taps), k), dtype=np.int64)
        cw = np.empty((y1 - y0, bw, len(taps), k, cols))
        for t, (oy, ox) in enumerate(taps):
            gy = slice(y0 - oy + base, y1 - oy + base)
            gx = slice(x_lo - ox + base, x_hi - ox + base)
            f = fx[ox][None, x_lo:x_hi] * fy[oy][y0:y1, None]
            np.multiply(lw[gy, gx][:, :, None, :], (f[..., None] * iw[gy, gx])[..., None],
                        out=cw[:, :, t])
            if (f > 0).all():  # the usual case: the tap reaches every pixel of the block
                cid[:, :, t] = ids[gy, gx]
            else:
                out = ~(f > 0)
                cid[:, :, t] = np.where(out[..., None], -1, ids[gy, gx])
                cw[:, :, t][out] = 0.0
        cid = cid.reshape(-1, n_cand)
        # Per pixel: its candidates by id (none, -1, first, with weight 0).
        order = np.argsort(cid, axis=1)
        order += np.arange(0, order.size, n_cand)[:, None]
        order = order.reshape(-1)
        cid = cid.reshape(-1)[order]
        cw = cw.reshape(-1, cols)[order]
        del order
        first = cid >= 0
        raw += int(first.sum())
        first[1:] &= cid[1:] != cid[:-1]
        first[::n_cand] = cid[::n_cand] >= 0  # a pixel's first candidate starts a run
        starts = np.flatnonzero(first)
        if not len(starts):
            continue
        # A run's sum takes in the next pixel's leading "none"s: their weights are 0.
        out_w.append(np.add.reduceat(cw, starts, axis=0))
        p = starts // n_cand
        out_comb.append(((y0 + p // bw) * w + x_lo + p % bw) * id_span + cid[starts])
    if not out_comb:
        return np.zeros(0, np.int64), np.zeros((0, cols)), raw
    return np.concatenate(out_comb), np.concatenate(out_w), raw


class _Agreement:
    """What the first passes saw in the subpixel samples of each raster cell (adaptive
    antialiasing): the instances hit at the first two depth layers, whether a sample
    missed every surface, and whether a hit's micro-triangle was refined for one of
    :data:`ADAPTIVE_REASONS`.  A hit of cell ``(gy, gx)`` lies in pixel ``(gy - margin,
    gx - margin)``; the guard band's cells count too, as border pixels' filters reach
    them."""

    LAYERS = 2
    NONE = np.iinfo(np.int64).max

    def __init__(self, gw: int, gh: int, w: int, h: int, margin: int) -> None:
        self.w, self.h, self.margin = w, h, margin
        self.lo = np.full((self.LAYERS, gh, gw), self.NONE, dtype=np.int64)
        self.hi = np.full((self.LAYERS, gh, gw), -1, dtype=np.int64)
        self.miss = np.zeros((gh, gw), dtype=bool)
        self.detail = np.zeros((gh, gw), dtype=bool)

    def hits(self, depth: int, yy: np.ndarray, xx: np.ndarray, inst: np.ndarray) -> None:
        """One layer's hits (at most one per cell)."""
        if depth >= self.LAYERS:
            return
        at = (depth, yy, xx)
        self.lo[at] = np.minimum(self.lo[at], inst)
        self.hi[at] = np.maximum(self.hi[at], inst)

    def misses(self, hit0: np.ndarray) -> None:
        """A pass's cells without a first-layer hit (``hit0``: (gh, gw) bool)."""
        self.miss |= ~hit0

    def refined(self, yy: np.ndarray, xx: np.ndarray) -> None:
        """Cells of hits refined for one of :data:`ADAPTIVE_REASONS`."""
        self.detail[yy, xx] = True

    def pixels(self, reach: int) -> tuple[np.ndarray, dict[str, int]]:
        """(h, w) flags: the pixels whose filter footprint (their own pixel and
        ``reach`` around it) holds two instances at one depth layer, a hit and a miss,
        or a refined hit; and how many are flagged for what (edges first)."""
        lo = _window(self.lo, reach, np.minimum, self.NONE)
        hi = _window(self.hi, reach, np.maximum, -1)
        mixed = ((hi >= 0) & (lo < hi)).any(axis=0)
        hit = self.hi[0] >= 0
        partial = _window(self.miss, reach, np.logical_or, False) & \
            _window(hit, reach, np.logical_or, False)
        detail = _window(self.detail, reach, np.logical_or, False)
        m = self.margin
        crop = (slice(m, m + self.h), slice(m, m + self.w))
        edges = (mixed | partial)[crop]
        detail = detail[crop] & ~edges
        return edges | detail, {"edges": int(edges.sum()), "detail": int(detail.sum())}


def _window(a: np.ndarray, r: int, op, fill) -> np.ndarray:
    """``op`` over each element's ``(2r + 1)^2`` window of the last two axes."""
    if r <= 0:
        return a.copy()
    pad = [(0, 0)] * (a.ndim - 2) + [(r, r), (r, r)]
    p = np.pad(a, pad, constant_values=fill)
    h, w = a.shape[-2:]
    out = a.copy()
    for dy in range(2 * r + 1):
        for dx in range(2 * r + 1):
            out = op(out, p[..., dy:dy + h, dx:dx + w])
    return out


def adaptive_passes(scene: SceneSnapshot, options: HiderOptions) -> list[PassSample]:
    """The passes adaptive antialiasing adds to the first ``options.spp``: up to
    ``options.adaptive_spp`` in all, stratified on their own (seed apart)."""
    from .sampling import pass_samples, plan_for

    extra = int(options.adaptive_spp) - int(options.spp)
    if extra <= 0:
        return []
    return pass_samples(scene, plan_for(scene, extra, options.seed + ADAPTIVE_SEED))


def _splat_hits(flt, offs: np.ndarray, hx: np.ndarray, hy: np.ndarray, w: int, h: int,
                ids: np.ndarray, iw: np.ndarray, lw: np.ndarray, id_span: int,
                target: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """:func:`_splat_layer`'s run for sparse hits (an added pass of adaptive
    antialiasing), hit by hit: the entries of the pixels in ``target`` (flat bool) that
    hits at ``(hx, hy)`` reach, ``ids``/``iw`` (n, K) and ``lw`` (n, C) per hit; sorted
    and summed per (pixel, id)."""
    combs, ws = [], []
    for sel, pid, f in _splat(flt, offs, hx, hy, w, h):
        keep = target[pid]
        sel, pid, f = sel[keep], pid[keep], f[keep]
        for c in range(ids.shape[1]):
            combs.append(pid * id_span + ids[sel, c])
            ws.append(lw[sel] * (f * iw[sel, c])[:, None])
    if not combs:
        return np.zeros(0, np.int64), np.zeros((0, lw.shape[1])), 0
    comb, wts = np.concatenate(combs), np.concatenate(ws)
    order = np.argsort(comb, kind="stable")
    run, run_w = _sum_equal(comb[order], wts[order])
    return run, run_w, len(comb)


def _splat(flt, offs: np.ndarray, hx: np.ndarray, hy: np.ndarray, w: int, h: int):
    """For each filter tap: (hit index, target pixel, filter weight) of reachable pixels."""
    bx = np.floor(hx).astype(np.int64)
    by = np.floor(hy).astype(np.int64)
    for oy in offs:
        py = by + oy
        fy = flt.weight_1d(py + 0.5 - hy)
        for ox in offs:
            px = bx + ox
            f = flt.weight_1d(px + 0.5 - hx) * fy
            ok = np.nonzero((f > 0) & (px >= 0) & (px < w) & (py >= 0) & (py < h))[0]
            if len(ok):
                yield ok, (py * w + px)[ok], f[ok]


def run_hider(ctx, scene: SceneSnapshot, options: HiderOptions,
              opacity: OpacityFn | None = None,
              passes: list[PassSample] | None = None,
              meter: StageMeter | None = None,
              detail: ValuesFn | None = None,
              detail_groups: list[str] | None = None,
              contact: ContactFn | None = None) -> Visibility:
    """Compute visibility for a scene: shading samples, filter-weighted entries, alpha.

    ``opacity`` gives the static opacity of hits; ``None`` means an opaque scene, which
    renders a single depth layer (no peeling).  ``meter`` records the hider's stages
    (raster, opacity, dice, detail, splat, coalesce, samples) nested in its open stage.
    ``detail`` gives the static values at points for content-adaptive dicing
    (:mod:`.detail`; used when diced with ``options.detail_tolerance`` > 0);
    ``detail_groups`` names its material indices in the statistics; ``contact`` is the
    ray probe of its contact criterion (None: none).
    """
    from .sampling import pass_samples, plan_for

    flt = pixel_filter(scene.render.filter_type, scene.render.filter_width)
    margin = int(math.ceil(flt.radius))
    w, h = scene.render.width, scene.render.height
    npix = w * h
    if passes is None:
        passes = pass_samples(scene, plan_for(scene, options.spp, options.seed))
    extra = adaptive_passes(scene, options)
    uses_time = any(p.time != 0.0 for p in passes + extra)
    uses_lens = any(p.lens != (0.0, 0.0) for p in passes + extra)
    layers_wanted = options.max_layers if opacity is not None else 1
    diced = options.shading_rate > 0
    rast = Rasterizer(ctx, scene, margin=margin)
    # Pixel p gets sample s when |p + 0.5 - x_s| <= radius in x and y.
    reach = int(math.ceil(flt.radius + 0.5))
    offs = np.arange(-reach, reach + 1)
    # A pixel's filter takes samples from the pixels this far around it (the taps'
    # outer ring meets the filter's edge at most: weight 0).
    foot = int(math.ceil(flt.radius + 0.5)) - 1
    meter = meter or StageMeter()
    entries = _Entries(npix, keyed=diced, meter=meter)
    background = np.zeros((npix, 3))
    # Rate 0: every hit is its own shading sample (descriptor kept per hit).
    hit_inst, hit_tri, hit_bary = [], [], []
    n_hits = 0
    norm = 0.0
    colored = False
    grey = True  # every opacity so far exactly grey: entries keep one weight column
    layers_used = 0
    tri_ids: dict[int, int] = {}  # (instance, triangle) -> dense id in the keys
    finest: list[int] = []  # dense id -> finest level its hits used
    refiner = None
    if diced and detail is not None and options.detail_tolerance > 0:
        refiner = DetailRefiner(options.detail_tolerance, detail,
                                lambda keys: _key_points(keys, tri_ids),
                                len(detail_groups or ()) or 1, contact=contact)
    pending: list[tuple] = []  # layers waiting for the refiner (detail on)
    n_pending = 0
    # Adaptive antialiasing: what the first passes saw; then, for the passes it adds,
    # the pixels that take them (``target``, flat) and the cells that reach those.
    agree = _Agreement(rast.width, rast.height, w, h, margin) if extra else None
    target: np.ndarray | None = None
    cells: np.ndarray | None = None
    norm_extra = 0.0
    adaptive: dict = {}
    detail_codes = [1 + REASONS.index(r) for r in ADAPTIVE_REASONS]

    def splat(sx, sy, yy, xx, ids, iw, lw) -> None:
        """One layer's entries, splatted pixel by pixel and queued for merging."""
        if target is not None:  # an added pass: few hits, only the pixels that take it
            with meter.stage("splat"):
                entries.add(*_splat_hits(flt, offs, sx[xx], sy[yy], w, h, ids, iw, lw,
                                         entries.id_span, target))
            return
        gw, gh = rast.width, rast.height
        with meter.stage("splat"):
            cell_ids = np.full((gh, gw, ids.shape[1]), -1, dtype=np.int64)
            cell_ids[yy, xx] = ids
            cell_iw = np.zeros((gh, gw, ids.shape[1]))
            cell_iw[yy, xx] = iw
            cell_lw = np.zeros((gh, gw, lw.shape[1]))
            cell_lw[yy, xx] = lw
            run = _splat_layer(flt, offs, margin, sx, sy, w, h, cell_ids, cell_iw,
                               cell_lw, entries.id_span)
            del cell_ids, cell_iw, cell_lw
        entries.add(*run)

    def flush_detail() -> None:
        """Refine the pending layers' hits at once, then splat each layer."""
        nonlocal pending, n_pending
        if not pending:
            return
        batch, pending, n_pending = pending, [], 0
        cat = [np.concatenate([layer[k] for layer in batch]) for k in (4, 5, 6, *range(8, 14))]
        ii, tt, bb, n, dense, gi, gj, keys, iw = cat
        with meter.stage("detail"):
            keys, iw, split, why = refiner.refine(
                ii, tt, bb, keys, iw,
                _pack_key(dense, gi.sum(axis=1) // 3, gj.sum(axis=1) // 3),
                _nearest_finer(bb, n, dense, STATIC_SPLIT))
            # Glossy and contact micro-triangles: diced finer, each hit taking its
            # nearest finer micro-vertex (a highlight or a contact shadow is
            # point-sampled, not smeared).
            fine = np.flatnonzero(split > 1)
            if len(fine):
                keys[fine] = _nearest_finer(bb[fine], n[fine], dense[fine],
                                            split[fine])[:, None]
                iw[fine] = np.array([1.0, 0.0, 0.0])
            if agree is not None and target is None:
                got = np.flatnonzero(np.isin(why, detail_codes))
                agree.refined(np.concatenate([layer[2] for layer in batch])[got],
                              np.concatenate([layer[3] for layer in batch])[got])
        del cat
        at = 0
        for sx, sy, yy, xx, li, _, _, lw, *_ in batch:
            k = len(li)
            with meter.stage("dice"):
                ids = entries.ids(keys[at:at + k])
            splat(sx, sy, yy, xx, ids, iw[at:at + k], lw)
            at += k

    try:
        for k_pass, ps in enumerate(passes + extra):
            gw, gh = rast.width, rast.height
            if agree is not None and k_pass == len(passes):
                # The first passes are in: the pixels they disagree in take the rest.
                flush_detail()
                flags, adaptive = agree.pixels(foot)
                adaptive = {"spp": len(passes) + len(extra), "pixels": int(flags.sum()),
                            "share": round(float(flags.mean()), 4), **adaptive}
                agree = None
                if not flags.any():
                    break
                target = flags.reshape(-1)
                grid = np.zeros((gh, gw), dtype=bool)
                grid[margin:margin + h, margin:margin + w] = flags
                cells = _window(grid, foot, np.logical_or, False)
            sx = np.arange(gw) - margin + ps.jitter[0]
            sy = np.arange(gh) - margin + ps.jitter[1]
            # Filter mass of one pass for any pixel (the jitter is shared by the pass).
            fx = flt.weight_1d(offs + 0.5 - ps.jitter[0])
            fy = flt.weight_1d(offs + 0.5 - ps.jitter[1])
            if target is None:
                norm += float(fx.sum() * fy.sum())
            else:
                norm_extra += float(fx.sum() * fy.sum())
            trans = np.ones((gh, gw, 3))
            hit0 = np.zeros((gh, gw), dtype=bool)
            layers = rast.iter_layers(ps, layers=layers_wanted)
            for depth in range(layers_wanted):
                with meter.stage("raster"):
                    lay = next(layers, None)
                if lay is None:
                    break
                layers_used = max(layers_used, depth + 1)
                # A subpixel sample whose opacity reached the threshold is opaque: its
                # transmittance was zeroed, so later layers add nothing there.
                hit = (lay.instance > 0) & (trans.max(axis=2) > 0)
                if cells is not None:
                    hit &= cells
                if not hit.any():
                    break
                yy, xx = np.nonzero(hit)
                ii = lay.instance[yy, xx].astype(np.int64) - 1
                if agree is not None:
                    agree.hits(depth, yy, xx, ii)
                    if depth == 0:
                        hit0 = hit
                tt = lay.triangle[yy, xx].astype(np.int64)
                bb = lay.bary[yy, xx].astype(np.float64)
                if opacity is not None:
                    with meter.stage("opacity"):
                        op = np.asarray(opacity(ii, tt, bb), dtype=np.float64)
                    op = np.clip(np.nan_to_num(op, nan=1.0), 0.0, 1.0)
                    if op.ndim == 1:
                        op = np.repeat(op[:, None], 3, axis=1)
                    if not colored and not np.allclose(op, op[:, :1]):
                        colored = True
                    grey = grey and bool((op == op[:, :1]).all())
                else:
                    op = np.ones((len(ii), 3))
                # The sample's colour already carries its closure weights (a Principled
                # alpha mixes with a transparent closure, as in Cycles), so the layer is
                # weighted by the transmittance that reaches it; what passes on is
                # scaled by the layer's transparency.
                t_here = trans[yy, xx]
                lw = t_here
                trans[yy, xx] = t_here * (1.0 - op)
                keep = lw.max(axis=1) > 0
                ii, tt, bb, lw = ii[keep], tt[keep], bb[keep], lw[keep]
                yy, xx = yy[keep], xx[keep]
                # Grey transmittance so far: one column holds it exactly.
                lw = lw[:, :1] if grey else lw
                if diced:
                    with meter.stage("dice"):
                        n = _hit_levels(scene, rast, ii, tt, bb, options.shading_rate)
                        ij, iw = _microvertex_refs(bb, n.astype(np.float64))
                        dense = _dense_ids(ii, tt, tri_ids, finest, n)
                        step = (DICE_GRID // n)[:, None]
                        gi = ij[..., 0].astype(np.int64) * step
                        gj = ij[..., 1].astype(np.int64) * step
                        keys = _pack_key(dense[:, None], gi, gj)
                    if refiner is not None:
                        # Refined together with the next layers' hits (one evaluation
                        # of the static programs per batch, not per layer).
                        pending.append((sx, sy, yy, xx, ii, tt, bb, lw, n, dense, gi, gj,
                                        keys, iw))
                        n_pending += len(ii)
                        n_hits += len(ii)
                        if n_pending >= DETAIL_BATCH_HITS:
                            flush_detail()
                    else:
                        with meter.stage("dice"):
                            ids = entries.ids(keys)
                        n_hits += len(ii)
                        splat(sx, sy, yy, xx, ids, iw, lw)
                else:
                    ids = entries.ids((n_hits + np.arange(len(ii)))[:, None])
                    iw = np.ones((len(ii), 1))
                    hit_inst.append(ii), hit_tri.append(tt), hit_bary.append(bb)
                    n_hits += len(ii)
                    splat(sx, sy, yy, xx, ids, iw, lw)
                done = 1.0 - trans.mean(axis=2) >= options.opacity_threshold
                trans[done] = 0.0
                if opacity is None or done[lay.instance > 0].all():
                    break
            if agree is not None:
                agree.misses(hit0)
            # What no surface covers sees the background.
            with meter.stage("splat"):
                seen = trans.max(axis=2) > 0
                yy, xx = np.nonzero(seen if cells is None else seen & cells)
                bw = trans[yy, xx]
                for sel, pid, f in _splat(flt, offs, sx[xx], sy[yy], w, h):
                    if target is not None:
                        keep = target[pid]
                        sel, pid, f = sel[keep], pid[keep], f[keep]
                    for c in range(3):
                        background[:, c] += np.bincount(pid, weights=bw[sel, c] * f,
                                                        minlength=npix)
        flush_detail()
        # Shading samples: the keys some entry uses, numbered densely in key order.
        with meter.stage("coalesce"):
            pix, smp, wgt, ukey = entries.result()
        with meter.stage("samples"):
            if diced:
                s_dense, s_i, s_j = _unpack_key(ukey)
                by_id = np.array(list(tri_ids), dtype=np.int64)  # ids are insertion order
                s_inst, s_tri = by_id[s_dense] // (1 << 27), by_id[s_dense] % (1 << 27)
                s_bary = np.stack([s_i, s_j], axis=1).astype(np.float64) / DICE_GRID
                # What uniform dicing at each triangle's finest level would have made.
                nt = np.asarray(finest, dtype=np.int64)
                diced_count = int(np.sum((nt + 1) * (nt + 2) // 2))
            else:
                all_inst = np.concatenate(hit_inst) if hit_inst else np.zeros(0, np.int64)
                all_tri = np.concatenate(hit_tri) if hit_tri else np.zeros(0, np.int64)
                all_bary = np.concatenate(hit_bary) if hit_bary else np.zeros((0, 2))
                s_inst, s_tri, s_bary = all_inst[ukey], all_tri[ukey], all_bary[ukey]
                diced_count = n_hits
            # Each pixel's own filter mass: the added passes count where they were taken.
            norm_pix = np.full(npix, norm)
            if target is not None:
                norm_pix[target] += norm_extra
            wgt = _columns(wgt, 3) / norm_pix[pix, None] if colored else wgt[:, 0] / norm_pix[pix]
            background /= norm_pix[:, None]
    finally:
        rast.release()
    if not colored:
        background = background[:, 0].copy()
    alpha = 1.0 - (background if background.ndim == 1 else background.mean(axis=1))
    return Visibility(
        width=w, height=h, instances=rast.layout.instances,
        sample_instance=s_inst.astype(np.int32), sample_triangle=s_tri.astype(np.int32),
        sample_bary=np.asarray(s_bary, dtype=np.float64),
        entry_pixel=pix, entry_sample=smp.astype(np.int64), entry_weight=wgt,
        background_weight=background, alpha=alpha.reshape(h, w),
        stats={"passes": len(passes), "subpixel_samples": len(passes) * npix
               + (len(extra) * int(target.sum()) if target is not None else 0),
               "hits": n_hits, "layers": layers_used, "diced_samples": diced_count,
               "shading_samples": int(len(ukey)), "raw_entries": int(entries.raw),
               "coalesce_flushes": entries.flushes,
               "filter": [flt.type, flt.width], "colored_weights": colored,
               "uses_time": uses_time, "uses_lens": uses_lens,
               **({"detail": refiner.stats(detail_groups)} if refiner is not None else {}),
               **({"adaptive": adaptive} if adaptive else {})})


_KEY_I = DICE_GRID + 1
#: Distinct triangles one bake may dice (keys fit in int64).
MAX_DICED_TRIANGLES = (2 ** 63 - 1) // (_KEY_I * _KEY_I)


def _pack_key(dense, i, j) -> np.ndarray:
    """One int64 per micro-vertex: (dense triangle id, grid i, grid j)."""
    return (dense.astype(np.int64) * _KEY_I + i) * _KEY_I + j


def _nearest_finer(bary: np.ndarray, n: np.ndarray, dense: np.ndarray,
                   split) -> np.ndarray:
    """The key of each hit's nearest micro-vertex when its triangle is diced ``split``
    times finer than its level ``n`` (no finer than :data:`MAX_DICE`)."""
    nf = n * split
    nf = np.where(nf <= MAX_DICE, nf, n)
    ij, wf = _microvertex_refs(bary, nf.astype(np.float64))
    step = (DICE_GRID // nf)[:, None]
    keys = _pack_key(dense[:, None], ij[..., 0].astype(np.int64) * step,
                     ij[..., 1].astype(np.int64) * step)
    return keys[np.arange(len(keys)), np.argmax(wf, axis=1)]


def _key_points(keys: np.ndarray, tri_ids: dict[int, int]
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(instance index, triangle, barycentrics) of dice-grid keys."""
    d, i, j = _unpack_key(keys)
    by_id = np.fromiter(tri_ids, dtype=np.int64, count=len(tri_ids))  # insertion order
    tk = by_id[d]
    return tk // (1 << 27), tk % (1 << 27), np.stack([i, j], axis=1) / DICE_GRID


def _unpack_key(key: np.ndarray):
    j = key % _KEY_I
    rest = key // _KEY_I
    return rest // _KEY_I, rest % _KEY_I, j


def _dense_ids(inst: np.ndarray, tri: np.ndarray, ids: dict[int, int], finest: list[int],
               levels: np.ndarray) -> np.ndarray:
    """Dense ids of (instance, triangle) pairs, numbered as they first appear; records
    each triangle's finest dice level."""
    tk = inst.astype(np.int64) * (1 << 27) + tri
    uk, inv = np.unique(tk, return_inverse=True)
    out = np.empty(len(uk), dtype=np.int64)
    for n, k in enumerate(uk.tolist()):
        d = ids.get(k)
        if d is None:
            d = ids[k] = len(ids)
            finest.append(1)
        out[n] = d
    if len(ids) > MAX_DICED_TRIANGLES:
        raise ValueError(f"{len(ids)} diced triangles: the hider handles at most "
                         f"{MAX_DICED_TRIANGLES} at a shading rate above 0")
    top = np.zeros(len(uk), dtype=np.int64)
    np.maximum.at(top, inv, levels)
    for d, t in zip(out.tolist(), top.tolist()):
        if t > finest[d]:
            finest[d] = t
    return out[inv]
