"""The reference hider: subpixel visibility to shading samples and filter weights.

For every pass (one jitter, lens position and shutter time) the rasteriser returns the
depth layers under each pixel of an image with a guard band.  Layers are composited
front to back with the static opacity of each hit (scalar or RGB) until the accumulated
opacity reaches the threshold; what is left sees the background.  Each hit refers to
shading samples: itself when the shading rate is 0, otherwise the three micro-vertices
of the micro-triangle it falls in (a triangle is diced into ``n`` segments per edge so
that a segment spans about ``rate`` pixels), with interpolation weights.  Every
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

MAX_DICE = 64  # segments per triangle edge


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


def _dice_levels(scene: SceneSnapshot, rast: Rasterizer, inst_idx: np.ndarray,
                 tri: np.ndarray, rate: float) -> np.ndarray:
    """Segments per edge for the given (instance, triangle) pairs, from their pixel size."""
    cam = scene.camera
    view = np.linalg.inv(cam.matrix_world)
    proj = projection_matrix(cam, scene.render)
    w, h = scene.render.width, scene.render.height
    levels = np.ones(len(tri), dtype=np.int64)
    for k in np.unique(inst_idx):
        sel = inst_idx == k
        inst = rast._by_name[rast.layout.instances[k]]
        mesh = scene.meshes[inst.mesh]
        corners = mesh.positions[mesh.triangles[tri[sel]]].astype(np.float64)  # (n,3,3)
        m = proj @ view @ inst.matrix_world
        hom = np.concatenate([corners, np.ones(corners.shape[:2] + (1,))], -1) @ m.T
        wcl = np.maximum(hom[..., 3:4], 1e-9)
        xy = hom[..., :2] / wcl
        px = np.stack([(xy[..., 0] + 1) * 0.5 * w, (1 - xy[..., 1]) * 0.5 * h], -1)
        edges = np.stack([np.linalg.norm(px[:, 1] - px[:, 0], axis=-1),
                          np.linalg.norm(px[:, 2] - px[:, 1], axis=-1),
                          np.linalg.norm(px[:, 0] - px[:, 2], axis=-1)], -1).max(-1)
        levels[sel] = np.clip(np.ceil(edges / rate), 1, MAX_DICE).astype(np.int64)
    return levels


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
    if passes is None:
        passes = pass_samples(scene, plan_for(scene, options.spp, options.seed))
    layers_wanted = options.max_layers if opacity is not None else 1
    rast = Rasterizer(ctx, scene, margin=margin)
    # Candidate pixel offsets a sample can reach: pixel p gets sample s when
    # |p + 0.5 - x_s| <= radius in x and y.
    reach = int(math.ceil(flt.radius + 0.5))
    offs = np.arange(-reach, reach + 1)
    keys_all, wts_all, pix_all = [], [], []
    bg_pix, bg_w = [], []
    norm = 0.0
    colored = False
    hits_total = 0
    layers_used = 0
    try:
        for ps in passes:
            gw, gh = rast.width, rast.height
            # Sample positions in image raster coordinates (guard band: negative / >= w).
            sx = np.arange(gw) - margin + ps.jitter[0]
            sy = np.arange(gh) - margin + ps.jitter[1]
            # Filter mass of one pass for an interior pixel (same for all: shared jitter).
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
                    if not np.allclose(op, op[:, :1]):
                        colored = True
                else:
                    op = np.ones((len(ii), 3))
                t_here = trans[yy, xx]
                wlayer = t_here * op
                trans[yy, xx] = t_here * (1.0 - op)
                keep = wlayer.max(axis=1) > 0
                hits_total += int(keep.sum())
                keys_all.append((ii[keep], tt[keep], bb[keep]))
                wts_all.append(wlayer[keep])
                pix_all.append((sx[xx[keep]], sy[yy[keep]]))
                done = 1.0 - trans.mean(axis=2) >= options.opacity_threshold
                trans[done] = 0.0
                if opacity is None or done[lay.instance > 0].all():
                    break
            # What no surface covers sees the background.
            yy, xx = np.nonzero(trans.max(axis=2) > 0)
            bg_pix.append((sx[xx], sy[yy]))
            bg_w.append(trans[yy, xx])
        # ---- shading samples
        inst = np.concatenate([k[0] for k in keys_all]) if keys_all else np.zeros(0, np.int64)
        tri = np.concatenate([k[1] for k in keys_all]) if keys_all else np.zeros(0, np.int64)
        bary = np.concatenate([k[2] for k in keys_all]) if keys_all else np.zeros((0, 2))
        lw = np.concatenate(wts_all) if wts_all else np.zeros((0, 3))
        hx = np.concatenate([p[0] for p in pix_all]) if pix_all else np.zeros(0)
        hy = np.concatenate([p[1] for p in pix_all]) if pix_all else np.zeros(0)
        if options.shading_rate > 0 and len(tri):
            n = _dice_levels(scene, rast, inst, tri, options.shading_rate)
            ij, iw = _microvertex_refs(bary, n)
            # Micro-vertex key: (instance, triangle, level, i, j) packed, then made unique.
            key = (((inst[:, None] * (1 << 27) + tri[:, None]) * (MAX_DICE + 1)
                    + ij[..., 0].astype(np.int64)) * (MAX_DICE + 1)
                   + ij[..., 1].astype(np.int64))
            uniq, ref = np.unique(key.ravel(), return_inverse=True)
            ref = ref.reshape(-1, 3)
            first = np.zeros(len(uniq), dtype=np.int64)
            first[ref.ravel()] = np.repeat(np.arange(len(tri)), 3)
            fi = np.zeros(len(uniq), dtype=np.int64)
            fi[ref.ravel()] = np.tile(np.arange(3), len(tri))
            s_inst = inst[first]
            s_tri = tri[first]
            s_ij = ij[first, fi]
            s_n = n[first].astype(np.float64)
            s_bary = s_ij / s_n[:, None]
            hit_refs, hit_w = ref, iw
            _, first_tri = np.unique(inst * (1 << 27) + tri, return_index=True)
            diced = int(np.sum((n[first_tri] + 1) * (n[first_tri] + 2) // 2))
        else:
            s_inst, s_tri, s_bary = inst, tri, bary
            hit_refs = np.arange(len(tri))[:, None]
            hit_w = np.ones((len(tri), 1))
            diced = len(tri)
        # ---- filter splat: every hit to the pixels its filter reaches
        e_pix, e_smp, e_w = [], [], []
        for oy in offs:
            for ox in offs:
                px = np.floor(hx).astype(np.int64) + ox
                py = np.floor(hy).astype(np.int64) + oy
                f = flt.weight(px + 0.5 - hx, py + 0.5 - hy)
                ok = (f > 0) & (px >= 0) & (px < w) & (py >= 0) & (py < h)
                if not ok.any():
                    continue
                pid = (py * w + px)[ok]
                for c in range(hit_refs.shape[1]):
                    e_pix.append(pid)
                    e_smp.append(hit_refs[ok, c])
                    e_w.append(lw[ok] * (f[ok] * hit_w[ok, c])[:, None])
        pix = np.concatenate(e_pix) if e_pix else np.zeros(0, np.int64)
        smp = np.concatenate(e_smp) if e_smp else np.zeros(0, np.int64)
        wgt = np.concatenate(e_w) / norm if e_w else np.zeros((0, 3))
        # ---- background
        bx = np.concatenate([p[0] for p in bg_pix]) if bg_pix else np.zeros(0)
        by = np.concatenate([p[1] for p in bg_pix]) if bg_pix else np.zeros(0)
        bw = np.concatenate(bg_w) if bg_w else np.zeros((0, 3))
        background = np.zeros((w * h, 3))
        for oy in offs:
            for ox in offs:
                px = np.floor(bx).astype(np.int64) + ox
                py = np.floor(by).astype(np.int64) + oy
                f = flt.weight(px + 0.5 - bx, py + 0.5 - by)
                ok = (f > 0) & (px >= 0) & (px < w) & (py >= 0) & (py < h)
                pid = (py * w + px)[ok]
                for c in range(3):
                    background[:, c] += np.bincount(pid, weights=bw[ok, c] * f[ok],
                                                    minlength=w * h)
        background /= norm
    finally:
        rast.release()
    subpixel = len(passes) * w * h
    if not colored:
        wgt = wgt[:, 0].copy() if len(wgt) else np.zeros(0)
        background = background[:, 0].copy()
    alpha = 1.0 - (background if background.ndim == 1 else background.mean(axis=1))
    return Visibility(
        width=w, height=h, instances=rast.layout.instances,
        sample_instance=s_inst.astype(np.int32), sample_triangle=s_tri.astype(np.int32),
        sample_bary=np.asarray(s_bary, dtype=np.float64),
        entry_pixel=pix, entry_sample=smp, entry_weight=wgt,
        background_weight=background, alpha=alpha.reshape(h, w),
        stats={"passes": len(passes), "subpixel_samples": subpixel, "hits": hits_total,
               "layers": layers_used, "diced_samples": diced,
               "shading_samples": int(len(s_tri)), "raw_entries": int(len(pix)),
               "filter": [flt.type, flt.width], "colored_weights": colored})
