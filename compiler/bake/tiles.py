"""Screen-space tiling of oversized caches (paper 5.1).

When a cache would exceed the memory budget, the image is cut into square tiles (a
multiple of 4 pixels, so the coarse refinement blocks never straddle two tiles), each
with the indirect-framebuffer entries of its pixels and the list of the shading samples
they reference.  A sample seen by two tiles is listed by both (its channels are copied
when the tile is streamed in).  Listing samples in their global order keeps each
tile's samples grouped by material and ordered by refinement level, so a level is still
a prefix of each material's samples within a tile.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .ifb import IndirectFramebuffer, resolve


@dataclass(frozen=True)
class Tile:
    """One tile: a pixel rectangle ``[x0, x1) x [y0, y1)`` and the samples it needs."""

    x0: int
    y0: int
    x1: int
    y1: int
    samples: np.ndarray  # sorted global (ordered) shading-sample ids
    entries: int


def tile_bytes(ifb: IndirectFramebuffer, bytes_per_sample: np.ndarray, x0: int, y0: int,
               x1: int, y1: int) -> tuple[int, np.ndarray, int]:
    """Bytes a tile needs on the device, its sample list and its entry count."""
    w = ifb.width
    rows = [ifb.offsets[y * w + x0:y * w + x1 + 1] for y in range(y0, y1)]
    spans = [(r[0], r[-1]) for r in rows]
    idx = np.concatenate([np.arange(a, b) for a, b in spans]) if spans else np.zeros(0, int)
    samples = np.unique(ifb.sample[idx]) if len(idx) else np.zeros(0, np.int64)
    wbytes = 12 if ifb.colored else 4
    size = int(len(idx) * (4 + wbytes) + (x1 - x0) * (y1 - y0) * (8 + 16)
               + bytes_per_sample[samples].sum() + len(samples) * 12)
    return size, samples, int(len(idx))


def plan_tiles(ifb: IndirectFramebuffer, bytes_per_sample: np.ndarray,
               budget_bytes: int, min_size: int = 16) -> list[Tile]:
    """One tile for the whole image when it fits the budget, else the largest square
    tiles (halving from the image size) that each fit."""
    w, h = ifb.width, ifb.height
    size = max(w, h)
    size = (size + 3) // 4 * 4
    while True:
        tiles, fits = [], True
        for y0 in range(0, h, size):
            for x0 in range(0, w, size):
                x1, y1 = min(x0 + size, w), min(y0 + size, h)
                nbytes, samples, entries = tile_bytes(ifb, bytes_per_sample, x0, y0, x1, y1)
                if nbytes > budget_bytes and size > min_size:
                    fits = False
                    break
                tiles.append(Tile(x0, y0, x1, y1, samples.astype(np.int64), entries))
            if not fits:
                break
        if fits:
            return tiles
        size = max(min_size, (size // 2 + 3) // 4 * 4)


def tile_ifb(ifb: IndirectFramebuffer, tile: Tile) -> IndirectFramebuffer:
    """The IFB of one tile alone, its samples renumbered to the tile's list."""
    w = ifb.width
    tw, th = tile.x1 - tile.x0, tile.y1 - tile.y0
    lut = np.full(int(tile.samples.max()) + 1 if len(tile.samples) else 1, -1, np.int64)
    lut[tile.samples] = np.arange(len(tile.samples))
    counts, samples, weights, bgs = [], [], [], []
    for y in range(tile.y0, tile.y1):  # a row of a tile is one contiguous CSR span
        p0, p1 = y * w + tile.x0, y * w + tile.x1
        a, b = ifb.offsets[p0], ifb.offsets[p1]
        counts.append(np.diff(ifb.offsets[p0:p1 + 1]))
        samples.append(lut[ifb.sample[a:b]])
        weights.append(ifb.weight[a:b])
        bgs.append(ifb.background[p0:p1])
    offsets = np.zeros(tw * th + 1, np.int64)
    np.cumsum(np.concatenate(counts), out=offsets[1:])
    levels_s, levels_w, levels_b = [], [], []
    for k, blk in enumerate((4, 2, 1)):
        bw = -(-w // blk)
        ys = range(tile.y0 // blk, -(-tile.y1 // blk))
        xs = range(tile.x0 // blk, -(-tile.x1 // blk))
        ids = np.array([y * bw + x for y in ys for x in xs], dtype=np.int64)
        s = ifb.level_sample[k][ids].astype(np.int64)
        levels_s.append(np.where(s >= 0, lut[np.maximum(s, 0)], -1).astype(np.int32))
        levels_w.append(ifb.level_weight[k][ids])
        levels_b.append(ifb.level_background[k][ids])
    return IndirectFramebuffer(
        width=tw, height=th, offsets=offsets,
        sample=np.concatenate(samples).astype(np.uint32) if samples else np.zeros(0, np.uint32),
        weight=np.concatenate(weights) if weights else np.zeros(0, np.float32),
        background=np.concatenate(bgs).astype(np.float32),
        level_sample=levels_s, level_weight=levels_w, level_background=levels_b,
        prefix=[], order=np.arange(len(tile.samples)))


def resolve_tiled(ifb: IndirectFramebuffer, tiles: list[Tile], colors: np.ndarray,
                  background_color: np.ndarray, level: int = 3) -> np.ndarray:
    """The image from streamed tiles; equal to :func:`ifb.resolve` on the whole cache."""
    out = np.zeros((ifb.height, ifb.width, 3))
    for t in tiles:
        sub = tile_ifb(ifb, t)
        # Coarse blocks stay on the image grid: tile corners are multiples of 4.
        out[t.y0:t.y1, t.x0:t.x1] = resolve(sub, colors[t.samples], background_color, level)
    return out
