"""The translucency pass on the GL device: the compute twin of the numpy definition
(``compiler/bake/translucency.py``: :func:`node_values`, :func:`gather_samples`).

Two compute passes over the bake's static lists: the accumulation up the hierarchy
(each node's area-weighted mean of its points' ``E / pi``, one tree depth per dispatch
from the leaves up: a node is the mean of its two children) and the gather (per
subsurface shading sample, its lookups with the Burley profile evaluated from the
current Radius, Scale and Weight: ``compiler/subsurface.BURLEY_GLSL``).  Buffers are made once and released by
:meth:`GLTranslucency.release`.

Each lookup's weight depends only on the scattering inputs, so the GL twin keeps the
weights it has computed (per row, until those inputs change): a light edit gathers with
a few multiply-adds a lookup instead of the profile's 8 rings (measured on the bundled
subsurface scene at 480x270, 16.8M lookups: a moved point light's level 3 went from
1.5 s to 0.27 s; the cache holds 12 bytes a lookup, :data:`WEIGHT_CACHE_BYTES` at most).

Known limit: on llvmpipe, lists of about 100k lookups per sample (the brute force of a
160x90 frame) come back truncated (measured; the default lists, a few hundred per
sample, are exact); not investigated yet.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from lightspeed.compiler.bake.translucency import WSUM_MIN, Translucency
from lightspeed.compiler.subsurface import BURLEY_GLSL, DISK_RINGS

LOCAL_SIZE = 256

# One tree depth per dispatch, deepest first: a leaf is its point, a node the
# area-weighted mean of its two children (O(nodes) in all; a node summing its whole
# point range made the root's invocation a serial loop over every point).
_ACCUMULATE = f"""
#version 430
layout(local_size_x = {LOCAL_SIZE}) in;
layout(std430, binding = 0) readonly buffer Lo {{ int node_lo[]; }};
layout(std430, binding = 1) readonly buffer Left {{ int node_left[]; }};
layout(std430, binding = 2) readonly buffer Right {{ int node_right[]; }};
layout(std430, binding = 3) readonly buffer PVal {{ float point_val[]; }};
layout(std430, binding = 4) readonly buffer NArea {{ float node_area[]; }};
layout(std430, binding = 5) buffer NVal {{ float node_val[]; }};
layout(std430, binding = 6) readonly buffer ByDepth {{ int by_depth[]; }};
uniform int first;
uniform int count;
vec3 val(int k) {{ return vec3(node_val[3 * k], node_val[3 * k + 1], node_val[3 * k + 2]); }}
void main() {{
    if (int(gl_GlobalInvocationID.x) >= count) return;
    int k = by_depth[first + int(gl_GlobalInvocationID.x)];
    vec3 v;
    int l = node_left[k];
    if (l < 0) {{
        int j = node_lo[k];
        v = vec3(point_val[3 * j], point_val[3 * j + 1], point_val[3 * j + 2]);
    }} else {{
        int r = node_right[k];
        v = (node_area[l] * val(l) + node_area[r] * val(r)) / max(node_area[k], 1e-30);
    }}
    node_val[3 * k] = v.x; node_val[3 * k + 1] = v.y; node_val[3 * k + 2] = v.z;
}}
"""


def depth_order(left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """Nodes deepest first and the ``(first, count)`` of each depth in that order."""
    n = len(left)
    depth = np.full(n, -1, np.int64)
    child = np.zeros(n, bool)
    child[left[left >= 0]] = True
    child[right[right >= 0]] = True
    front = np.flatnonzero(~child)  # the roots
    d = 0
    while len(front):
        depth[front] = d
        kids = np.concatenate([left[front], right[front]])
        front = kids[kids >= 0]
        d += 1
    order = np.argsort(-depth, kind="stable")
    counts = np.bincount(depth, minlength=d)[::-1]
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    return order, [(int(a), int(c)) for a, c in zip(starts, counts) if c]


# What the gather and the weight pass share: the lists, each sample's inputs, and the
# weight of one lookup (the profile over the node's disk, Cycles' disk factor).
# Every pass over the lookup lists: one invocation a row, its CSR range and nodes.
_ROWS = f"""
#version 430
layout(local_size_x = {LOCAL_SIZE}) in;
layout(std430, binding = 0) readonly buffer Off {{ int offsets[]; }};
layout(std430, binding = 1) readonly buffer LNode {{ int lookup_node[]; }};
uniform int n_samples;
"""

_LISTS = _ROWS + f"""
layout(std430, binding = 2) readonly buffer LDist {{ float lookup_dist[]; }};
layout(std430, binding = 3) readonly buffer NArea {{ float node_area[]; }};
layout(std430, binding = 4) readonly buffer Params {{ float params[]; }};
layout(std430, binding = 5) readonly buffer LG {{ float lookup_g[]; }};
layout(std430, binding = 6) readonly buffer Rows {{ int rows[]; }};
uniform float spacing;
{BURLEY_GLSL}
vec3 at(int base, int i) {{ return vec3(params[base + 6 * i], params[base + 6 * i + 1],
                                         params[base + 6 * i + 2]); }}
vec3 lookup_weight(int j, vec3 d) {{
    int k = lookup_node[j];
    float g = lookup_g[j];
    float r = lookup_dist[j];
    float s_eff = sqrt(r * r + node_area[k] * {0.25 / math.pi:.9f}) / max(abs(g), 1e-30);
    return burley_disk_weight(r, node_area[k], d) * (abs(g) * burley_reach(s_eff, r, d));
}}
// As translucency.gather_samples: normalised where the points are coarser than d.
vec3 front_norm(vec3 wsum, vec3 d) {{
    vec3 t = clamp(2.0 * spacing / d - 1.0, 0.0, 1.0);
    return (1.0 - t) + t / max(wsum, vec3({WSUM_MIN:.1e}));
}}
"""

_GATHER = _LISTS + """
layout(std430, binding = 7) readonly buffer NVal { float node_val[]; };
layout(std430, binding = 8) writeonly buffer Out { float colors[]; };
void main() {
    int o = int(gl_GlobalInvocationID.x);
    if (o >= n_samples) return;
    int i = rows[o];
    vec3 d = burley_d(at(3, i));
    vec3 acc = vec3(0.0);
    vec3 back = vec3(0.0);
    vec3 wsum = vec3(0.0);
    for (int j = offsets[i]; j < offsets[i + 1]; ++j) {
        int k = lookup_node[j];
        vec3 w = lookup_weight(j, d);
        vec3 e = w * vec3(node_val[3 * k], node_val[3 * k + 1], node_val[3 * k + 2]);
        if (lookup_g[j] > 0.0) {
            acc += e;
            wsum += w;
        } else {
            back += e;
        }
    }
    vec3 c = at(0, i) * (acc * front_norm(wsum, d) + back);
    colors[3 * o] = c.x; colors[3 * o + 1] = c.y; colors[3 * o + 2] = c.z;
}
"""

# The weight pass: each lookup's weight (the profile over the node's disk, Cycles' disk
# factor) and each row's two factors (the sample's weight, with the normalisation for
# what faces the entry) for the rows given, kept until a scattering input changes; a
# light edit then gathers with a few multiply-adds a lookup.
_WEIGHTS = _LISTS + """
layout(std430, binding = 7) writeonly buffer W { float lw[]; };
layout(std430, binding = 8) writeonly buffer F { float factors[]; };
void main() {
    int o = int(gl_GlobalInvocationID.x);
    if (o >= n_samples) return;
    int i = rows[o];
    vec3 d = burley_d(at(3, i));
    vec3 wsum = vec3(0.0);
    for (int j = offsets[i]; j < offsets[i + 1]; ++j) {
        vec3 w = lookup_weight(j, d);
        if (lookup_g[j] > 0.0) wsum += w;
        lw[3 * j] = w.x; lw[3 * j + 1] = w.y; lw[3 * j + 2] = w.z;
    }
    vec3 weight = at(0, i);
    vec3 front = weight * front_norm(wsum, d);
    factors[6 * i] = front.x; factors[6 * i + 1] = front.y; factors[6 * i + 2] = front.z;
    factors[6 * i + 3] = weight.x; factors[6 * i + 4] = weight.y;
    factors[6 * i + 5] = weight.z;
}
"""

_GATHER_CACHED = _ROWS + """
layout(std430, binding = 2) readonly buffer W { float lw[]; };
layout(std430, binding = 3) readonly buffer NVal { float node_val[]; };
layout(std430, binding = 4) readonly buffer Rows { int rows[]; };
layout(std430, binding = 5) writeonly buffer Out { float colors[]; };
layout(std430, binding = 6) readonly buffer LG { float lookup_g[]; };
layout(std430, binding = 7) readonly buffer F { float factors[]; };
void main() {
    int o = int(gl_GlobalInvocationID.x);
    if (o >= n_samples) return;
    int i = rows[o];
    vec3 front = vec3(0.0);
    vec3 back = vec3(0.0);
    for (int j = offsets[i]; j < offsets[i + 1]; ++j) {
        int k = lookup_node[j];
        vec3 e = vec3(lw[3 * j], lw[3 * j + 1], lw[3 * j + 2])
            * vec3(node_val[3 * k], node_val[3 * k + 1], node_val[3 * k + 2]);
        if (lookup_g[j] > 0.0) front += e; else back += e;
    }
    vec3 c = vec3(factors[6 * i], factors[6 * i + 1], factors[6 * i + 2]) * front
        + vec3(factors[6 * i + 3], factors[6 * i + 4], factors[6 * i + 5]) * back;
    colors[3 * o] = c.x; colors[3 * o + 1] = c.y; colors[3 * o + 2] = c.z;
}
"""

#: Node-value accumulations the GL twin keeps (12 bytes a node each: 5.5 MB on the
#: bench's 458k nodes), one per light set and level: a scattering edit's levels reuse
#: the last edit's, as the irradiance did not change.
NODE_VALUE_BUFFERS = 6
#: Largest lookup-weight cache the GL twin keeps (12 bytes a lookup); beyond it every
#: gather evaluates the profile (the same result, slower).
WEIGHT_CACHE_BYTES = 768 * 2 ** 20


class GLTranslucency:
    """The pass's static lists on the GL device and its compute programs.

    With ``cache_weights`` (and lists within :data:`WEIGHT_CACHE_BYTES`), each lookup's
    final weight is kept per row once computed, until :meth:`colors` is called with
    other scattering inputs: rows gathered before cost three multiply-adds a lookup,
    the profile is evaluated only for rows not seen since the inputs changed."""

    def __init__(self, ctx: Any, tr: Translucency, cache_weights: bool = True) -> None:
        self.ctx = ctx
        self.tr = tr
        self._accumulate = ctx.compute_shader(_ACCUMULATE)
        self._gather = ctx.compute_shader(_GATHER)
        i32 = lambda a: ctx.buffer(np.ascontiguousarray(a, np.int32).tobytes() or b"\0" * 4)
        f32 = lambda a: ctx.buffer(np.ascontiguousarray(a, np.float32).tobytes() or b"\0" * 4)
        order, self._depths = depth_order(np.asarray(tr.node_left, np.int64),
                                          np.asarray(tr.node_right, np.int64))
        self._static = {
            "node_lo": i32(tr.node_lo), "node_left": i32(tr.node_left),
            "node_right": i32(tr.node_right), "by_depth": i32(order),
            "node_area": f32(tr.node_area),
            "offsets": i32(tr.offsets), "lookup_node": i32(tr.lookup_node),
            "lookup_dist": f32(tr.lookup_dist), "lookup_g": f32(tr.lookup_g)}
        self._point_val = ctx.buffer(reserve=max(12 * tr.points, 4))
        self._spare = ctx.buffer(reserve=max(12 * len(tr.node_lo), 4))  # unkeyed calls
        self._node_vals: dict[Any, Any] = {}  # values key -> node values, oldest first
        self._params = ctx.buffer(reserve=max(24 * len(tr.samples), 4))
        self._out = ctx.buffer(reserve=max(12 * len(tr.samples), 4))
        self._rows = ctx.buffer(reserve=max(4 * len(tr.samples), 4))
        self._params_key: Any = None
        self._weights = None  # the lookup-weight cache, when kept
        self._weighed = np.zeros(len(tr.samples), bool)  # rows whose weights it holds
        if cache_weights and 0 < 12 * len(tr.lookup_node) <= WEIGHT_CACHE_BYTES:
            self._weights = ctx.buffer(reserve=12 * len(tr.lookup_node))
            self._factors = ctx.buffer(reserve=max(24 * len(tr.samples), 4))
            self._weigh = ctx.compute_shader(_WEIGHTS)
            self._gather_cached = ctx.compute_shader(_GATHER_CACHED)
        self.stats = {"rows_weighed": 0, "rows_gathered": 0, "accumulations_reused": 0}

    def _run(self, prog: Any, buffers: tuple, n: int, rings: int = DISK_RINGS) -> None:
        for b, buf in enumerate(buffers):
            buf.bind_to_storage_buffer(b)
        prog["n_samples"] = n
        if prog.get("spacing", None) is not None:
            prog["spacing"] = float(self.tr.stats["spacing"])
        if prog.get("u_disk_rings", None) is not None:
            prog["u_disk_rings"] = int(rings)
        prog.run(max(1, -(-n // LOCAL_SIZE)))
        self.ctx.memory_barrier()

    def _node_values(self, point_values: np.ndarray, values_key: Any) -> Any:
        """The buffer of the hierarchy's node values for ``point_values``: accumulated
        here, or kept from a call with the same ``values_key`` (None: never kept)."""
        if values_key is not None and values_key in self._node_vals:
            buf = self._node_vals.pop(values_key)
            self._node_vals[values_key] = buf  # the most recent now
            self.stats["accumulations_reused"] += 1
            return buf
        if values_key is None or len(self._node_vals) < NODE_VALUE_BUFFERS:
            buf = self._spare if values_key is None else self.ctx.buffer(
                reserve=max(12 * len(self.tr.node_lo), 4))
        else:  # the least recent one's buffer
            buf = self._node_vals.pop(next(iter(self._node_vals)))
        s = self._static
        self._point_val.write(np.ascontiguousarray(point_values, np.float32).tobytes())
        for b, obj in enumerate((s["node_lo"], s["node_left"], s["node_right"],
                                 self._point_val, s["node_area"], buf, s["by_depth"])):
            obj.bind_to_storage_buffer(b)
        for first, count in self._depths:  # each depth reads the one below it
            self._accumulate["first"] = first
            self._accumulate["count"] = count
            self._accumulate.run(max(1, -(-count // LOCAL_SIZE)))
            self.ctx.memory_barrier()
        if values_key is not None:
            self._node_vals[values_key] = buf
        return buf

    def colors(self, point_values: np.ndarray, weight: np.ndarray, radius: np.ndarray,
               rows: np.ndarray | None = None, inputs_key: Any = None,
               values_key: Any = None, rings: int | None = None) -> np.ndarray:
        """Per subsurface sample (or per sample of ``rows``, indices into
        ``tr.samples``), the pass's RGB (as ``gather_samples(tr, node_values(tr,
        point_values), weight, radius, rows, rings)``).  ``inputs_key``: what identifies
        the scattering inputs for the weight cache (None: ``weight`` and ``radius``
        themselves; a caller that fills them row by row passes a version);
        ``values_key``: what identifies ``point_values`` (the last
        :data:`NODE_VALUE_BUFFERS` accumulations are kept by it; None: accumulate);
        ``rings``: of the disk weights (None: every ring, the weights kept; fewer: a
        coarse level's, evaluated in the gather and not kept)."""
        tr = self.tr
        node_val = self._node_values(point_values, values_key)
        s = self._static
        rows = np.arange(len(tr.samples)) if rows is None else np.asarray(rows, np.int64)
        n = len(rows)
        if n == 0:
            return np.zeros((0, 3), np.float32)
        params = np.ascontiguousarray(np.concatenate([weight, radius], axis=1),
                                      np.float32).tobytes()
        self._params.write(params)
        key = params if inputs_key is None else ("key", inputs_key)
        if key != self._params_key:  # other scattering inputs: every weight is stale
            self._params_key = key
            self._weighed[:] = False
        lists = (s["offsets"], s["lookup_node"], s["lookup_dist"], s["node_area"],
                 self._params, s["lookup_g"], self._rows)
        self.stats["rows_gathered"] += n
        rings = DISK_RINGS if rings is None else int(rings)
        if self._weights is None or rings != DISK_RINGS:
            self._rows.write(np.ascontiguousarray(rows, np.int32).tobytes())
            self._run(self._gather, lists + (node_val, self._out), n, rings)
        else:
            new = rows[~self._weighed[rows]]
            if len(new):
                self._rows.write(np.ascontiguousarray(new, np.int32).tobytes())
                self._run(self._weigh, lists + (self._weights, self._factors), len(new))
                self._weighed[new] = True
                self.stats["rows_weighed"] += len(new)
            self._rows.write(np.ascontiguousarray(rows, np.int32).tobytes())
            self._run(self._gather_cached, (s["offsets"], s["lookup_node"], self._weights,
                                            node_val, self._rows, self._out,
                                            s["lookup_g"], self._factors), n)
        return np.frombuffer(self._out.read(), np.float32)[:3 * n].reshape(n, 3).copy()

    def release(self) -> None:
        """Release the GL buffers and programs."""
        for buf in (*self._static.values(), self._point_val, self._spare,
                    *self._node_vals.values(), self._params, self._out, self._rows):
            buf.release()
        self._node_vals = {}
        self._accumulate.release()
        self._gather.release()
        if self._weights is not None:
            self._weights.release()
            self._factors.release()
            self._weigh.release()
            self._gather_cached.release()
            self._weights = None
        self._static = {}


class GLIrradiance:
    """The points' irradiance on the GL device: the pass's white Lambert
    (``translucency.irradiance_surface``) compiled like any material, its cached
    channels the points' geometry, shaded by the GLSL kernel with the visibility the
    CPU tracer gives and each point's own light-sample rotation (its index, as the
    numpy definition's ``sample_index``).  One kernel per light program, made on first
    use; call :meth:`release`."""

    def __init__(self, ctx: Any, geometry: dict[str, np.ndarray]) -> None:
        from lightspeed.compiler.backends import glsl
        from lightspeed.compiler.backends import numpy_backend as nb
        from lightspeed.compiler.bake.translucency import irradiance_surface
        from lightspeed.compiler.program import compile_material

        self.ctx = ctx
        cm = compile_material(irradiance_surface(), dynamic=())
        m = len(geometry["P"])
        env = nb.Env(n=m, geom={"P": geometry["P"], "N": geometry["N"], "I": geometry["N"]},
                     sample_index=np.arange(m))
        self._channels = np.ascontiguousarray(cm.layout.pack(cm.bake(env), m), np.float32)
        # The lights' normal (the world samples about it): the points' shadow rays' Ng.
        self._normals = np.ascontiguousarray(geometry["Ng"], np.float32)
        self._surface = glsl.generate_glsl(cm.dynamic, cm.layout, "irr")
        self._kernels: dict[int, tuple[Any, Any]] = {}

    def _kernel(self, program: Any) -> tuple[Any, Any]:
        from lightspeed.compiler.backends import glsl, glsl_kernel

        got = self._kernels.get(id(program))
        if got is None:
            kernel = glsl_kernel.build_kernel(self._surface, [glsl.generate_light_glsl(program)],
                                              shadows=True)
            got = (kernel, self.ctx.compute_shader(kernel.source))
            self._kernels[id(program)] = got
        return got

    def __call__(self, li: Any, vis: np.ndarray | None, index: np.ndarray) -> np.ndarray:
        """``E / pi`` (n, 3) at the points ``index`` for light ``li`` with visibility
        ``vis`` ((n, samples), None: all visible)."""
        from lightspeed.compiler.backends.glsl_kernel import visibility_rows
        from lightspeed.compiler.backends.glsl_runner import set_uniform

        kernel, prog = self._kernel(li.program)
        index = np.asarray(index, np.int64)
        n = len(index)
        if n == 0:
            return np.zeros((0, 3))
        values = {"u_n": n, "u_first_row": 0, "u_out_offset": 0, "u_first_index": 0,
                  "u_use_index": 1,
                  "u_light_first": 0, "u_light_count": 1, "u_vis_first": 0,
                  "u_vis_stride": n, "u_vis_row_size": 0, "u_emission": 0, "u_use_base": 0,
                  "u_scale": 1.0}
        for name, v in values.items():
            set_uniform(prog, name, v)
        data = [self._channels[index], kernel.pack_lights([li]), np.zeros(3 * n, np.float32),
                visibility_rows([li], [vis], n), np.zeros(3, np.float32),
                index.astype(np.uint32)]
        if kernel.normals:
            data.append(self._normals[index])
        bufs = [self.ctx.buffer(np.ascontiguousarray(d).tobytes()) for d in data]
        try:
            for b, buf in enumerate(bufs):
                buf.bind_to_storage_buffer(b)  # the normals, when read, are binding 6
            prog.run(max(1, -(-n // kernel.local_size)))
            return np.frombuffer(bufs[2].read(), np.float32).reshape(n, 3).astype(np.float64)
        finally:
            for buf in bufs:
                buf.release()

    def release(self) -> None:
        """Release the kernels."""
        for _, prog in self._kernels.values():
            prog.release()
        self._kernels = {}


class ScatteringInputs:
    """The pass's weight and radius per subsurface sample (rows of ``tr.samples``) for
    a session's material inputs, evaluated as a material is shaded (paper 3.2).

    Each material's subsurface terms are split once (``split_scattering_inputs``, for
    the inputs the bake left editable); their static channels are evaluated once per
    sample, when a level first shows it, and only the dynamic part after an edit of
    the inputs it reads (:attr:`read`).  Equals ``sample_parameters``, the numpy
    definition, which evaluates the whole terms from the geometry every time; a
    material whose terms cannot be split is evaluated that way.
    """

    def __init__(self, bake: Any, tr: Translucency) -> None:
        from lightspeed.compiler.bake.translucency import split_scattering_inputs
        from lightspeed.compiler.passes.manager import CompileError

        self.bake, self.tr = bake, tr
        samples = np.asarray(tr.samples, np.int64)
        self._parts: list[tuple[str, int, int, Any, dict, np.ndarray]] = []
        read: set[str] = set()
        for mb in bake.materials:
            prog = tr.programs.get(mb.name)
            if prog is None:
                continue
            r0, r1 = np.searchsorted(samples, (mb.start, mb.start + mb.count))
            try:
                res = split_scattering_inputs(prog, frozenset(mb.dynamic_params))
                read |= set(res.dynamic.params())
            except CompileError:
                res = None  # the definition, every time
                read |= set(prog.params())
            self._parts.append((mb.name, int(r0), int(r1), res, {},
                                np.zeros(int(r1 - r0), bool)))
        #: The material inputs the weight and radius depend on.
        self.read = frozenset(read)
        self._images: dict = {}

    def evaluate(self, params: dict, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Weight and radius ``(len(rows), 3)`` each at ``rows`` for ``params``."""
        from lightspeed.compiler.backends import numpy_backend as nb
        from lightspeed.compiler.bake.baker import _geom_names, _images, load_images
        from lightspeed.compiler.bake.geometry import geometry_inputs
        from lightspeed.compiler.bake.translucency import sample_parameters

        rows = np.asarray(rows, np.int64)
        w_out, r_out = np.zeros((len(rows), 3)), np.zeros((len(rows), 3))
        b = self.bake
        for name, r0, r1, res, chans, done in self._parts:
            at = np.flatnonzero((rows >= r0) & (rows < r1))
            if not len(at):
                continue
            local = rows[at] - r0
            if res is None:
                w, r = sample_parameters(b, {name: self.tr.programs[name]}, params,
                                         self._images, local)
                w_out[at], r_out[at] = w, r
                continue
            new = np.unique(local[~done[local]])
            if len(new):
                idx = self.tr.samples[r0 + new]
                geom = geometry_inputs(b.scene, b.instances, b.sample_instance[idx],
                                       b.sample_triangle[idx], b.sample_bary[idx],
                                       _geom_names(res.static))
                env = nb.Env(n=len(idx), geom=geom, images=load_images(
                    b.scene, _images(res.static), self._images), sample_index=idx)
                got = nb.evaluate(res.static, env, res.layout.names)
                for c in res.layout.channels:
                    if c.name not in chans:
                        chans[c.name] = np.zeros((r1 - r0,) + np.shape(got[c.name])[1:],
                                                 np.asarray(got[c.name]).dtype)
                    chans[c.name][new] = got[c.name]
                done[new] = True
            idx = self.tr.samples[rows[at]]
            env = nb.Env(n=len(at), channels={k: v[local] for k, v in chans.items()},
                         params=dict(params), sample_index=idx)
            got = nb.evaluate(res.dynamic, env)
            w_out[at] = np.broadcast_to(np.asarray(got["sss_weight"], np.float64)
                                        .reshape(-1, 3), (len(at), 3))
            r_out[at] = np.broadcast_to(np.asarray(got["sss_radius"], np.float64)
                                        .reshape(-1, 3), (len(at), 3))
        return w_out, r_out


class _Recent(dict):
    """At most ``limit`` entries, the least recently used dropped first."""

    def __init__(self, limit: int) -> None:
        super().__init__()
        self.limit = limit

    def take(self, key: Any) -> Any:
        """The entry for ``key`` (None when absent), now the most recent."""
        value = self.pop(key, None)
        if value is not None:
            self[key] = value
        return value

    def keep(self, key: Any, value: Any) -> None:
        """Store ``value`` as the most recent entry."""
        self.pop(key, None)
        self[key] = value
        while len(self) > self.limit:
            del self[next(iter(self))]


class SessionTranslucency:
    """The pass inside a relighting session (``Session._shade_with`` calls
    :meth:`colors` for the lights it shades): irradiance at the points per light with
    its shadows (the CPU tracer's rays; the shading on the GL device, :class:`GLIrradiance`),
    the accumulation and the gather on the GL device (numpy when the session has none),
    the subsurface inputs re-evaluated when a material input changes.

    A coarse level shades a subset of the points (``coarse_point_stride``; each value
    stands for its patch) and the full level all of them.  Each light's irradiance is
    kept per level, keyed by the light's program, parameters and samples: a material
    edit (Radius, Scale, Weight) or a light that did not change only gathers again."""

    #: Irradiance entries kept (light x level), oldest dropped first.
    CACHE_ENTRIES = 64
    #: Gathered results kept (lights x level x materials x inputs), oldest dropped first.
    COLOR_ENTRIES = 16

    def __init__(self, bake: Any, ctx: Any = None) -> None:
        self.bake = bake
        self.tr: Translucency = bake.translucency
        self._gl = GLTranslucency(ctx, self.tr) if ctx is not None else None
        self._ctx = ctx
        self._gl_points: GLIrradiance | None = None
        self._params_key: Any = None
        self._params: tuple[np.ndarray, np.ndarray] | None = None
        self._params_done = np.zeros(0, bool)
        # Rows gathered at a full level since the inputs changed: their weights are
        # exact (kept by the GL twin), and the coarse levels use them too.
        self._exact = np.zeros(0, bool)
        self._exact_version = 0
        self._scattering: ScatteringInputs | None = None
        self._inputs_version = 0
        self._mats = {k for k, m in enumerate(bake.materials) if m.name in self.tr.programs}
        #: The materials the pass adds to (indices into ``bake.materials``).
        self.materials = frozenset(self._mats)
        self._geometry: dict[str, np.ndarray] | None = None
        self._subsets: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._levels: dict[int, np.ndarray] = {}
        self._irradiance = _Recent(self.CACHE_ENTRIES)
        self._colors = _Recent(self.COLOR_ENTRIES)
        self.stats = {"translucency_passes": 0, "translucency_s": 0.0,
                      "translucency_points_shaded": 0, "translucency_reused": 0,
                      "translucency_colors_reused": 0}

    def _inputs(self, params: dict, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Weight and radius per subsurface sample, evaluated for ``rows`` where not yet
        done since the inputs last changed (the other rows hold stale values)."""
        if self._scattering is None:
            self._scattering = ScatteringInputs(self.bake, self.tr)
        # Only the inputs the terms read: another material's edit changes nothing here.
        key = tuple(sorted((k, repr(v)) for k, v in params.items()
                           if k in self._scattering.read))
        n = len(self.tr.samples)
        if self._params is None or key != self._params_key:
            self._params = (np.zeros((n, 3)), np.zeros((n, 3)))
            self._params_key = key
            self._params_done = np.zeros(n, bool)
            self._exact = np.zeros(n, bool)
            self._inputs_version += 1
        todo = rows[~self._params_done[rows]]
        if len(todo):
            w, r = self._scattering.evaluate(params, todo)
            self._params[0][todo] = w
            self._params[1][todo] = r
            self._params_done[todo] = True
        return self._params

    def _level_mask(self, level: int) -> np.ndarray:
        """Which subsurface samples ``level`` shows (static: made once per level)."""
        from lightspeed.compiler.bake.ifb import LEVELS

        if level not in self._levels:
            keep = np.zeros(len(self.bake.sample_triangle), bool)
            for mb in self.bake.materials:
                m = mb.count if level >= LEVELS - 1 else mb.prefix[level]
                keep[mb.start:mb.start + m] = True
            self._levels[level] = keep[self.tr.samples]
        return self._levels[level]

    def irradiance(self, level: int, lights: list, shadows: Any,
                   light_objects: dict | None = None, visibility: Any = None
                   ) -> np.ndarray:
        """``E / pi`` (m, 3) at every point for ``lights`` at ``level`` (a coarse
        level's subset values spread over their patches), from the cache where the
        light is unchanged.  ``visibility``: the session's shadow tracer at points
        (``point_irradiance``'s; None: rays made in numpy)."""
        from lightspeed.compiler.bake.translucency import (coarse_point_stride,
                                                           irradiance_geometry,
                                                           point_irradiance, point_subset)

        stride = coarse_point_stride(level)
        if stride not in self._subsets:
            self._subsets[stride] = point_subset(self.tr, stride)
        subset, owner = self._subsets[stride]
        if self._geometry is None:
            self._geometry = irradiance_geometry(self.bake, self.tr)
        if self._gl_points is None and self._ctx is not None:
            self._gl_points = GLIrradiance(self._ctx, self._geometry)
        total = np.zeros((len(subset), 3))
        for li in lights:
            key = (self._light_key(li, light_objects), stride)
            e = self._irradiance.take(key)
            if e is None:
                e = point_irradiance(self.bake, self.tr, [li], shadows, subset,
                                     self._geometry, light_objects, self._gl_points,
                                     visibility)[0]
                self._irradiance.keep(key, e)
                self.stats["translucency_points_shaded"] += len(subset)
            else:
                self.stats["translucency_reused"] += 1
            total += e
        return total[owner]

    @staticmethod
    def _light_key(li: Any, light_objects: dict | None = None) -> tuple:
        """What a light's contribution to the pass depends on (besides the level): its
        program, parameters and samples, and its cast flag and linking."""
        lt = (light_objects or {}).get(li.name)
        links = None if lt is None else (lt.cast_shadow, repr(lt.receivers),
                                         repr(lt.blockers))
        return (li.name, id(li.program), li.samples, links,
                tuple(sorted((k, repr(v)) for k, v in li.params.items())))

    def colors(self, level: int, lights: list, params: dict, shadows: Any,
               materials: set[int] | None = None, light_objects: dict | None = None,
               visibility: Any = None) -> np.ndarray | None:
        """RGB ``(n, 3)`` the pass adds for ``lights`` over the level's samples (None
        when none of ``materials`` scatters below its surface); ``light_objects``: the
        session's lights by name (cast flags, linking); ``visibility``: the session's
        shadow tracer at the points (:meth:`irradiance`).  The last few results
        are kept: the light cache re-basing the lights not being edited asks again for
        what it had (read-only arrays)."""
        import time

        from lightspeed.compiler.bake.translucency import (coarse_point_stride, disk_rings,
                                                           gather_samples, node_values)

        if materials is not None and not (materials & self._mats):
            return None
        if not lights:
            return None
        t0 = time.perf_counter()
        keep = self._level_mask(level)
        if materials is not None:
            mine = np.zeros(len(self.bake.sample_triangle), bool)
            for k in materials & self._mats:
                mb = self.bake.materials[k]
                mine[mb.start:mb.start + mb.count] = True
            keep = keep & mine[self.tr.samples]  # not in place: the mask is kept
        rows = np.flatnonzero(keep)  # gather only what the level shows
        w, r = self._inputs(params, rows)
        # A coarse level evaluates fewer rings of the disk weights where it has no exact
        # ones yet (after a scattering edit: the profile is most of its cost).
        rings = disk_rings(level)
        approx = rows[~self._exact[rows]] if rings != DISK_RINGS else rows[:0]
        exact = rows[self._exact[rows]] if len(approx) else rows
        ckey = (tuple(self._light_key(li, light_objects) for li in lights), level,
                None if materials is None else tuple(sorted(materials)), self._inputs_version,
                self._exact_version if len(approx) else None)
        hit = self._colors.take(ckey)
        if hit is not None:
            self.stats["translucency_colors_reused"] += 1
            return hit
        e = self.irradiance(level, lights, shadows, light_objects, visibility)
        vkey = (tuple(self._light_key(li, light_objects) for li in lights),
                coarse_point_stride(level))
        nodes = node_values(self.tr, e) if self._gl is None else None
        out = np.zeros((len(self.bake.sample_triangle), 3), np.float32)
        for part, part_rings in ((exact, None), (approx, rings)):
            if not len(part):
                continue
            if self._gl is not None:
                got = self._gl.colors(e, w, r, part, inputs_key=self._inputs_version,
                                      values_key=vkey, rings=part_rings)
            else:
                got = gather_samples(self.tr, nodes, w, r, part, part_rings)
            out[self.tr.samples[part]] = got
        if rings == DISK_RINGS and not self._exact[rows].all():
            self._exact[rows] = True
            self._exact_version += 1
        out.flags.writeable = False
        self._colors.keep(ckey, out)
        self.stats["translucency_passes"] += 1
        self.stats["translucency_s"] += time.perf_counter() - t0
        return out

    def release(self) -> None:
        """Release the GL twin."""
        if self._gl is not None:
            self._gl.release()
            self._gl = None
        if self._gl_points is not None:
            self._gl_points.release()
            self._gl_points = None
