"""Tile streaming for caches larger than the GPU memory budget (paper section 5.1).

A cache the baker tiled (``compiler.bake.tiles``: ``len(bake.tiles) > 1``) does not
stay resident on the GPU.  :class:`TiledGLBackend` has the interface of
:class:`runtime.gl_backend.GLBackend` (``shade``, ``gather``, ``visibility``,
``gpu_bytes``, ``release``, ``ctx``) and holds one GL buffer of cache data, the *arena*,
of at most ``capacity = max(budget, largest unit)`` bytes (it grows to what the stages
need; a unit exceeds the budget only where the planner's minimum tile does), plus one
call's light records: that is the bound on GPU memory for cache data (``gpu_bytes()``
reports the ``peak``; the shadow BVH, scene geometry, is counted apart).  Every stage
streams through the arena:

* ``shade``: each material's level prefix in contiguous chunks of as many samples as
  the arena holds (channels, visibility rows and output of one chunk), each shaded
  once and read back.  Shading per tile instead (a tile's samples compacted, skipping
  those an earlier tile shaded) does the same arithmetic plus a gather and a scatter
  per tile, and in more, smaller dispatches: ``bench/tiles_bench.py`` measures both
  (480x270 on llvmpipe, shading the full level: 60-80 ms chunked, 74-108 ms per tile).
  The shading output goes back to the CPU anyway (the session's light cache sums it
  there), so nothing is gained by keeping a tile's colours on the GPU for its gather.
* ``gather``: per *unit* (a rectangle of the image), its IFB part (the CSR lists at the
  full level, the packed block records at a coarse level, samples renumbered to the
  unit's list), the colours of the samples it references, and its image; one dispatch
  of the same compute shaders ``runtime.gather.GpuGather`` runs, then the rectangle is
  read back into the image.  The units of a level are the coarsest of: the whole
  image, the bands of tile rows, the tiles, whose data fits the budget.  A coarse
  level's data is small (one record per block), so levels 0 and 1 usually stream in
  one unit, as fast as a resident cache; the full level streams tile by tile.
* ``visibility``: on the GPU tracer, shadow rays in chunks of points whose rays fit the
  budget (the arena is released for it: the tracer's buffers take its place); on the
  CPU tracer (``shadow_device``), all at once, in host memory, the arena kept.

The output is the untiled backend's, bit for bit: each sample is shaded by the same
kernel with the same inputs, and each pixel sums the same entries in the same order.
Tile corners are multiples of 4 pixels, so coarse blocks never straddle two units.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any, Sequence

import numpy as np

from lightspeed.compiler.backends import glsl_kernel
from lightspeed.compiler.backends import numpy_backend as nb
from lightspeed.compiler.bake.cache import CacheError
from lightspeed.compiler.bake.ifb import LEVEL_BLOCKS, LEVELS
from lightspeed.compiler.bake.tiles import Tile, tile_ifb

from . import gather as _gather
from .gl_backend import SSBO_ALIGN, GLBackendBase


def aligned(nbytes: int) -> int:
    """``nbytes`` rounded up to the storage-buffer offset alignment."""
    return -(-int(nbytes) // SSBO_ALIGN) * SSBO_ALIGN


@dataclass(frozen=True)
class StreamUnit:
    """One rectangle ``[x0, x1) x [y0, y1)`` gathered by one dispatch at one level.

    ``parts``: its buffers in binding order (the full level: offsets, samples, weights,
    background; a coarse level: the block records); ``samples``: the global ids of the
    colours it reads, in its own numbering (None: every sample, unrenumbered).
    """

    x0: int
    y0: int
    x1: int
    y1: int
    parts: tuple[np.ndarray, ...]
    samples: np.ndarray | None
    colors: int  # number of colours it reads

    @property
    def width(self) -> int:
        """Width in pixels."""
        return self.x1 - self.x0

    @property
    def height(self) -> int:
        """Height in pixels."""
        return self.y1 - self.y0

    @property
    def nbytes(self) -> int:
        """Arena bytes: parts, colours and image, each at an aligned offset."""
        return (sum(aligned(max(p.nbytes, 4)) for p in self.parts)
                + aligned(max(self.colors * 12, 4))
                + aligned(max(self.width * self.height, 1) * 16))


def _rect_entries(ifb: Any, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    """Indices of the CSR entries of the pixels of a rectangle (rows are contiguous)."""
    w = ifb.width
    spans = [(int(ifb.offsets[y * w + x0]), int(ifb.offsets[y * w + x1])) for y in range(y0, y1)]
    return (np.concatenate([np.arange(a, b) for a, b in spans]) if spans
            else np.zeros(0, np.int64))


def _block_ids(width: int, block: int, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    """Global block indices of a rectangle at a coarse level, row by row."""
    bw = -(-width // block)
    ys = np.arange(y0 // block, -(-y1 // block))
    xs = np.arange(x0 // block, -(-x1 // block))
    return (ys[:, None] * bw + xs[None, :]).ravel()


class TiledGLBackend(GLBackendBase):
    """:class:`GLBackend`'s interface over a tiled cache, streamed through one arena
    buffer (see the module docstring).

    ``budget_bytes`` defaults to the bake's ``memory_budget_mb``; ``shadow_device``
    ("auto", "cpu" or "gpu"): where shadow rays are traced (``GLBackendBase``).
    """

    def __init__(self, bake: Any, ctx: Any = None, budget_bytes: int | None = None,
                 shadow_device: str = "auto") -> None:
        super().__init__(bake, ctx, shadow_device)
        self._arena = None
        self._arena_bytes = 0
        self._temp_bytes = 0  # transient buffers of the call in progress
        self._peak = 0
        try:
            ifb = bake.ifb
            self.budget = int(budget_bytes if budget_bytes is not None
                              else bake.options.memory_budget_mb * 2 ** 20)
            self.tiles = list(bake.tiles) if len(bake.tiles) > 1 else \
                [Tile(0, 0, ifb.width, ifb.height, np.arange(self.n), ifb.entries)]
            self._check_tiles()
            self._rgb_records = _gather.records_rgb(ifb)
            self._full_prog = self._keep(self.ctx.compute_shader(_gather.FULL_SRC % {
                "local": _gather.LOCAL_SIZE, "rgb": "true" if ifb.colored else "false"}))
            self._block_prog = self._keep(self.ctx.compute_shader(_gather.BLOCK_SRC % {
                "local": _gather.BLOCK_LOCAL_SIZE,
                "rgb": "true" if self._rgb_records else "false"}))
            self.units = [self._plan(level) for level in range(LEVELS)]
            # Enough for the budget and for the largest unit (a tile at the planner's
            # minimum size may exceed the budget).
            self.capacity = max([self.budget] + [u.nbytes for us in self.units for u in us])
        except Exception:
            self.release()
            raise

    # ------------------------------------------------------------------ planning

    def _check_tiles(self) -> None:
        """Refuse a tile plan that would gather wrongly (a damaged or foreign cache)."""
        w, h = self.bake.ifb.width, self.bake.ifb.height
        cover = np.zeros((h, w), np.int32)
        for k, t in enumerate(self.tiles):
            if not (0 <= t.x0 < t.x1 <= w and 0 <= t.y0 < t.y1 <= h) or t.x0 % 4 or t.y0 % 4:
                raise CacheError(f"tile {k} [{t.x0}, {t.x1}) x [{t.y0}, {t.y1}) is not a "
                                 f"rectangle of the {w}x{h} image with corners on the 4-pixel"
                                 f" grid; the cache is damaged: bake again")
            cover[t.y0:t.y1, t.x0:t.x1] += 1
        if (cover != 1).any():
            y, x = np.argwhere(cover != 1)[0]
            raise CacheError(f"the tiles cover pixel ({x}, {y}) {cover[y, x]} times, not once; "
                             f"the cache is damaged: bake again")

    def _rects(self) -> list[list[tuple[int, int, int, int]]]:
        """Candidate partitions of the image, coarsest first: whole, tile rows, tiles."""
        w, h = self.bake.ifb.width, self.bake.ifb.height
        tiles = [(t.x0, t.y0, t.x1, t.y1) for t in self.tiles]
        out = [[(0, 0, w, h)]]
        rows = sorted({(t[1], t[3]) for t in tiles})

        def spans_width(r: tuple[int, int]) -> bool:  # the row's tiles cover [0, w)
            x = 0
            for x0, x1 in sorted((t[0], t[2]) for t in tiles if (t[1], t[3]) == r):
                if x0 != x:
                    return False
                x = x1
            return x == w

        if 1 < len(rows) < len(tiles) and all(spans_width(r) for r in rows):
            out.append([(0, y0, w, y1) for y0, y1 in rows])
        if len(tiles) > 1:
            out.append(tiles)
        return out

    def _plan(self, level: int) -> list[StreamUnit]:
        """The units of ``level``: the coarsest partition whose units fit the budget."""
        ifb = self.bake.ifb
        coarse = level < LEVELS - 1 and len(ifb.level_sample) > 0
        candidates = self._rects()
        for i, rects in enumerate(candidates):
            last = i == len(candidates) - 1
            if coarse:
                units = [self._coarse_unit(min(level, len(ifb.level_sample) - 1), *r)
                         for r in rects]
                if last or max(u.nbytes for u in units) <= self.budget:
                    return units
            elif last or max(self._full_estimate(*r) for r in rects) <= self.budget:
                return [self._full_unit(*r) for r in rects]
        raise AssertionError("unreachable: the last partition is always taken")

    def _rect_sample_bound(self, x0: int, y0: int, x1: int, y1: int) -> int:
        """An upper bound on the samples a rectangle references (its tiles' lists)."""
        if (x0, y0, x1, y1) == (0, 0, self.bake.ifb.width, self.bake.ifb.height):
            return self.n
        return sum(len(t.samples) for t in self.tiles
                   if t.x0 >= x0 and t.x1 <= x1 and t.y0 >= y0 and t.y1 <= y1)

    def _full_estimate(self, x0: int, y0: int, x1: int, y1: int) -> int:
        """Arena bytes of a rectangle's full-level unit, from counts alone (an upper bound)."""
        ifb = self.bake.ifb
        p = (x1 - x0) * (y1 - y0)
        w = ifb.width
        e = sum(int(ifb.offsets[y * w + x1] - ifb.offsets[y * w + x0]) for y in range(y0, y1))
        wb = 12 if ifb.colored else 4
        bgb = 12 if np.ndim(ifb.background) == 2 else 4
        s = self._rect_sample_bound(x0, y0, x1, y1)
        return (aligned(max((p + 1) * 4, 4)) + aligned(max(e * 4, 4)) + aligned(max(e * wb, 4))
                + aligned(max(p * bgb, 4)) + aligned(max(s * 12, 4)) + aligned(max(p, 1) * 16))

    def _full_unit(self, x0: int, y0: int, x1: int, y1: int) -> StreamUnit:
        ifb = self.bake.ifb
        if (x0, y0, x1, y1) == (0, 0, ifb.width, ifb.height):
            sub, samples = ifb, None  # the cache itself, in its own numbering
            ncol = self.n
        else:
            tile = next((t for t in self.tiles if (t.x0, t.y0, t.x1, t.y1) == (x0, y0, x1, y1)),
                        None)
            samples = tile.samples if tile is not None else \
                np.unique(ifb.sample[_rect_entries(ifb, x0, y0, x1, y1)]).astype(np.int64)
            try:
                sub = tile_ifb(ifb, Tile(x0, y0, x1, y1, samples, 0))
            except IndexError:  # an entry's sample is past the end of the list
                sub = None
            ncol = len(samples)
            if sub is None or (sub.entries and int(sub.sample.max()) >= ncol):  # -1: unlisted
                raise CacheError(f"tile [{x0}, {x1}) x [{y0}, {y1}): its pixels reference "
                                 f"shading samples its sample list lacks; the cache is "
                                 f"damaged: bake again")
        parts = (np.ascontiguousarray(sub.offsets, np.uint32),
                 np.ascontiguousarray(sub.sample, np.uint32),
                 np.ascontiguousarray(sub.weight, np.float32),
                 np.ascontiguousarray(sub.background, np.float32))
        return StreamUnit(x0, y0, x1, y1, parts, samples, ncol)

    def _coarse_unit(self, level: int, x0: int, y0: int, x1: int, y1: int) -> StreamUnit:
        ifb = self.bake.ifb
        ids = _block_ids(ifb.width, LEVEL_BLOCKS[level], x0, y0, x1, y1)
        s = np.asarray(ifb.level_sample[level])[ids].astype(np.int64)
        samples = np.unique(s[s >= 0])  # only what the level references
        local = np.where(s >= 0, np.searchsorted(samples, np.maximum(s, 0)), -1)
        part = SimpleNamespace(level_sample={level: local.astype(np.int32)},
                               level_weight={level: np.asarray(ifb.level_weight[level])[ids]},
                               level_background={level: np.asarray(
                                   ifb.level_background[level])[ids]})
        rec = _gather.level_records(part, level, self._rgb_records)
        return StreamUnit(x0, y0, x1, y1, (rec,), samples, len(samples))

    # ------------------------------------------------------------------ memory

    def _note(self) -> None:
        self._peak = max(self._peak, self._arena_bytes + self._temp_bytes)

    def _arena_buffer(self, nbytes: int):
        """The arena, made (or grown) to hold at least ``nbytes``.

        It grows by powers of two up to :attr:`capacity`, so a generous budget over a
        small cache holds what the cache needs, not the budget.
        """
        if self._arena is not None and self._arena_bytes < nbytes:
            self._drop_arena()
        if self._arena is None:
            size = max(min(self.capacity, 1 << max(int(nbytes) - 1, 1).bit_length()),
                       int(nbytes), SSBO_ALIGN)
            self._arena = self.ctx.buffer(reserve=size)
            self._arena_bytes = size
            self._note()
        return self._arena

    def _drop_arena(self) -> None:
        if self._arena is not None:
            self._arena.release()
            self._arena = None
            self._arena_bytes = 0

    def gpu_bytes(self) -> dict[str, int]:
        """Bytes held in GL buffers now, by use, with ``peak``: the most streamed bytes
        (arena plus a call's transient buffers) ever held at once, and ``budget``."""
        out = {"arena": self._arena_bytes, "transient": self._temp_bytes,
               "shadow_bvh": self._tracer.desc.gpu_bytes if self._tracer is not None else 0}
        out["total"] = sum(out.values())
        out["peak"] = self._peak
        out["budget"] = self.budget
        return out

    def release(self) -> None:
        """Release every GL object (and the context when this backend made it)."""
        self._drop_arena()
        super().release()

    # ------------------------------------------------------------------ shading

    def _segments(self, level: int, materials: set[int] | None,
                  first_rows: dict[int, int] | None = None
                  ) -> list[tuple[int, slice | np.ndarray]]:
        """What to shade: per material, samples (local to the material) of the level's
        prefix from its first row on, as a slice or an index array.  Here: each prefix,
        once, in order."""
        out = []
        for k, mb in enumerate(self.bake.materials):
            count = mb.prefix[level] if level < LEVELS - 1 else mb.count
            first = min(first_rows.get(k, 0), count) if first_rows else 0
            if count > first and (materials is None or k in materials):
                out.append((k, slice(first, count)))
        return out

    def shade(self, level: int, lights: Sequence[nb.LightInstance],
              vis: Sequence[np.ndarray | None], params: dict, emission: bool,
              materials: set[int] | None = None, coarse_vis: bool = False,
              first_rows: dict[int, int] | None = None) -> np.ndarray:
        """Colours ``(n, 3)`` of ``lights`` (plus emission) over the level's samples of
        ``materials`` (indices; None: every material), streamed in arena-sized chunks
        (``coarse_vis`` changes nothing here: chunks upload only the rows they shade).

        Samples outside the level's prefix of each shaded material, and below its
        ``first_rows`` entry, are 0.
        """
        lights = list(lights)
        programs = tuple(dict.fromkeys(li.program for li in lights))
        out = np.zeros((self.n, 3), np.float32)
        vis = [None if v is None else np.asarray(v) for v in vis]
        shadowed = bool(lights) and any(v is not None for v in vis[:len(lights)])
        rows = sum(li.samples for li in lights) if shadowed else 1  # 1: a row of ones
        lbuf = None
        try:
            for k, sel in self._segments(level, materials, first_rows):
                mb = self.bake.materials[k]
                prog, kern = self._kernel(k, programs)
                self._set_params(prog, kern, params)
                if lbuf is None:  # the same light records for every material's kernel
                    records = kern.pack_lights(lights).tobytes()
                    lbuf = self.ctx.buffer(records)
                    self._temp_bytes += len(records)
                    self._note()
                # Channels, visibility rows, output, and the bake index when scattered.
                per = (mb.layout.scalars * 4 + rows * 4 + 12
                       + (0 if isinstance(sel, slice) else 4) + (12 if kern.normals else 0))
                step = max(1, (self.capacity - 4 * SSBO_ALIGN) // per)
                if isinstance(sel, slice):
                    chunks = [slice(a, min(a + step, sel.stop))
                              for a in range(sel.start, sel.stop, step)]
                else:
                    chunks = [sel[a:a + step] for a in range(0, len(sel), step)]
                for part in chunks:
                    self._shade_chunk(prog, kern, mb, part, lights, vis, shadowed, emission,
                                      lbuf, out)
        finally:
            if lbuf is not None:
                lbuf.release()
                self._temp_bytes = 0
        return out

    def _shade_chunk(self, prog, kern, mb, part: slice | np.ndarray, lights, vis,
                     shadowed: bool, emission: bool, lbuf, out: np.ndarray) -> None:
        """Shade one chunk of material ``mb``: ``part``, a slice of its samples or their
        indices (local to the material), into ``out`` (global rows)."""
        contiguous = isinstance(part, slice)
        g = slice(part.start + mb.start, part.stop + mb.start) if contiguous else \
            np.asarray(part) + mb.start
        m = (part.stop - part.start) if contiguous else len(part)
        chans = np.ascontiguousarray(mb.channels[part], dtype=np.float32)
        if shadowed:
            vrows = glsl_kernel.visibility_rows(
                lights, [None if v is None else v[g] for v in vis], m)
        else:
            vrows = np.ones(m, np.float32)  # read with a row stride of 0
        # The samples' bake indices (their light-sample rotation) when not contiguous.
        gidx = None if contiguous else np.ascontiguousarray(g, dtype=np.uint32)
        # The lights' normals, as the channels (a world light's frame).
        normals = self._light_normals(g) if kern.normals else None
        c_off = 0
        v_off = c_off + aligned(max(chans.nbytes, 4))
        o_off = v_off + aligned(max(vrows.nbytes, 4))
        i_off = o_off + aligned(m * 12)
        n_off = i_off + (aligned(gidx.nbytes) if gidx is not None else 0)
        arena = self._arena_buffer(n_off + (aligned(normals.nbytes) if normals is not None
                                            else 0))
        if normals is not None:
            arena.write(normals, offset=n_off)
            arena.bind_to_storage_buffer(6, offset=n_off, size=max(normals.nbytes, 12))
        if chans.nbytes:
            arena.write(chans, offset=c_off)
        arena.write(vrows, offset=v_off)
        if gidx is not None:
            arena.write(gidx, offset=i_off)
            arena.bind_to_storage_buffer(5, offset=i_off, size=max(gidx.nbytes, 4))
        arena.bind_to_storage_buffer(0, offset=c_off, size=max(chans.nbytes, 4))
        lbuf.bind_to_storage_buffer(1)
        arena.bind_to_storage_buffer(2, offset=o_off, size=m * 12)
        arena.bind_to_storage_buffer(3, offset=v_off, size=vrows.nbytes)
        arena.bind_to_storage_buffer(4, offset=c_off, size=max(chans.nbytes, 4))  # unused base
        self._dispatch(prog, kern, m, 0, len(lights), m if shadowed else 0, emission,
                       first_index=g.start if contiguous else 0, use_index=not contiguous)
        res = np.empty((m, 3), np.float32)
        arena.read_into(res, size=m * 12, offset=o_off)
        out[g] = res

    # ------------------------------------------------------------------ gather

    def gather(self, colors: np.ndarray, level: int, background, transparent: bool
               ) -> np.ndarray:
        """The image of ``level`` from per-sample colours, unit by unit."""
        colors = np.ascontiguousarray(colors, dtype=np.float32)
        ifb = self.bake.ifb
        img = np.empty((ifb.height, ifb.width, 4), np.float32)
        bg = tuple(float(x) for x in background)
        alpha_scale = 1.0 if transparent else 0.0
        level = min(level, LEVELS - 1)
        coarse = level < LEVELS - 1 and len(ifb.level_sample) > 0
        for u in self.units[level]:
            arena = self._arena_buffer(u.nbytes)
            offs, off = [], 0
            for p in u.parts:
                if p.nbytes:
                    arena.write(p, offset=off)
                offs.append((off, max(p.nbytes, 4)))
                off += aligned(max(p.nbytes, 4))
            cols = colors if u.samples is None else colors[u.samples]
            if cols.nbytes:
                arena.write(cols, offset=off)
            col = (off, max(cols.nbytes, 4))
            off += aligned(col[1])
            image = (off, max(u.width * u.height, 1) * 16)
            arena.bind_to_storage_buffer(3, offset=col[0], size=col[1])
            arena.bind_to_storage_buffer(5, offset=image[0], size=image[1])
            if coarse:
                lv = min(level, len(ifb.level_sample) - 1)
                prog = self._block_prog
                arena.bind_to_storage_buffer(6, offset=offs[0][0], size=offs[0][1])
                prog["u_block"].value = LEVEL_BLOCKS[lv]
                count = -(-u.width // LEVEL_BLOCKS[lv]) * -(-u.height // LEVEL_BLOCKS[lv])
                local = _gather.BLOCK_LOCAL_SIZE
            else:
                prog = self._full_prog
                for binding, (o, size) in zip((0, 1, 2, 4), offs):
                    arena.bind_to_storage_buffer(binding, offset=o, size=size)
                count = u.width * u.height
                local = _gather.LOCAL_SIZE
            prog["u_width"].value = u.width
            prog["u_height"].value = u.height
            prog["u_bg_color"].value = bg
            prog["u_alpha_scale"].value = alpha_scale
            if count:
                prog.run((count + local - 1) // local)
                pixels = u.width * u.height * 16
                if u.width == ifb.width:  # whole rows: read straight into the image
                    arena.read_into(img[u.y0:u.y1], size=pixels, offset=image[0])
                else:
                    part = np.empty((u.height, u.width, 4), np.float32)
                    arena.read_into(part, size=pixels, offset=image[0])
                    img[u.y0:u.y1, u.x0:u.x1] = part
        return img

    # ------------------------------------------------------------------ shadows

    def _visibility_chunk(self, samples: int, points: int) -> int:
        """Points per tracer call: their rays' buffers (P, Ng, receiver flag, bake
        index, one visibility per light sample) fit the arena's bytes."""
        step = max(1, self.capacity // (32 + 4 * samples))
        self._temp_bytes = min(step, max(points, 1)) * (32 + 4 * samples)
        self._note()
        return step

    def _rays_chunk(self, points: int) -> int:
        """Points per GLSL ray-making call for the CPU tracer: their buffers
        (:attr:`RAY_BYTES` a point) fit the arena's bytes."""
        step = max(1, self.capacity // self.RAY_BYTES)
        self._temp_bytes = min(step, max(points, 1)) * self.RAY_BYTES
        self._note()
        return step

    def visibility(self, st: Any, points: dict, shadow_ctx: Any, receive,
                   subset: bool = False, index: np.ndarray | None = None,
                   first_sample: int = 0) -> np.ndarray | None:
        """Visibility ``(n, samples - first_sample)`` of one light, traced in
        budget-sized chunks: on the GPU, or on the CPU from rays the GPU makes in chunks
        (the arena is released meanwhile either way; the next stage makes it again)."""
        if shadow_ctx is None or not st.light.cast_shadow:
            return super().visibility(st, points, shadow_ctx, receive, subset, index,
                                      first_sample)
        self._drop_arena()
        try:
            return super().visibility(st, points, shadow_ctx, receive, subset, index,
                                      first_sample)
        finally:
            self._temp_bytes = 0
