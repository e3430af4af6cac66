"""Ray-traced shadows on the GPU: the GLSL twin of the baker's numpy shadow-ray tracer.

The definition is :func:`lightspeed.compiler.bake.bvh.occluded` (any hit, Möller–Trumbore
double-sided, ``tmin < t < tmax``) walking the flat BVH of
:class:`lightspeed.compiler.bake.bvh.BVH`, and, for lights,
:func:`lightspeed.compiler.bake.shade.light_visibility`.  This module walks the same
arrays with the same float32 arithmetic in a GLSL 4.30 compute shader: a stackless walk
over the nodes in depth-first order with miss links (:func:`pack_nodes`; BVHs deeper
than the numpy tracer's :data:`STACK_DEPTH` are refused for parity), the same slab test (numpy's
``0 * inf`` NaNs replaced the same way) and the same triangle test, term by term in
numpy's evaluation order and marked ``precise`` so that the compiler neither fuses
multiply-adds nor reassociates.  The result does not depend on the visiting order, so
it is deterministic.

:class:`GpuShadowTracer` uploads the BVH nodes and triangles into SSBOs once and offers

* :meth:`GpuShadowTracer.trace_rays`: raw rays in, hit flags out (tests, tools);
* :meth:`GpuShadowTracer.light_visibility`: for shading points ``P``/``Ng`` (GL buffers,
  kept resident by the runtime, or numpy arrays) and one light (its
  :class:`~lightspeed.compiler.backends.glsl.GlslLightModule`, packed parameter record
  and sample count), the visibility ``(samples, n)`` of every light sample, written into
  a GL buffer (sample-major: ``vis[j * n + i]``) that a shading kernel can read without
  a readback; :class:`ShadowVisibility` wraps it and reads it back on request.

Each light type gets its own program (cached by the light module's source) so that its
sample function is inlined into the traversal kernel.  :class:`ShadowTracerDescription`
is the plain description of the uploaded data; the GL objects live in the tracer and
are freed by :meth:`GpuShadowTracer.release` (never by a finaliser).

Buffer formats: points and normals are tightly packed float32 triples (``3 n`` floats,
as the shading kernel's RGB output); receiver masks are one uint32 per point (0: the
light does not reach it); blocker masks one uint32 per object id (0: does not block).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from lightspeed.compiler import ir
from lightspeed.compiler.backends.glsl import (GLSL_TYPES, HELPERS, GlslLightModule,
                                               float_literal)
from lightspeed.compiler.nodelib import glsl_source

LOCAL_SIZE = 256
STACK_DEPTH = 64  # as the numpy tracer's (bvh.STACK_DEPTH)
MAX_GROUPS = 65535  # the GL minimum for GL_MAX_COMPUTE_WORK_GROUP_COUNT[0]
NODE_BYTES = 32  # struct BvhNode in std430: vec3 + int, vec3 + int
TRIANGLE_BYTES = 48  # struct Tri in std430: three vec3 padded to 16 bytes

_NODE_DTYPE = np.dtype([("bmin", "<f4", 3), ("miss", "<i4"), ("bmax", "<f4", 3),
                        ("leaf", "<i4")])
LEAF_BITS = 4  # a leaf's packed record: first triangle << LEAF_BITS | count
_TRI_DTYPE = np.dtype([("v0", "<f4", 3), ("object_id", "<i4"), ("e1", "<f4", 3),
                       ("pad1", "<f4"), ("e2", "<f4", 3), ("pad2", "<f4")])
assert _NODE_DTYPE.itemsize == NODE_BYTES and _TRI_DTYPE.itemsize == TRIANGLE_BYTES


class ShadowRayError(ValueError):
    """Inputs that do not fit the tracer (sizes, masks, a BVH too deep for the stack)."""


# --------------------------------------------------------------------------- GLSL

_TRAVERSAL = """
#define INF uintBitsToFloat(0x7f800000u)
struct BvhNode { vec3 bmin; int miss; vec3 bmax; int leaf; };
struct Tri { vec3 v0; int object_id; vec3 e1; float pad1; vec3 e2; float pad2; };
layout(std430, binding = 0) readonly buffer Nodes { BvhNode nodes[]; };
layout(std430, binding = 1) readonly buffer Tris { Tri tris[]; };
layout(std430, binding = 2) readonly buffer Blockers { uint blockers[]; };
uniform int u_nodes;
uniform int u_use_blockers;
uniform float u_tmin;

// Moller-Trumbore, double-sided: numpy's _intersect term by term (cross products as
// np.cross, 3-term sums as ((a + b) + c), u and v and t scaled by 1 / det).
bool hit_triangle(vec3 o, vec3 d, Tri tr, float tmax) {
    vec3 e1 = tr.e1;
    vec3 e2 = tr.e2;
    precise vec3 p = vec3(d.y * e2.z - d.z * e2.y, d.z * e2.x - d.x * e2.z,
                          d.x * e2.y - d.y * e2.x);
    precise vec3 m = e1 * p;
    precise float det = (m.x + m.y) + m.z;
    if (!(abs(det) > %(eps)s)) return false;
    precise float inv = 1.0 / det;
    precise vec3 s = o - tr.v0;
    precise vec3 sp = s * p;
    precise float u = ((sp.x + sp.y) + sp.z) * inv;
    precise vec3 q = vec3(s.y * e1.z - s.z * e1.y, s.z * e1.x - s.x * e1.z,
                          s.x * e1.y - s.y * e1.x);
    precise vec3 dq = d * q;
    precise float v = ((dq.x + dq.y) + dq.z) * inv;
    precise vec3 eq = e2 * q;
    precise float t = ((eq.x + eq.y) + eq.z) * inv;
    precise float uv = u + v;
    return u >= 0.0 && v >= 0.0 && uv <= 1.0 && t > u_tmin && t < tmax;
}

// numpy's slab test of node nd (its ok for one ray).
bool hit_node(BvhNode nd, vec3 o, vec3 inv, bvec3 dz, float tmax) {
    precise vec3 dlo = nd.bmin - o;
    precise vec3 dhi = nd.bmax - o;
    precise vec3 lo = dlo * inv;
    precise vec3 hi = dhi * inv;
    // numpy's 0 * inf is NaN, then replaced: -inf in lo, +inf in hi.  Chosen explicitly
    // rather than relying on NaN arithmetic in the shader compiler.
    bvec3 nlo = bvec3(dz.x && dlo.x == 0.0, dz.y && dlo.y == 0.0, dz.z && dlo.z == 0.0);
    bvec3 nhi = bvec3(dz.x && dhi.x == 0.0, dz.y && dhi.y == 0.0, dz.z && dhi.z == 0.0);
    lo = vec3(nlo.x ? -INF : lo.x, nlo.y ? -INF : lo.y, nlo.z ? -INF : lo.z);
    hi = vec3(nhi.x ? INF : hi.x, nhi.y ? INF : hi.y, nhi.z ? INF : hi.z);
    vec3 a = min(lo, hi);
    vec3 b = max(lo, hi);
    float tn = max(max(a.x, a.y), a.z);
    float tf = min(min(b.x, b.y), b.z);
    return tf >= max(tn, u_tmin) && tn <= tmax;
}

// Any hit with u_tmin < t < tmax (numpy's occluded for one ray).  Nodes are stored in
// depth-first order with a miss link (the node after their subtree), so the walk needs
// no stack: a node that passes its slab test continues with its first child (the next
// node) or, for a leaf, its triangles then its miss link; one that fails jumps to its
// miss link.  A node is tested iff its parent passed, as in numpy, and an any-hit
// answer does not depend on the order.  (Measured 4 %% faster on llvmpipe than a
// per-invocation stack: the demo's rays visit ~37 nodes and ~7 triangles each.)
bool occluded_ray(vec3 o, vec3 d, float tmax) {
    if (u_nodes == 0) return false;
    bvec3 dz = equal(d, vec3(0.0));
    // numpy: 1 / d where d != 0, else +inf.
    precise vec3 inv = vec3(dz.x ? INF : 1.0 / d.x, dz.y ? INF : 1.0 / d.y,
                            dz.z ? INF : 1.0 / d.z);
    int ni = 0;
    while (ni >= 0) {
        BvhNode nd = nodes[ni];
        if (!hit_node(nd, o, inv, dz, tmax)) {
            ni = nd.miss;
            continue;
        }
        if (nd.leaf < 0) {
            ++ni;  // the first child
            continue;
        }
        int first = nd.leaf >> %(leaf_bits)d;
        int count = nd.leaf & %(leaf_mask)d;
        for (int k = 0; k < count; ++k) {
            Tri tr = tris[first + k];
            if (u_use_blockers != 0 && blockers[tr.object_id] == 0u) continue;
            if (hit_triangle(o, d, tr, tmax)) return true;  // any hit: done
        }
        ni = nd.miss;
    }
    return false;
}
"""

_RAYS_MAIN = """
layout(std430, binding = 3) readonly buffer Origins { float origins[]; };
layout(std430, binding = 4) readonly buffer Directions { float directions[]; };
layout(std430, binding = 5) readonly buffer Tmax { float tmaxs[]; };
layout(std430, binding = 6) writeonly buffer Hits { uint hits[]; };
uniform uint u_rays;
uniform uint u_first;

void main() {
    uint r = u_first + gl_GlobalInvocationID.x;
    if (r >= u_rays) return;
    vec3 o = vec3(origins[3u * r], origins[3u * r + 1u], origins[3u * r + 2u]);
    vec3 d = vec3(directions[3u * r], directions[3u * r + 1u], directions[3u * r + 2u]);
    hits[r] = occluded_ray(o, d, tmaxs[r]) ? 1u : 0u;
}
"""

_LIGHT_MAIN = """
layout(std430, binding = 3) readonly buffer Light { float light_data[]; };
layout(std430, binding = 4) readonly buffer Points { float p_data[]; };
layout(std430, binding = 5) readonly buffer Normals { float ng_data[]; };
layout(std430, binding = 6) readonly buffer Receivers { uint receivers[]; };
layout(std430, binding = 7) writeonly buffer Visibility { float vis[]; };
layout(std430, binding = 8) readonly buffer Index { uint index_data[]; };
uniform uint u_n;
uniform uint u_rays;
uniform uint u_first;
uniform uint u_out_offset;
uniform int u_use_receivers;
uniform uint u_first_index;  // the bake index of point 0 (its light-sample rotation)
uniform int u_use_index;     // 1: the bake index of point i is index_data[i]
float ls_light(int k) { return light_data[k]; }
%(struct)s%(helpers)s%(libs)s
%(light)s
void main() {
    uint g = u_first + gl_GlobalInvocationID.x;
    if (g >= u_rays) return;
    uint j = g / u_n;  // sample-major: neighbouring invocations share a light sample
    uint i = g - j * u_n;
    float v = 1.0;
    if (u_use_receivers != 0 && receivers[i] == 0u) {
        v = 0.0;  // light linking: the light does not reach this point
    } else {
        vec3 P = vec3(p_data[3u * i], p_data[3u * i + 1u], p_data[3u * i + 2u]);
        vec3 Ng = vec3(ng_data[3u * i], ng_data[3u * i + 1u], ng_data[3u * i + 2u]);
        // The shading kernel's sample numbers (numpy_backend.light_sample_uv).
        uint gi = u_use_index != 0 ? index_data[i] : u_first_index + i;
        vec2 u = ls_sample_u(int(j), gi);
        LightSample ls = %(function)s(P, u, 0);
        // shade.ray_offset and the tmax shortening in double, as numpy computes them,
        // so that the float32 ray equals numpy's bit for bit given the same L.
        dvec3 Pd = dvec3(P);
        dvec3 Nd = dvec3(Ng);
        precise dvec3 nl = Nd * dvec3(ls.L);
        precise double side_dot = (nl.x + nl.y) + nl.z;
        double side = side_dot < 0.0LF ? -1.0LF : 1.0LF;
        dvec3 ap = abs(Pd);
        precise double scale = max(1.0e-5LF, 1.0e-6LF * max(max(ap.x, ap.y), ap.z));
        precise dvec3 od = Pd + (Nd * side) * scale;
        float dist = ls.distance;
        bool finite = (floatBitsToUint(dist) & 0x7f800000u) != 0x7f800000u;
        precise double dd = (finite ? double(dist) : 1.0e30LF) * %(shorten)s;
        if (occluded_ray(vec3(od), ls.L, float(dd))) v = 0.0;
    }
    vis[u_out_offset + g] = v;
}
"""


def _header(local_size: int) -> str:
    return f"#version 430\nlayout(local_size_x = {local_size}) in;\n"


def _traversal_source() -> str:
    return _TRAVERSAL % {"eps": float_literal(1e-12), "leaf_bits": LEAF_BITS,
                         "leaf_mask": (1 << LEAF_BITS) - 1}


def _light_struct() -> str:
    # The LightSample struct of the shading kernel (glsl.build_kernel).
    fields = {**ir.LIGHT_OUTPUTS, "visibility": ir.FLOAT}
    body = "\n".join(f"    {GLSL_TYPES[t]} {k};" for k, t in fields.items())
    return f"struct LightSample {{\n{body}\n}};\n"


def rays_source(local_size: int = LOCAL_SIZE) -> str:
    """The compute shader of :meth:`GpuShadowTracer.trace_rays`."""
    return _header(local_size) + _traversal_source() + _RAYS_MAIN


def light_source(module: GlslLightModule, local_size: int = LOCAL_SIZE) -> str:
    """The compute shader of :meth:`GpuShadowTracer.light_visibility` for one light type."""
    libs = glsl_source(module.lib_funcs) if module.lib_funcs else ""
    main = _LIGHT_MAIN % {"struct": _light_struct(), "helpers": HELPERS, "libs": libs,
                          "light": module.source, "function": module.function,
                          "shorten": f"{1.0 - 1e-4!r}LF"}
    return _header(local_size) + _traversal_source() + main


# --------------------------------------------------------------------------- packing


def bvh_depth(bvh: Any) -> int:
    """Depth of the BVH's deepest node (the root has depth 0; -1 for an empty BVH)."""
    n = bvh.node_count
    if n == 0:
        return -1
    depth, frontier = 0, np.array([0])
    left = np.asarray(bvh.left)
    right = np.asarray(bvh.right)
    while True:
        inner = frontier[left[frontier] >= 0]
        if len(inner) == 0:
            return depth
        frontier = np.concatenate([left[inner], right[inner]])
        depth += 1
        if depth > n:
            raise ShadowRayError("the BVH's child links form a cycle")


def pack_nodes(bvh: Any) -> np.ndarray:
    """The BVH nodes as std430 ``BvhNode`` records in depth-first order, each with its
    miss link (the next node after its subtree, -1 at the end) and, for a leaf, its
    triangles packed as ``first << LEAF_BITS | count`` (-1 for inner nodes)."""
    n = bvh.node_count
    out = np.zeros(n, _NODE_DTYPE)
    if n == 0:
        return out
    left, right, count = (np.asarray(x) for x in (bvh.left, bvh.right, bvh.count))
    order, stack = [], [0]
    while stack:  # preorder: a node, its left subtree, its right subtree
        ni = stack.pop()
        order.append(ni)
        if left[ni] >= 0:
            stack.append(int(right[ni]))
            stack.append(int(left[ni]))
    order = np.asarray(order, np.int64)
    if len(order) != n:
        raise ShadowRayError(f"the BVH's {n} nodes are not one tree ({len(order)} reached)")
    size = np.ones(n, np.int64)  # subtree sizes, children before parents
    for ni in order[::-1]:
        if left[ni] >= 0:
            size[ni] += size[left[ni]] + size[right[ni]]
    pos = np.arange(n)
    miss = pos + size[order]
    leaf = left[order] < 0
    if np.any(count[order][leaf] >= 1 << LEAF_BITS) or \
            np.any(right[order][leaf] >= 1 << (31 - LEAF_BITS)):
        raise ShadowRayError(f"BVH leaves must hold fewer than {1 << LEAF_BITS} triangles "
                             f"and start below {1 << (31 - LEAF_BITS)}")
    out["bmin"] = np.asarray(bvh.bmin)[order]
    out["bmax"] = np.asarray(bvh.bmax)[order]
    out["miss"] = np.where(miss < n, miss, -1)
    out["leaf"] = np.where(leaf, (right[order] << LEAF_BITS) | count[order], -1)
    return out


def pack_triangles(geometry: Any) -> np.ndarray:
    """Triangles (in BVH order) as std430 ``Tri`` records."""
    out = np.zeros(geometry.triangle_count, _TRI_DTYPE)
    out["v0"] = geometry.v0
    out["e1"] = geometry.e1
    out["e2"] = geometry.e2
    out["object_id"] = geometry.object_id
    return out


def _check_bvh(bvh: Any) -> None:
    n = bvh.node_count
    g = bvh.geometry
    t = g.triangle_count
    for name in ("bmin", "bmax"):
        a = np.asarray(getattr(bvh, name))
        if a.shape != (n, 3):
            raise ShadowRayError(f"BVH {name} has shape {a.shape}, expected ({n}, 3)")
    for name in ("right", "count"):
        a = np.asarray(getattr(bvh, name))
        if a.shape != (n,):
            raise ShadowRayError(f"BVH {name} has shape {a.shape}, expected ({n},)")
    for name in ("v0", "e1", "e2"):
        a = np.asarray(getattr(g, name))
        if a.shape != (t, 3):
            raise ShadowRayError(f"geometry {name} has shape {a.shape}, expected ({t}, 3)")
    if n == 0:
        return
    left, right, count = (np.asarray(x) for x in (bvh.left, bvh.right, bvh.count))
    inner = left >= 0
    if np.any(left[inner] >= n) or np.any(right[inner] < 0) or np.any(right[inner] >= n):
        raise ShadowRayError(f"BVH inner nodes must name children in [0, {n})")
    leaf = ~inner
    if np.any(count[leaf] < 0) or np.any(right[leaf] < 0) \
            or np.any(right[leaf] + count[leaf] > t):
        raise ShadowRayError(f"BVH leaves must name triangle ranges within [0, {t})")
    if t and np.asarray(g.object_id).min() < 0:
        raise ShadowRayError("object ids must be >= 0")


def _is_buffer(x: Any) -> bool:
    return hasattr(x, "bind_to_storage_buffer")


# --------------------------------------------------------------------------- tracer


@dataclass(frozen=True)
class ShadowTracerDescription:
    """What a :class:`GpuShadowTracer` holds (plain data, no GL objects)."""

    nodes: int
    triangles: int
    object_ids: int  # max object id + 1: a blocker mask needs at least this many entries
    depth: int  # of the deepest BVH node (root 0, -1 when empty)
    stack_depth: int = STACK_DEPTH
    local_size: int = LOCAL_SIZE

    @property
    def gpu_bytes(self) -> int:
        """Bytes of the node and triangle buffers."""
        return self.nodes * NODE_BYTES + self.triangles * TRIANGLE_BYTES


@dataclass
class ShadowVisibility:
    """Visibility of one light's samples at ``points`` shading points, in a GL buffer.

    The floats ``[offset, offset + samples * points)`` of ``buffer`` hold
    ``vis[j * points + i]`` (1 visible, 0 shadowed or not reached).  When ``owned``,
    the buffer was allocated for this result: :meth:`release` frees it.
    """

    buffer: Any
    samples: int
    points: int
    offset: int = 0
    owned: bool = False

    def read(self) -> np.ndarray:
        """The visibility as a numpy array ``(samples, points)`` float32 (a readback)."""
        size = self.samples * self.points * 4
        if size == 0:
            return np.zeros((self.samples, self.points), np.float32)
        data = self.buffer.read(size=size, offset=self.offset * 4)
        return np.frombuffer(data, np.float32).reshape(self.samples, self.points).copy()

    def release(self) -> None:
        """Free the buffer if this result owns it."""
        if self.owned and self.buffer is not None:
            self.buffer.release()
            self.buffer = None


@dataclass
class _Temps:
    """GL buffers made for one call, freed when it returns."""

    ctx: Any
    items: list = field(default_factory=list)

    def upload(self, a: np.ndarray):
        data = np.ascontiguousarray(a).tobytes()
        buf = self.ctx.buffer(data if data else b"\0\0\0\0")
        self.items.append(buf)
        return buf

    def reserve(self, nbytes: int):
        buf = self.ctx.buffer(reserve=max(nbytes, 4))
        self.items.append(buf)
        return buf

    def release(self) -> None:
        for b in reversed(self.items):
            b.release()
        self.items.clear()


class GpuShadowTracer:
    """The BVH and its triangles on the GPU, and shadow rays traced through them.

    ``ctx`` is a moderngl context (OpenGL 4.3); ``bvh`` a
    :class:`lightspeed.compiler.bake.bvh.BVH`.  Call :meth:`release` when done.
    """

    def __init__(self, ctx: Any, bvh: Any, local_size: int = LOCAL_SIZE) -> None:
        _check_bvh(bvh)
        depth = bvh_depth(bvh)
        # An inner node at depth k has at most k pending siblings below it on the
        # stack and pushes two more: k + 2 slots.  Check once here instead of per ray.
        inner_depth = depth - 1 if depth > 0 else 0
        if bvh.node_count and inner_depth + 2 > STACK_DEPTH:
            raise ShadowRayError(f"BVH depth {depth} needs a traversal stack of "
                                 f"{inner_depth + 2}, the shader has {STACK_DEPTH}")
        ids = np.asarray(bvh.geometry.object_id)
        self.ctx = ctx
        self.desc = ShadowTracerDescription(
            nodes=bvh.node_count, triangles=bvh.geometry.triangle_count,
            object_ids=int(ids.max()) + 1 if len(ids) else 0, depth=depth,
            local_size=local_size)
        self._programs: dict[str, Any] = {}
        self._res: list = []
        try:
            self.nodes = self._buf(pack_nodes(bvh))
            self.triangles = self._buf(pack_triangles(bvh.geometry))
            self._no_mask = self._buf(np.zeros(1, np.uint32))  # bound when a mask is off
            self._rays_prog = self._program("rays", lambda: rays_source(local_size))
        except Exception:
            self.release()
            raise

    # ---- resources

    def _buf(self, a: np.ndarray):
        data = np.ascontiguousarray(a).tobytes()
        buf = self.ctx.buffer(data if data else b"\0\0\0\0")
        self._res.append(buf)
        return buf

    def _program(self, key: str, source: Callable[[], str]):
        prog = self._programs.get(key)
        if prog is None:
            prog = self.ctx.compute_shader(source())
            self._programs[key] = prog
        return prog

    def light_program(self, module: GlslLightModule):
        """The compiled visibility program for a light type (compiled once per source)."""
        return self._program("light:" + module.source,
                             lambda: light_source(module, self.desc.local_size))

    @property
    def programs(self) -> int:
        """Number of compiled programs (the raw-ray one and one per light type)."""
        return len(self._programs)

    def release(self) -> None:
        """Release the GL buffers and programs."""
        for prog in self._programs.values():
            prog.release()
        self._programs.clear()
        for obj in reversed(self._res):
            obj.release()
        self._res.clear()

    # ---- shared setup

    def _set(self, prog, name: str, value: Any) -> None:
        if name in prog:  # unused uniforms are optimised away
            prog[name].value = value

    def _bind_geometry(self, prog, temps: _Temps, blocker_mask: np.ndarray | None,
                       tmin: float) -> None:
        self.nodes.bind_to_storage_buffer(0)
        self.triangles.bind_to_storage_buffer(1)
        if blocker_mask is not None:
            mask = np.asarray(blocker_mask)
            if mask.ndim != 1 or len(mask) < self.desc.object_ids:
                raise ShadowRayError(
                    f"blocker mask has shape {mask.shape}, expected one entry per object "
                    f"id: at least ({self.desc.object_ids},)")
            temps.upload(mask.astype(bool).astype(np.uint32)).bind_to_storage_buffer(2)
        else:
            self._no_mask.bind_to_storage_buffer(2)
        self._set(prog, "u_nodes", self.desc.nodes)
        self._set(prog, "u_use_blockers", 0 if blocker_mask is None else 1)
        self._set(prog, "u_tmin", float(tmin))

    def _dispatch(self, prog, rays: int) -> None:
        # Chunks of at most MAX_GROUPS work groups (the portable limit per dimension).
        step = MAX_GROUPS * self.desc.local_size
        for first in range(0, rays, step):
            self._set(prog, "u_first", first)
            count = min(step, rays - first)
            prog.run(group_x=(count + self.desc.local_size - 1) // self.desc.local_size)

    # ---- raw rays

    def trace_rays(self, origins: np.ndarray, directions: np.ndarray, tmax: Any,
                   blocker_mask: np.ndarray | None = None, tmin: float = 0.0) -> np.ndarray:
        """Whether each ray hits a triangle with ``tmin < t < tmax`` (bool ``(R,)``).

        Same arguments as :func:`lightspeed.compiler.bake.bvh.occluded`: origins and
        directions ``(R, 3)``, ``tmax`` a scalar or ``(R,)``, ``blocker_mask`` bool per
        object id (None: every triangle blocks).
        """
        o = np.asarray(origins, np.float32)
        d = np.asarray(directions, np.float32)
        if o.ndim != 2 or o.shape[1] != 3:
            raise ShadowRayError(f"origins have shape {o.shape}, expected (R, 3)")
        r = len(o)
        if d.shape != (r, 3):
            raise ShadowRayError(f"directions have shape {d.shape}, expected ({r}, 3)")
        tm = np.asarray(tmax, np.float32)
        if tm.ndim > 1 or (tm.ndim == 1 and len(tm) != r):
            raise ShadowRayError(f"tmax has shape {tm.shape}, expected () or ({r},)")
        tm = np.broadcast_to(tm, (r,))
        if r >= 2 ** 31:  # invocation indices are 32-bit in the shader
            raise ShadowRayError(f"{r} rays is too many for one call (expected < 2**31)")
        if r == 0:
            return np.zeros(0, bool)
        prog = self._rays_prog
        temps = _Temps(self.ctx)
        try:
            self._bind_geometry(prog, temps, blocker_mask, tmin)
            temps.upload(o).bind_to_storage_buffer(3)
            temps.upload(d).bind_to_storage_buffer(4)
            temps.upload(tm).bind_to_storage_buffer(5)
            hits = temps.reserve(4 * r)
            hits.bind_to_storage_buffer(6)
            self._set(prog, "u_rays", r)
            self._dispatch(prog, r)
            return np.frombuffer(hits.read(), np.uint32)[:r] != 0
        finally:
            temps.release()

    # ---- lights

    def light_visibility(self, module: GlslLightModule, record: np.ndarray, samples: int,
                         P: Any, Ng: Any, n: int | None = None,
                         blocker_mask: np.ndarray | None = None,
                         receiver_mask: Any = None, out: Any = None,
                         out_offset: int = 0, index: Any = 0) -> ShadowVisibility:
        """Shadow-ray visibility of one light's ``samples`` samples at ``n`` points.

        The GPU twin of :func:`lightspeed.compiler.bake.shade.light_visibility` (which
        returns the transpose): sample ``j`` of point ``i`` uses the shading kernel's
        sample numbers ``light_sample_uv(j, index)`` (``index``: the points' bake
        indices, an int for ``index .. index + n - 1`` or an array of ``n``), the light
        function gives ``L`` and the distance,
        the origin is ``shade.ray_offset(P, Ng, L)`` and ``tmax = distance (1 - 1e-4)``.

        ``module``/``record``: the light's :class:`GlslLightModule` and its packed
        parameters (``module.pack(params)``).  ``P``, ``Ng``: ``(n, 3)`` numpy arrays or
        GL buffers of ``3 n`` float32 (``n`` then defaults to what ``P`` holds).
        ``blocker_mask``: bool per object id (shadow linking), None for all casters.
        ``receiver_mask``: per point, bool array or GL buffer of uint32 (light
        linking), None when the light reaches every point.  ``out``: a GL buffer to
        write into at float ``out_offset`` (the runtime's resident visibility);
        otherwise a new buffer, owned by the result.
        """
        rec = np.asarray(record, np.float32).reshape(-1)
        if len(rec) != module.size:
            raise ShadowRayError(f"light record has {len(rec)} floats, the "
                                 f"{module.light_type} module expects {module.size}")
        samples = int(samples)
        if samples < 1:
            raise ShadowRayError(f"samples must be >= 1, got {samples}")
        if n is None:
            n = P.size // 12 if _is_buffer(P) else len(np.asarray(P))
        n = int(n)
        rays = samples * n
        if rays >= 2 ** 31:  # invocation indices are 32-bit in the shader
            raise ShadowRayError(f"{samples} samples x {n} points is too many rays for one "
                                 f"call (expected fewer than 2**31)")
        if out is not None and out.size < 4 * (out_offset + rays):
            raise ShadowRayError(f"visibility buffer holds {out.size // 4} floats, expected "
                                 f"at least {out_offset + rays} (offset {out_offset} + "
                                 f"{samples} samples x {n} points)")
        temps = _Temps(self.ctx)
        result = None
        try:
            pbuf = self._points(temps, P, n, "P")
            nbuf = self._points(temps, Ng, n, "Ng")
            if receiver_mask is None:
                rbuf = self._no_mask
            elif _is_buffer(receiver_mask):
                if receiver_mask.size < 4 * n:
                    raise ShadowRayError(f"receiver mask buffer holds {receiver_mask.size // 4}"
                                         f" uint32, expected {n} (one per point)")
                rbuf = receiver_mask
            else:
                m = np.asarray(receiver_mask)
                if m.shape != (n,):
                    raise ShadowRayError(f"receiver mask has shape {m.shape}, expected ({n},)")
                rbuf = temps.upload(m.astype(bool).astype(np.uint32))
            if out is None:
                out = self.ctx.buffer(reserve=max(4 * rays, 4))
                result = ShadowVisibility(out, samples, n, 0, owned=True)
            else:
                result = ShadowVisibility(out, samples, n, int(out_offset))
            if rays == 0:
                return result
            prog = self.light_program(module)
            self._bind_geometry(prog, temps, blocker_mask, 0.0)
            temps.upload(rec).bind_to_storage_buffer(3)
            pbuf.bind_to_storage_buffer(4)
            nbuf.bind_to_storage_buffer(5)
            rbuf.bind_to_storage_buffer(6)
            out.bind_to_storage_buffer(7)
            if isinstance(index, (int, np.integer)):
                self._no_mask.bind_to_storage_buffer(8)  # not read
                self._set(prog, "u_first_index", int(index))
                self._set(prog, "u_use_index", 0)
            else:
                ix = np.asarray(index)
                if ix.shape != (n,):
                    raise ShadowRayError(f"index has shape {ix.shape}, expected ({n},)")
                temps.upload(ix.astype(np.uint32)).bind_to_storage_buffer(8)
                self._set(prog, "u_first_index", 0)
                self._set(prog, "u_use_index", 1)
            self._set(prog, "u_n", n)
            self._set(prog, "u_rays", rays)
            self._set(prog, "u_out_offset", int(out_offset))
            self._set(prog, "u_use_receivers", 0 if receiver_mask is None else 1)
            self._dispatch(prog, rays)
            return result
        except Exception:
            if result is not None:
                result.release()  # frees only a buffer made here, never the caller's
            raise
        finally:
            temps.release()

    def _points(self, temps: _Temps, a: Any, n: int, name: str):
        if _is_buffer(a):
            if a.size < 12 * n:
                raise ShadowRayError(f"{name} buffer holds {a.size // 12} points "
                                     f"({a.size} bytes), expected {n} (3 float32 each)")
            return a
        arr = np.asarray(a, np.float32)
        if arr.shape != (n, 3):
            raise ShadowRayError(f"{name} has shape {arr.shape}, expected ({n}, 3)")
        return temps.upload(arr)
