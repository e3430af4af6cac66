"""The indirect-framebuffer gather on the GPU: one compute invocation per pixel.

Each pixel walks its CSR list of ``(shading sample, weight)`` entries and sums the
shaded colours (no atomics, no point rasterisation: llvmpipe is slow at those and fast at
compute).  Coarse levels read one entry per 4x4 or 2x2 block (or per pixel) with the
block's total weight, and fill the block.  The numpy definition is
:func:`lightspeed.compiler.bake.ifb.resolve`; this must equal it.

:class:`GatherDescription` is the plain description of the buffers; :class:`GpuGather`
owns the GL objects and releases them in :meth:`GpuGather.release`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LOCAL_SIZE = 256

_SRC = """
#version 430
layout(local_size_x = %(local)d) in;
layout(std430, binding = 0) readonly buffer Offsets { uint offsets[]; };
layout(std430, binding = 1) readonly buffer Samples { uint samples[]; };
layout(std430, binding = 2) readonly buffer Weights { float weights[]; };
layout(std430, binding = 3) readonly buffer Colors { float colors[]; };
layout(std430, binding = 4) readonly buffer Background { float background[]; };
layout(std430, binding = 5) writeonly buffer Image { vec4 image[]; };
layout(std430, binding = 6) readonly buffer LevelSamples { int level_samples[]; };
layout(std430, binding = 7) readonly buffer LevelWeights { float level_weights[]; };
layout(std430, binding = 8) readonly buffer LevelBackground { float level_background[]; };
uniform int u_width;
uniform int u_height;
uniform int u_block;      // 0: full level; 4, 2, 1: coarse level block size
uniform vec3 u_bg_color;
uniform float u_alpha_scale;

vec3 wt(uint i, bool rgb_weights) {
    return rgb_weights ? vec3(weights[3u * i], weights[3u * i + 1u], weights[3u * i + 2u])
                       : vec3(weights[i]);
}

void main() {
    uint p = gl_GlobalInvocationID.x;
    if (p >= uint(u_width * u_height)) return;
    const bool RGB = %(rgb)s;
    vec3 c = vec3(0.0);
    vec3 bgw;
    if (u_block == 0) {
        for (uint e = offsets[p]; e < offsets[p + 1u]; ++e) {
            uint s = samples[e];
            c += wt(e, RGB) * vec3(colors[3u * s], colors[3u * s + 1u], colors[3u * s + 2u]);
        }
        bgw = RGB ? vec3(background[3u * p], background[3u * p + 1u], background[3u * p + 2u])
                  : vec3(background[p]);
    } else {
        int x = int(p) %% u_width, y = int(p) / u_width;
        int bw = (u_width + u_block - 1) / u_block;
        uint b = uint((y / u_block) * bw + x / u_block);
        int s = level_samples[b];
        vec3 w = RGB ? vec3(level_weights[3u * b], level_weights[3u * b + 1u],
                            level_weights[3u * b + 2u])
                     : vec3(level_weights[b]);
        if (s >= 0) {
            uint us = uint(s);
            c = w * vec3(colors[3u * us], colors[3u * us + 1u], colors[3u * us + 2u]);
        }
        bgw = RGB ? vec3(level_background[3u * b], level_background[3u * b + 1u],
                         level_background[3u * b + 2u])
                  : vec3(level_background[b]);
    }
    c += bgw * u_bg_color;
    float alpha = 1.0 - (bgw.x + bgw.y + bgw.z) / 3.0;
    image[p] = vec4(c, alpha * u_alpha_scale + (1.0 - u_alpha_scale));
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


class GpuGather:
    """Uploads one IFB and gathers shaded colours into an RGBA image on the GPU."""

    def __init__(self, ctx, ifb) -> None:
        self.ctx = ctx
        self.desc = GatherDescription(ifb.width, ifb.height, ifb.entries,
                                      len(ifb.order) if ifb.order is not None else 0,
                                      ifb.colored)
        self._res: list = []
        try:
            src = _SRC % {"local": LOCAL_SIZE, "rgb": "true" if ifb.colored else "false"}
            self.prog = self._keep(ctx.compute_shader(src))
            self.offsets = self._buf(ifb.offsets.astype(np.uint32))
            self.samples = self._buf(ifb.sample.astype(np.uint32))
            self.weights = self._buf(ifb.weight.astype(np.float32))
            self.background = self._buf(ifb.background.astype(np.float32))
            self.levels = [(self._buf(ifb.level_sample[k].astype(np.int32)),
                            self._buf(ifb.level_weight[k].astype(np.float32)),
                            self._buf(ifb.level_background[k].astype(np.float32)))
                           for k in range(len(ifb.level_sample))]
            self.image = self._keep(ctx.buffer(reserve=self.desc.pixels * 16))
        except Exception:
            self.release()
            raise

    def _keep(self, obj):
        self._res.append(obj)
        return obj

    def _buf(self, a: np.ndarray):
        data = np.ascontiguousarray(a).tobytes()
        return self._keep(self.ctx.buffer(data if data else b"\0\0\0\0"))

    def release(self) -> None:
        """Release the GL buffers and program."""
        for obj in reversed(self._res):
            obj.release()
        self._res.clear()

    def run(self, colors_buffer, background_color, level: int = 3,
            film_transparent: bool = False) -> None:
        """Gather into ``self.image`` from a GL buffer of per-sample RGB (float32 x 3)."""
        if colors_buffer.size < max(self.desc.samples, 1) * 12 and self.desc.samples:
            raise ValueError(f"colour buffer holds {colors_buffer.size // 12} samples, the IFB "
                             f"references {self.desc.samples}")
        block = 0 if level >= 3 else (4, 2, 1)[level]
        lv = self.levels[min(level, 2)] if self.levels else (self.background,) * 3
        for binding, buf in enumerate((self.offsets, self.samples, self.weights, colors_buffer,
                                       self.background, self.image, *lv)):
            buf.bind_to_storage_buffer(binding)
        self.prog["u_width"].value = self.desc.width
        self.prog["u_height"].value = self.desc.height
        self.prog["u_block"].value = block
        self.prog["u_bg_color"].value = tuple(float(x) for x in background_color)
        self.prog["u_alpha_scale"].value = 1.0 if film_transparent else 0.0
        groups = (self.desc.pixels + LOCAL_SIZE - 1) // LOCAL_SIZE
        self.prog.run(groups)

    def read(self) -> np.ndarray:
        """The last gathered image, (H, W, 4) float32, row 0 at the top."""
        return np.frombuffer(self.image.read(), dtype=np.float32).reshape(
            self.desc.height, self.desc.width, 4).copy()
