"""The indirect framebuffer: coalesced, culled, ordered for progressive refinement.

Paper sections 4.1, 4.2 and 5.2.  Every pixel is a fixed linear combination of shading
sample colours plus a background term.  Building the IFB from the hider's raw entries:

1. *coalesce*: entries for the same shading sample at the same pixel are summed;
1b. *prune* (lossy, bounded): entries lighter than ``min_weight`` of their pixel's
   surface weight -- the far tails of the pixel filter, over a third of a Blackman-Harris
   IFB at 1e-4 -- are dropped and their weight given to the pixel's other entries in
   proportion, so every pixel keeps its total surface weight (alpha, flat fields and
   the coarse levels are unchanged) and moves by at most the pruned fraction times the
   spread of the colours it sees;
2. *cull*: shading samples no entry references are dropped, the rest renumbered;
3. *order*: entries of each pixel are sorted by weight (heaviest first) and stored as a
   CSR list; shading samples are renumbered so each refinement level needs a prefix:
   level 0 fills 4x4 blocks, level 1 2x2 blocks, level 2 uses one entry per pixel, and
   level 3 is the full list.  The coarse levels keep, per block, the heaviest entry of
   the block's first pixel, with the pixel's total surface weight, so brightness is kept.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

LEVEL_BLOCKS = (4, 2, 1)  # block sizes of levels 0, 1 and 2; level 3 is full
LEVELS = 4


@dataclass
class IndirectFramebuffer:
    """Per-pixel CSR lists of (shading sample, weight), plus refinement levels."""

    width: int
    height: int
    offsets: np.ndarray  # (P + 1,) int64 into sample/weight
    sample: np.ndarray  # (E,) uint32, into the ordered shading samples
    weight: np.ndarray  # (E,) or (E, 3) float32
    background: np.ndarray  # (P,) or (P, 3) float32: weight of the background
    # Coarse levels: per block, one shading sample (-1: none) and the weight to use.
    level_sample: list[np.ndarray] = field(default_factory=list)
    level_weight: list[np.ndarray] = field(default_factory=list)
    level_background: list[np.ndarray] = field(default_factory=list)
    prefix: list[int] = field(default_factory=list)  # samples each level needs
    order: np.ndarray | None = None  # ordered sample k = original sample order[k]
    # Samples grouped (by material): group g owns ordered samples
    # [group_offsets[g], group_offsets[g + 1]), of which level k needs the first
    # group_prefix[g, k].
    group_offsets: np.ndarray | None = None
    group_prefix: np.ndarray | None = None

    @property
    def entries(self) -> int:
        """Number of IFB entries (full level)."""
        return int(len(self.sample))

    @property
    def colored(self) -> bool:
        """Whether weights are RGB."""
        return self.weight.ndim == 2


def coalesce(pixel: np.ndarray, sample: np.ndarray, weight: np.ndarray,
             n_samples: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sum entries that share (pixel, sample); drop zero weights."""
    key = pixel.astype(np.int64) * max(n_samples, 1) + sample.astype(np.int64)
    uniq, inv = np.unique(key, return_inverse=True)
    if weight.ndim == 1:
        w = np.bincount(inv, weights=weight, minlength=len(uniq))
    else:
        w = np.stack([np.bincount(inv, weights=weight[:, c], minlength=len(uniq))
                      for c in range(weight.shape[1])], axis=1)
    keep = (w if w.ndim == 1 else w.max(axis=1)) > 0
    uniq, w = uniq[keep], w[keep]
    return uniq // max(n_samples, 1), uniq % max(n_samples, 1), w


def prune(pix: np.ndarray, smp: np.ndarray, w: np.ndarray, npix: int, min_weight: float
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, float]]:
    """Drop coalesced entries lighter than ``min_weight`` x their pixel's surface weight
    and rescale the pixel's kept entries so its surface weight (per channel) is kept.

    Returns the kept entries and ``{"pruned": count, "max_fraction": the largest share of
    a pixel's surface weight that was moved}``.
    """
    if min_weight <= 0.0 or len(pix) == 0:
        return pix, smp, w, {"pruned": 0, "max_fraction": 0.0}
    w2 = w[:, None] if w.ndim == 1 else w

    def per_pixel(sel) -> np.ndarray:  # (npix, channels) sums of the selected entries
        return np.stack([np.bincount(pix[sel], weights=w2[sel, c], minlength=npix)
                         for c in range(w2.shape[1])], axis=1)

    total_c = per_pixel(slice(None))
    total = total_c.sum(axis=1)
    drop = w2.sum(axis=1) < min_weight * total[pix]
    # A pixel whose entries would all go (more than 1/min_weight of them) keeps them.
    gone = (np.bincount(pix[~drop], minlength=npix) == 0) & (total > 0)
    drop &= ~gone[pix]
    if not drop.any():
        return pix, smp, w, {"pruned": 0, "max_fraction": 0.0}
    keep = ~drop
    kept_c = per_pixel(keep)
    scale = np.divide(total_c, kept_c, out=np.ones_like(total_c), where=kept_c > 0)
    w2 = w2[keep] * scale[pix[keep]]
    moved = total - kept_c.sum(axis=1)
    frac = np.divide(moved, total, out=np.zeros(npix), where=total > 0)
    out = w2[:, 0] if w.ndim == 1 else w2
    return pix[keep], smp[keep], out, {"pruned": int(drop.sum()),
                                       "max_fraction": float(frac.max())}


def build_ifb(width: int, height: int, pixel: np.ndarray, sample: np.ndarray,
              weight: np.ndarray, background: np.ndarray, n_samples: int,
              groups: np.ndarray | None = None, n_groups: int = 1,
              min_weight: float = 0.0, stats: dict | None = None) -> IndirectFramebuffer:
    """Coalesce, prune, cull and order raw entries into an IFB (see the module docstring).

    ``groups`` (per input sample, ``0 <= g < n_groups``) keeps samples of one group
    (material) contiguous; within a group they are ordered by refinement level.
    ``min_weight`` > 0 prunes entries lighter than that share of their pixel's surface
    weight (:func:`prune`; 0 keeps the IFB exact); what it did goes into ``stats``.
    Returns the IFB; ``ifb.order`` maps ordered shading samples to the input ones (the
    deep framebuffer is permuted with it).
    """
    npix = width * height
    pix, smp, w = coalesce(pixel, sample, weight, n_samples)
    pix, smp, w, pruned = prune(pix, smp, w, npix, min_weight)
    if stats is not None:
        stats.update({"ifb_pruned": pruned["pruned"],
                      "ifb_pruned_max_fraction": pruned["max_fraction"]})
    mag = w if w.ndim == 1 else w.sum(axis=1)
    # Sort by pixel, then by weight (heaviest first), ties by sample for determinism.
    idx = np.lexsort((smp, -mag, pix))
    pix, smp, w, mag = pix[idx], smp[idx], w[idx], mag[idx]
    counts = np.bincount(pix, minlength=npix)
    offsets = np.zeros(npix + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    total = np.zeros(npix) if w.ndim == 1 else np.zeros((npix, w.shape[1]))
    if w.ndim == 1:
        total = np.bincount(pix, weights=w, minlength=npix)
    else:
        for c in range(w.shape[1]):
            total[:, c] = np.bincount(pix, weights=w[:, c], minlength=npix)
    has = counts > 0
    top = np.full(npix, -1, dtype=np.int64)
    top[has] = smp[offsets[:-1][has]]
    # Coarse levels: block (bx, by) uses the first pixel of the block.
    lv_samples, lv_weights, lv_bg = [], [], []
    bg = background.reshape(npix, -1) if background.ndim == 2 else background
    for b in LEVEL_BLOCKS:
        ys = np.arange(0, height, b)
        xs = np.arange(0, width, b)
        rep = (ys[:, None] * width + xs[None, :]).ravel()
        lv_samples.append(top[rep])
        lv_weights.append(total[rep])
        lv_bg.append(bg[rep])
    # Order samples by the first level that needs them; culled ones never appear.
    first_level = np.full(n_samples, LEVELS, dtype=np.int64)
    for lvl, s in enumerate(lv_samples):
        s = s[s >= 0]
        first_level[s] = np.minimum(first_level[s], lvl)
    used = np.zeros(n_samples, dtype=bool)
    used[smp] = True
    first_level[used & (first_level == LEVELS)] = LEVELS - 1
    alive = np.nonzero(first_level < LEVELS)[0]
    grp = np.zeros(n_samples, dtype=np.int64) if groups is None else \
        np.asarray(groups, dtype=np.int64)
    order = alive[np.lexsort((alive, first_level[alive], grp[alive]))]
    remap = np.full(n_samples, -1, dtype=np.int64)
    remap[order] = np.arange(len(order))
    prefix = [int(np.sum(first_level[order] <= lvl)) for lvl in range(LEVELS)]
    og = grp[order]
    group_offsets = np.searchsorted(og, np.arange(n_groups + 1)).astype(np.int64)
    group_prefix = np.array([[int(np.sum(first_level[order[group_offsets[g]:
                                                          group_offsets[g + 1]]] <= lvl))
                              for lvl in range(LEVELS)] for g in range(n_groups)],
                            dtype=np.int64).reshape(n_groups, LEVELS)
    return IndirectFramebuffer(
        width=width, height=height, offsets=offsets,
        sample=remap[smp].astype(np.uint32), weight=w.astype(np.float32),
        background=np.asarray(background, dtype=np.float32),
        level_sample=[np.where(s >= 0, remap[np.maximum(s, 0)], -1).astype(np.int32)
                      for s in lv_samples],
        level_weight=[x.astype(np.float32) for x in lv_weights],
        level_background=[np.asarray(x, dtype=np.float32) for x in lv_bg],
        prefix=prefix, order=order, group_offsets=group_offsets,
        group_prefix=group_prefix)


def resolve(ifb: IndirectFramebuffer, colors: np.ndarray, background_color: np.ndarray,
            level: int = LEVELS - 1) -> np.ndarray:
    """The image (H, W, 3) from shading-sample colours (numpy definition of the gather).

    ``colors`` are per ordered shading sample, ``(S, 3)`` (only the level's prefix is
    read); ``background_color`` is RGB.
    """
    w, h = ifb.width, ifb.height
    npix = w * h
    bgc = np.asarray(background_color, dtype=np.float64).reshape(1, 3)
    if level >= LEVELS - 1:
        cw = ifb.weight.astype(np.float64)
        cw = cw[:, None] if cw.ndim == 1 else cw
        contrib = colors[ifb.sample].astype(np.float64) * cw
        pix = np.repeat(np.arange(npix), np.diff(ifb.offsets))
        img = np.stack([np.bincount(pix, weights=contrib[:, c], minlength=npix)
                        for c in range(3)], axis=1)
        bgw = ifb.background.astype(np.float64)
        img += (bgw[:, None] if bgw.ndim == 1 else bgw) * bgc
        return img.reshape(h, w, 3)
    b = LEVEL_BLOCKS[level]
    s = ifb.level_sample[level]
    wt = ifb.level_weight[level].astype(np.float64)
    wt = wt[:, None] if wt.ndim == 1 else wt
    col = np.where((s >= 0)[:, None], colors[np.maximum(s, 0)].astype(np.float64), 0.0) * wt
    bgw = ifb.level_background[level].astype(np.float64)
    col += (bgw[:, None] if bgw.ndim == 1 else bgw) * bgc
    bh, bw = -(-h // b), -(-w // b)
    blocks = col.reshape(bh, bw, 3)
    img = np.repeat(np.repeat(blocks, b, axis=0), b, axis=1)[:h, :w]
    return img
