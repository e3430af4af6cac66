"""The indirect-framebuffer gather on the GPU: compute shaders, no atomics.

The full level runs one invocation per pixel: each pixel walks its CSR list of
``(shading sample, weight)`` entries and sums the shaded colours (no atomics, no point
rasterisation: llvmpipe is slow at those and fast at compute).  The coarse levels (one
entry per 4x4 or 2x2 block, or per pixel, with the block's total weight) run one
invocation per *block*: it reads the block's record once -- sample, weight and
background packed in one or two ``vec4`` -- and fills the block's pixels.  On llvmpipe
every storage-buffer load is a scalar, bounds-checked load per lane, so reading once
per block instead of once per pixel is what makes level 0 cheap (at 960x540: about
2 ms instead of 15).  The numpy definition is :func:`lightspeed.compiler.bake.ifb.resolve`;
this must equal it.

:class:`GatherDescription` is the plain description of the buffers; :class:`GpuGather`
owns the GL objects and releases them in :meth:`GpuGather.release`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LOCAL_SIZE = 256
BLOCK_LOCAL_SIZE = 64  # coarse levels: one invocation per block (fewer invocations)
LEVEL_BLOCKS = (4, 2, 1)  # as lightspeed.compiler.bake.ifb.LEVEL_BLOCKS

FULL_SRC = """
#version 430
layout(local_size_x = %(local)d) in;
layout(std430, binding = 0) readonly buffer Offsets { uint offsets[]; };
layout(std430, binding = 1) readonly buffer Samples { uint samples[]; };
layout(std430, binding = 2) readonly buffer Weights { float weights[]; };
layout(std430, binding = 3) readonly buffer Colors { float colors[]; };
layout(std430, binding = 4) readonly buffer Background { float background[]; };
layout(std430, binding = 5) writeonly buffer Image { vec4 image[]; };
uniform int u_width;
uniform int u_height;
uniform vec3 u_bg_color;
uniform float u_alpha_scale;

void main() {
    uint p = gl_GlobalInvocationID.x;
    if (p >= uint(u_width * u_height)) return;
    const bool RGB = %(rgb)s;
    vec3 c = vec3(0.0);
    uint e1 = offsets[p + 1u];
    for (uint e = offsets[p]; e < e1; ++e) {
        uint s = samples[e];
        vec3 w = RGB ? vec3(weights[3u * e], weights[3u * e + 1u], weights[3u * e + 2u])
                     : vec3(weights[e]);
        c += w * vec3(colors[3u * s], colors[3u * s + 1u], colors[3u * s + 2u]);
    }
    vec3 bgw = RGB ? vec3(background[3u * p], background[3u * p + 1u], background[3u * p + 2u])
                   : vec3(background[p]);
    c += bgw * u_bg_color;
    float alpha = 1.0 - (bgw.x + bgw.y + bgw.z) / 3.0;
    image[p] = vec4(c, alpha * u_alpha_scale + (1.0 - u_alpha_scale));
}
"""

# One record per block: mono weights (sample bits, weight, background, 0); RGB weights
# two vec4: (sample bits, weight rgb), (background rgb, 0).
BLOCK_SRC = """
#version 430
layout(local_size_x = %(local)d) in;
layout(std430, binding = 3) readonly buffer Colors { float colors[]; };
layout(std430, binding = 5) writeonly buffer Image { vec4 image[]; };
layout(std430, binding = 6) readonly buffer Records { vec4 records[]; };
uniform int u_width;
uniform int u_height;
uniform int u_block;
uniform vec3 u_bg_color;
uniform float u_alpha_scale;

void main() {
    int bw = (u_width + u_block - 1) / u_block;
    int bh = (u_height + u_block - 1) / u_block;
    uint b = gl_GlobalInvocationID.x;
    if (b >= uint(bw * bh)) return;
    const bool RGB = %(rgb)s;
    vec4 r0 = records[RGB ? 2u * b : b];
    int s = floatBitsToInt(r0.x);
    vec3 w, bgw;
    if (RGB) {
        w = r0.yzw;
        bgw = records[2u * b + 1u].xyz;
    } else {
        w = vec3(r0.y);
        bgw = vec3(r0.z);
    }
    vec3 c = vec3(0.0);
    if (s >= 0) {
        uint us = uint(s);
        c = w * vec3(colors[3u * us], colors[3u * us + 1u], colors[3u * us + 2u]);
    }
    c += bgw * u_bg_color;
    float alpha = 1.0 - (bgw.x + bgw.y + bgw.z) / 3.0;
    vec4 v = vec4(c, alpha * u_alpha_scale + (1.0 - u_alpha_scale));
    int x0 = (int(b) %% bw) * u_block, y0 = (int(b) / bw) * u_block;
    int x1 = min(x0 + u_block, u_width), y1 = min(y0 + u_block, u_height);
    for (int y = y0; y < y1; ++y) {
        for (int x = x0; x < x1; ++x) image[y * u_width + x] = v;
    }
}
"""


@dataclass(frozen=True)
class GatherDescription:
    """Sizes and formats of the gather's buffers (plain data, no GL objects)."""

    width: int
    height: int
    entries: int
    samples: int
    rgb_weights: bool

    @property
    def pixels(self) -> int:
        """Number of pixels."""
        return self.width * self.height

    def blocks(self, level: int) -> int:
        """Blocks of a coarse level (0..2)."""
        b = LEVEL_BLOCKS[level]
        return (-(-self.width // b)) * (-(-self.height // b))


def records_rgb(ifb) -> bool:
    """Whether the coarse-level records need RGB weights (RGB weights or backgrounds)."""
    return any(np.ndim(ifb.level_weight[k]) == 2 or np.ndim(ifb.level_background[k]) == 2
               for k in range(len(ifb.level_sample)))


def level_records(ifb, level: int, rgb: bool) -> np.ndarray:
    """The packed per-block records of coarse ``level`` (float32; see ``BLOCK_SRC``)."""
    s = np.ascontiguousarray(ifb.level_sample[level], dtype=np.int32).view(np.float32)
    w = np.asarray(ifb.level_weight[level], dtype=np.float32)
    bg = np.asarray(ifb.level_background[level], dtype=np.float32)
    if not rgb:
        rec = np.zeros((len(s), 4), np.float32)
        rec[:, 0], rec[:, 1], rec[:, 2] = s, w, bg
        return rec.reshape(-1)
    rec = np.zeros((len(s), 8), np.float32)
    rec[:, 0] = s
    rec[:, 1:4] = w if w.ndim == 2 else w[:, None]
    rec[:, 4:7] = bg if bg.ndim == 2 else bg[:, None]
    return rec.reshape(-1)


class GpuGather:
    """Uploads one IFB and gathers shaded colours into an RGBA image on the GPU."""

    def __init__(self, ctx, ifb) -> None:
        self.ctx = ctx
        self.desc = GatherDescription(ifb.width, ifb.height, ifb.entries,
                                      len(ifb.order) if ifb.order is not None else 0,
                                      ifb.colored)
        self._res: list = []
        self._nbytes = 0
        try:
            rgb = "true" if ifb.colored else "false"
            self.prog = self._keep(ctx.compute_shader(FULL_SRC % {"local": LOCAL_SIZE,
                                                                   "rgb": rgb}))
            self.offsets = self._buf(ifb.offsets.astype(np.uint32))
            self.samples = self._buf(ifb.sample.astype(np.uint32))
            self.weights = self._buf(ifb.weight.astype(np.float32))
            self.background = self._buf(ifb.background.astype(np.float32))
            rgb_records = records_rgb(ifb)
            self.block_prog = self._keep(ctx.compute_shader(BLOCK_SRC % {
                "local": BLOCK_LOCAL_SIZE, "rgb": "true" if rgb_records else "false"}))
            self.levels = [self._buf(level_records(ifb, k, rgb_records))
                           for k in range(len(ifb.level_sample))]
            self.image = self._keep(ctx.buffer(reserve=max(self.desc.pixels, 1) * 16))
            self._nbytes += max(self.desc.pixels, 1) * 16
        except Exception:
            self.release()
            raise

    @property
    def gpu_bytes(self) -> int:
        """Bytes of the gather's GL buffers (IFB, level records and the image)."""
        return self._nbytes

    def _keep(self, obj):
        self._res.append(obj)
        return obj

    def _buf(self, a: np.ndarray):
        data = np.ascontiguousarray(a).tobytes()
        self._nbytes += max(len(data), 4)
        return self._keep(self.ctx.buffer(data if data else b"\0\0\0\0"))

    def release(self) -> None:
        """Release the GL buffers and programs."""
        for obj in reversed(self._res):
            obj.release()
        self._res.clear()

    def run(self, colors_buffer, background_color, level: int = 3,
            film_transparent: bool = False) -> None:
        """Gather into ``self.image`` from a GL buffer of per-sample RGB (float32 x 3)."""
        if colors_buffer.size < max(self.desc.samples, 1) * 12 and self.desc.samples:
            raise ValueError(f"colour buffer holds {colors_buffer.size // 12} samples, the IFB "
                             f"references {self.desc.samples}")
        bg = tuple(float(x) for x in background_color)
        alpha_scale = 1.0 if film_transparent else 0.0
        if level < 3 and self.levels:
            lv = min(level, len(self.levels) - 1)
            prog = self.block_prog
            colors_buffer.bind_to_storage_buffer(3)
            self.image.bind_to_storage_buffer(5)
            self.levels[lv].bind_to_storage_buffer(6)
            prog["u_block"].value = LEVEL_BLOCKS[lv]
            count = self.desc.blocks(lv)
            local = BLOCK_LOCAL_SIZE
        else:
            prog = self.prog
            for binding, buf in enumerate((self.offsets, self.samples, self.weights,
                                           colors_buffer, self.background, self.image)):
                buf.bind_to_storage_buffer(binding)
            count = self.desc.pixels
            local = LOCAL_SIZE
        prog["u_width"].value = self.desc.width
        prog["u_height"].value = self.desc.height
        prog["u_bg_color"].value = bg
        prog["u_alpha_scale"].value = alpha_scale
        if count:
            prog.run((count + local - 1) // local)

    def read(self) -> np.ndarray:
        """The last gathered image, (H, W, 4) float32, row 0 at the top."""
        img = np.empty((self.desc.height, self.desc.width, 4), np.float32)
        if img.size:
            self.image.read_into(img, size=img.nbytes)
        return img

