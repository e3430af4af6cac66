"""The translucency pass on the GL device: the compute twin of the numpy definition
(``compiler/bake/translucency.py``: :func:`node_values`, :func:`gather_samples`).

Two compute passes over the bake's static lists: the accumulation up the hierarchy
(each node's area-weighted mean of its points' ``E / pi``; the points are in tree order,
so a node is a range) and the gather (per subsurface shading sample, its lookups with
the Burley profile evaluated from the current Radius, Scale and Weight:
``compiler/subsurface.BURLEY_GLSL``).  Buffers are made once and released by
:meth:`GLTranslucency.release`.

Known limit: on llvmpipe, lists of about 100k lookups per sample (the brute force of a
160x90 frame) come back truncated (measured; the default lists, a few hundred per
sample, are exact); not investigated yet.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from lightspeed.compiler.bake.translucency import WSUM_MIN, Translucency
from lightspeed.compiler.subsurface import BURLEY_GLSL

LOCAL_SIZE = 256

_ACCUMULATE = f"""
#version 430
layout(local_size_x = {LOCAL_SIZE}) in;
layout(std430, binding = 0) readonly buffer Lo {{ int node_lo[]; }};
layout(std430, binding = 1) readonly buffer Hi {{ int node_hi[]; }};
layout(std430, binding = 2) readonly buffer PArea {{ float point_area[]; }};
layout(std430, binding = 3) readonly buffer PVal {{ float point_val[]; }};
layout(std430, binding = 4) readonly buffer NArea {{ float node_area[]; }};
layout(std430, binding = 5) writeonly buffer NVal {{ float node_val[]; }};
uniform int n_nodes;
void main() {{
    int k = int(gl_GlobalInvocationID.x);
    if (k >= n_nodes) return;
    vec3 acc = vec3(0.0);
    for (int j = node_lo[k]; j < node_hi[k]; ++j) {{
        acc += point_area[j] * vec3(point_val[3 * j], point_val[3 * j + 1],
                                    point_val[3 * j + 2]);
    }}
    acc /= max(node_area[k], 1e-30);
    node_val[3 * k] = acc.x; node_val[3 * k + 1] = acc.y; node_val[3 * k + 2] = acc.z;
}}
"""

_GATHER = f"""
#version 430
layout(local_size_x = {LOCAL_SIZE}) in;
layout(std430, binding = 0) readonly buffer Off {{ int offsets[]; }};
layout(std430, binding = 1) readonly buffer LNode {{ int lookup_node[]; }};
layout(std430, binding = 2) readonly buffer LDist {{ float lookup_dist[]; }};
layout(std430, binding = 3) readonly buffer NArea {{ float node_area[]; }};
layout(std430, binding = 4) readonly buffer NVal {{ float node_val[]; }};
layout(std430, binding = 5) readonly buffer Params {{ float params[]; }};
layout(std430, binding = 6) writeonly buffer Out {{ float colors[]; }};
layout(std430, binding = 7) readonly buffer LG {{ float lookup_g[]; }};
uniform int n_samples;
uniform float spacing;
{BURLEY_GLSL}
vec3 at(int base, int i) {{ return vec3(params[base + 6 * i], params[base + 6 * i + 1],
                                         params[base + 6 * i + 2]); }}
void main() {{
    int i = int(gl_GlobalInvocationID.x);
    if (i >= n_samples) return;
    vec3 weight = at(0, i);
    vec3 d = burley_d(at(3, i));
    vec3 acc = vec3(0.0);
    vec3 back = vec3(0.0);
    vec3 wsum = vec3(0.0);
    for (int j = offsets[i]; j < offsets[i + 1]; ++j) {{
        int k = lookup_node[j];
        float g = lookup_g[j];
        float r = lookup_dist[j];
        float s_eff = sqrt(r * r + node_area[k] * {0.25 / math.pi:.9f}) / max(abs(g), 1e-30);
        vec3 w = burley_disk_weight(r, node_area[k], d) * (abs(g) * burley_reach(s_eff, r, d));
        vec3 e = w * vec3(node_val[3 * k], node_val[3 * k + 1], node_val[3 * k + 2]);
        if (g > 0.0) {{
            acc += e;
            wsum += w;
        }} else {{
            back += e;
        }}
    }}
    // As translucency.gather_samples: normalised where the points are coarser than d.
    vec3 t = clamp(2.0 * spacing / d - 1.0, 0.0, 1.0);
    vec3 norm = (1.0 - t) + t / max(wsum, vec3({WSUM_MIN:.1e}));
    vec3 c = weight * (acc * norm + back);
    colors[3 * i] = c.x; colors[3 * i + 1] = c.y; colors[3 * i + 2] = c.z;
}}
"""


class GLTranslucency:
    """The pass's static lists on the GL device and its two compute programs."""

    def __init__(self, ctx: Any, tr: Translucency) -> None:
        self.ctx = ctx
        self.tr = tr
        self._accumulate = ctx.compute_shader(_ACCUMULATE)
        self._gather = ctx.compute_shader(_GATHER)
        i32 = lambda a: ctx.buffer(np.ascontiguousarray(a, np.int32).tobytes() or b"\0" * 4)
        f32 = lambda a: ctx.buffer(np.ascontiguousarray(a, np.float32).tobytes() or b"\0" * 4)
        self._static = {
            "node_lo": i32(tr.node_lo), "node_hi": i32(tr.node_hi),
            "point_area": f32(tr.point_area), "node_area": f32(tr.node_area),
            "offsets": i32(tr.offsets), "lookup_node": i32(tr.lookup_node),
            "lookup_dist": f32(tr.lookup_dist), "lookup_g": f32(tr.lookup_g)}
        self._point_val = ctx.buffer(reserve=max(12 * tr.points, 4))
        self._node_val = ctx.buffer(reserve=max(12 * len(tr.node_lo), 4))
        self._params = ctx.buffer(reserve=max(24 * len(tr.samples), 4))
        self._out = ctx.buffer(reserve=max(12 * len(tr.samples), 4))

    def colors(self, point_values: np.ndarray, weight: np.ndarray, radius: np.ndarray
               ) -> np.ndarray:
        """Per subsurface sample, the pass's RGB (as ``gather_samples(tr,
        node_values(tr, point_values), weight, radius)``)."""
        tr, s = self.tr, self._static
        self._point_val.write(np.ascontiguousarray(point_values, np.float32).tobytes())
        for b, buf in enumerate((s["node_lo"], s["node_hi"], s["point_area"],
                                 self._point_val, s["node_area"], self._node_val)):
            buf.bind_to_storage_buffer(b)
        k = len(tr.node_lo)
        self._accumulate["n_nodes"] = k
        self._accumulate.run(max(1, -(-k // LOCAL_SIZE)))
        # The gather reads what the accumulation wrote through storage buffers.
        self.ctx.memory_barrier()
        params = np.concatenate([weight, radius], axis=1).astype(np.float32)
        self._params.write(np.ascontiguousarray(params).tobytes())
        for b, buf in enumerate((s["offsets"], s["lookup_node"], s["lookup_dist"],
                                 s["node_area"], self._node_val, self._params, self._out,
                                 s["lookup_g"])):
            buf.bind_to_storage_buffer(b)
        n = len(tr.samples)
        self._gather["n_samples"] = n
        self._gather["spacing"] = float(tr.stats["spacing"])
        self._gather.run(max(1, -(-n // LOCAL_SIZE)))
        self.ctx.memory_barrier()  # before the read-back
        return np.frombuffer(self._out.read(), np.float32)[:3 * n].reshape(n, 3).copy()

    def release(self) -> None:
        """Release the GL buffers and programs."""
        for buf in (*self._static.values(), self._point_val, self._node_val, self._params,
                    self._out):
            buf.release()
        self._accumulate.release()
        self._gather.release()
        self._static = {}


class SessionTranslucency:
    """The pass inside a relighting session (``Session._shade_with`` calls
    :meth:`colors` for the lights it shades): irradiance at the points per light with
    its shadows (the CPU tracer, as the session's rays on a software GL device), the
    accumulation and the gather on the GL device (numpy when the session has none),
    the subsurface inputs re-evaluated when a material input changes.

    A coarse level shades a subset of the points (``coarse_point_stride``; each value
    stands for its patch) and the full level all of them.  Each light's irradiance is
    kept per level, keyed by the light's program, parameters and samples: a material
    edit (Radius, Scale, Weight) or a light that did not change only gathers again."""

    #: Irradiance entries kept (light x level), oldest dropped first.
    CACHE_ENTRIES = 64

    def __init__(self, bake: Any, ctx: Any = None) -> None:
        self.bake = bake
        self.tr: Translucency = bake.translucency
        self._gl = GLTranslucency(ctx, self.tr) if ctx is not None else None
        self._params_key: Any = None
        self._params: tuple[np.ndarray, np.ndarray] | None = None
        self._mats = {k for k, m in enumerate(bake.materials) if m.name in self.tr.programs}
        self._geometry: dict[str, np.ndarray] | None = None
        self._subsets: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._irradiance: dict[Any, np.ndarray] = {}
        self.stats = {"translucency_passes": 0, "translucency_s": 0.0,
                      "translucency_points_shaded": 0, "translucency_reused": 0}

    def _inputs(self, params: dict) -> tuple[np.ndarray, np.ndarray]:
        from lightspeed.compiler.bake.translucency import sample_parameters

        key = tuple(sorted((k, repr(v)) for k, v in params.items()))
        if self._params is None or key != self._params_key:
            self._params = sample_parameters(self.bake, self.tr.programs, params)
            self._params_key = key
        return self._params

    def _level_mask(self, level: int) -> np.ndarray:
        from lightspeed.compiler.bake.ifb import LEVELS

        keep = np.zeros(len(self.bake.sample_triangle), bool)
        for mb in self.bake.materials:
            m = mb.count if level >= LEVELS - 1 else mb.prefix[level]
            keep[mb.start:mb.start + m] = True
        return keep[self.tr.samples]

    def irradiance(self, level: int, lights: list, shadows: Any) -> np.ndarray:
        """``E / pi`` (m, 3) at every point for ``lights`` at ``level`` (a coarse
        level's subset values spread over their patches), from the cache where the
        light is unchanged."""
        from lightspeed.compiler.bake.translucency import (coarse_point_stride,
                                                           irradiance_geometry,
                                                           point_irradiance, point_subset)

        stride = coarse_point_stride(level)
        if stride not in self._subsets:
            self._subsets[stride] = point_subset(self.tr, stride)
        subset, owner = self._subsets[stride]
        if self._geometry is None:
            self._geometry = irradiance_geometry(self.bake, self.tr)
        total = np.zeros((len(subset), 3))
        for li in lights:
            key = (li.name, id(li.program), li.samples, stride,
                   tuple(sorted((k, repr(v)) for k, v in li.params.items())))
            e = self._irradiance.pop(key, None)
            if e is None:
                e = point_irradiance(self.bake, self.tr, [li], shadows, subset,
                                     self._geometry)[0]
                self.stats["translucency_points_shaded"] += len(subset)
            else:
                self.stats["translucency_reused"] += 1
            self._irradiance[key] = e  # most recent last
            while len(self._irradiance) > self.CACHE_ENTRIES:
                del self._irradiance[next(iter(self._irradiance))]
            total += e
        return total[owner]

    def colors(self, level: int, lights: list, params: dict, shadows: Any,
               materials: set[int] | None = None) -> np.ndarray | None:
        """RGB ``(n, 3)`` the pass adds for ``lights`` over the level's samples (None
        when none of ``materials`` scatters below its surface)."""
        import time

        from lightspeed.compiler.bake.translucency import gather_samples, node_values

        if materials is not None and not (materials & self._mats):
            return None
        if not lights:
            return None
        t0 = time.perf_counter()
        e = self.irradiance(level, lights, shadows)
        w, r = self._inputs(params)
        if self._gl is not None:
            got = self._gl.colors(e, w, r)
        else:
            got = gather_samples(self.tr, node_values(self.tr, e), w, r)
        out = np.zeros((len(self.bake.sample_triangle), 3), np.float32)
        keep = self._level_mask(level)
        if materials is not None:
            mine = np.zeros(len(self.bake.sample_triangle), bool)
            for k in materials & self._mats:
                mb = self.bake.materials[k]
                mine[mb.start:mb.start + mb.count] = True
            keep &= mine[self.tr.samples]
        out[self.tr.samples[keep]] = got[keep]
        self.stats["translucency_passes"] += 1
        self.stats["translucency_s"] += time.perf_counter() - t0
        return out

    def release(self) -> None:
        """Release the GL twin."""
        if self._gl is not None:
            self._gl.release()
            self._gl = None
