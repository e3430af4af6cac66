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
result is the same linear combination Cycles estimates with its filter.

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
from .camera import projection_matrix
from .filters import pixel_filter
from .raster import PassSample, Rasterizer

# opacity(instance_index, triangle, bary) -> (N,) or (N, 3) opacity in [0, 1]
OpacityFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]

#: Every dice level divides this grid, so a micro-vertex is keyed by its grid coordinates
#: and vertices shared by two levels are one shading sample.
DICE_GRID = 3 * 2 ** 14
#: Allowed segments per edge: 2^k and 3 * 2^k (from 2 on, consecutive levels differ by
#: at most 1.5x, so the nearest is within sqrt(1.5) of the segments a hit needs).
DICE_LEVELS = np.array(sorted({2 ** k for k in range(15)} | {3 * 2 ** k for k in range(15)}),
                       dtype=np.int64)
MAX_DICE = int(DICE_LEVELS[-1])  # == DICE_GRID: segments per edge at most


@dataclass
class HiderOptions:
    """Sampling options of the hider (the bake's visibility knobs)."""

    spp: int = 16
    shading_rate: float = 0.0  # pixels per micro-polygon edge; 0 = one sample per hit
    max_layers: int = 8  # transparency depth
    opacity_threshold: float = 0.996
    seed: int = 0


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
    for k in np.unique(inst_idx):
        sel = np.nonzero(inst_idx == k)[0]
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


class _Entries:
    """Raw IFB entries keyed by shading-sample key, coalesced as they accumulate."""

    def __init__(self, npix: int, coalesce: bool) -> None:
        self.npix = npix
        self.coalesce_enabled = coalesce
        self.pix: list[np.ndarray] = []
        self.key: list[np.ndarray] = []
        self.w: list[np.ndarray] = []
        self.pending = 0
        self.raw = 0

    def add(self, pix: np.ndarray, key: np.ndarray, w: np.ndarray) -> None:
        self.pix.append(pix)
        self.key.append(key)
        self.w.append(w)
        self.pending += len(pix)
        self.raw += len(pix)
        if self.coalesce_enabled and self.pending > 4_000_000:
            self.coalesce()

    def coalesce(self) -> None:
        """Sum entries that share (pixel, key)."""
        if not self.pix:
            return
        pix = np.concatenate(self.pix)
        key = np.concatenate(self.key)
        w = np.concatenate(self.w)
        if self.coalesce_enabled and len(pix):
            ukey, kid = np.unique(key, return_inverse=True)
            comb = kid.astype(np.int64) * self.npix + pix
            ucomb, inv = np.unique(comb, return_inverse=True)
            w = np.stack([np.bincount(inv, weights=w[:, c], minlength=len(ucomb))
                          for c in range(w.shape[1])], axis=1)
            pix = ucomb % self.npix
            key = ukey[ucomb // self.npix]
        self.pix, self.key, self.w = [pix], [key], [w]
        self.pending = 0

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        self.coalesce()
        if not self.pix:
            return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3))
        return self.pix[0], self.key[0], self.w[0]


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
              passes: list[PassSample] | None = None) -> Visibility:
    """Compute visibility for a scene: shading samples, filter-weighted entries, alpha.

    ``opacity`` gives the static opacity of hits; ``None`` means an opaque scene, which
    renders a single depth layer (no peeling).
    """
    from .sampling import pass_samples, plan_for

    flt = pixel_filter(scene.render.filter_type, scene.render.filter_width)
    margin = int(math.ceil(flt.radius))
    w, h = scene.render.width, scene.render.height
    npix = w * h
    if passes is None:
        passes = pass_samples(scene, plan_for(scene, options.spp, options.seed))
    uses_time = any(p.time != 0.0 for p in passes)
    uses_lens = any(p.lens != (0.0, 0.0) for p in passes)
    layers_wanted = options.max_layers if opacity is not None else 1
    diced = options.shading_rate > 0
    rast = Rasterizer(ctx, scene, margin=margin)
    # Pixel p gets sample s when |p + 0.5 - x_s| <= radius in x and y.
    reach = int(math.ceil(flt.radius + 0.5))
    offs = np.arange(-reach, reach + 1)
    entries = _Entries(npix, coalesce=diced)
    background = np.zeros((npix, 3))
    # Rate 0: every hit is its own shading sample (descriptor kept per hit).
    hit_inst, hit_tri, hit_bary = [], [], []
    n_hits = 0
    norm = 0.0
    colored = False
    layers_used = 0
    tri_ids: dict[int, int] = {}  # (instance, triangle) -> dense id in the keys
    finest: list[int] = []  # dense id -> finest level its hits used
    try:
        for ps in passes:
            gw, gh = rast.width, rast.height
            sx = np.arange(gw) - margin + ps.jitter[0]
            sy = np.arange(gh) - margin + ps.jitter[1]
            # Filter mass of one pass for any pixel (the jitter is shared by the pass).
            fx = flt.weight_1d(offs + 0.5 - ps.jitter[0])
            fy = flt.weight_1d(offs + 0.5 - ps.jitter[1])
            norm += float(fx.sum() * fy.sum())
            trans = np.ones((gh, gw, 3))
            for depth, lay in enumerate(rast.iter_layers(ps, layers=layers_wanted)):
                layers_used = max(layers_used, depth + 1)
                # A subpixel sample whose opacity reached the threshold is opaque: its
                # transmittance was zeroed, so later layers add nothing there.
                hit = (lay.instance > 0) & (trans.max(axis=2) > 0)
                if not hit.any():
                    break
                yy, xx = np.nonzero(hit)
                ii = lay.instance[yy, xx].astype(np.int64) - 1
                tt = lay.triangle[yy, xx].astype(np.int64)
                bb = lay.bary[yy, xx].astype(np.float64)
                if opacity is not None:
                    op = np.asarray(opacity(ii, tt, bb), dtype=np.float64)
                    op = np.clip(np.nan_to_num(op, nan=1.0), 0.0, 1.0)
                    if op.ndim == 1:
                        op = np.repeat(op[:, None], 3, axis=1)
                    if not colored and not np.allclose(op, op[:, :1]):
                        colored = True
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
                hx, hy = sx[xx[keep]], sy[yy[keep]]
                if diced:
                    n = _hit_levels(scene, rast, ii, tt, bb, options.shading_rate)
                    ij, iw = _microvertex_refs(bb, n.astype(np.float64))
                    dense = _dense_ids(ii, tt, tri_ids, finest, n)
                    step = (DICE_GRID // n)[:, None]
                    keys = _pack_key(dense[:, None], ij[..., 0].astype(np.int64) * step,
                                     ij[..., 1].astype(np.int64) * step)
                else:
                    keys = (n_hits + np.arange(len(ii)))[:, None]
                    iw = np.ones((len(ii), 1))
                    hit_inst.append(ii), hit_tri.append(tt), hit_bary.append(bb)
                n_hits += len(ii)
                for sel, pid, f in _splat(flt, offs, hx, hy, w, h):
                    for c in range(keys.shape[1]):
                        entries.add(pid, keys[sel, c], lw[sel] * (f * iw[sel, c])[:, None])
                done = 1.0 - trans.mean(axis=2) >= options.opacity_threshold
                trans[done] = 0.0
                if opacity is None or done[lay.instance > 0].all():
                    break
            # What no surface covers sees the background.
            yy, xx = np.nonzero(trans.max(axis=2) > 0)
            bw = trans[yy, xx]
            for sel, pid, f in _splat(flt, offs, sx[xx], sy[yy], w, h):
                for c in range(3):
                    background[:, c] += np.bincount(pid, weights=bw[sel, c] * f,
                                                    minlength=npix)
        pix, key, wgt = entries.arrays()
        # Shading samples: the keys some entry uses, numbered densely.
        ukey, smp = np.unique(key, return_inverse=True)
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
        wgt = wgt / norm
        background /= norm
    finally:
        rast.release()
    if not colored:
        wgt = wgt[:, 0].copy()
        background = background[:, 0].copy()
    alpha = 1.0 - (background if background.ndim == 1 else background.mean(axis=1))
    return Visibility(
        width=w, height=h, instances=rast.layout.instances,
        sample_instance=s_inst.astype(np.int32), sample_triangle=s_tri.astype(np.int32),
        sample_bary=np.asarray(s_bary, dtype=np.float64),
        entry_pixel=pix, entry_sample=smp.astype(np.int64), entry_weight=wgt,
        background_weight=background, alpha=alpha.reshape(h, w),
        stats={"passes": len(passes), "subpixel_samples": len(passes) * npix,
               "hits": n_hits, "layers": layers_used, "diced_samples": diced_count,
               "shading_samples": int(len(ukey)), "raw_entries": int(entries.raw),
               "filter": [flt.type, flt.width], "colored_weights": colored,
               "uses_time": uses_time, "uses_lens": uses_lens})


_KEY_I = DICE_GRID + 1
#: Distinct triangles one bake may dice (keys fit in int64).
MAX_DICED_TRIANGLES = (2 ** 63 - 1) // (_KEY_I * _KEY_I)


def _pack_key(dense, i, j) -> np.ndarray:
    """One int64 per micro-vertex: (dense triangle id, grid i, grid j)."""
    return (dense.astype(np.int64) * _KEY_I + i) * _KEY_I + j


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
