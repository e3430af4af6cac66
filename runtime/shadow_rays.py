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
from typing import Any, Callable, Iterator

import numpy as np

from lightspeed.compiler.backends.glsl import GlslLightModule, float_literal
from lightspeed.compiler.backends.glsl_runner import set_uniform
from lightspeed.compiler.bake.shade import RAY_SHORTEN, RAY_TNEAR

from . import shader_files

LOCAL_SIZE = 256
STACK_DEPTH = 64  # as the numpy tracer's (bvh.STACK_DEPTH)
MAX_GROUPS = 65535  # the GL minimum for GL_MAX_COMPUTE_WORK_GROUP_COUNT[0]
#: Light samples per ray-making call for a CPU tracer (:meth:`GpuLightRays.
#: light_ray_batches`): a point's samples share the light's prepared part, and one
#: batch is the adaptive rule's first samples (``shadow_sampling``), traced in one call.
RAY_BATCH = 4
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
# The sources are package files (shaders/shadow_traversal.glsl, shadow_rays.glsl,
# shadow_light.glsl; shader_files.render fills their placeholders).


def _traversal_source() -> str:
    return shader_files.render("shadow_traversal.glsl", eps=float_literal(1e-12),
                               leaf_bits=LEAF_BITS, leaf_mask=(1 << LEAF_BITS) - 1)


def _double(x: float) -> str:
    """A GLSL double literal that reads back as exactly ``x``."""
    return f"{float(x)!r}LF"


def _ray_start_source() -> str:
    return shader_files.render("shadow_ray_start.glsl", shorten=_double(RAY_SHORTEN),
                               tnear=_double(RAY_TNEAR))


def rays_source(local_size: int = LOCAL_SIZE) -> str:
    """The compute shader of :meth:`GpuShadowTracer.trace_rays`."""
    return shader_files.render("shadow_rays.glsl", local_size=int(local_size),
                               traversal=_traversal_source())


def light_source(module: GlslLightModule, local_size: int = LOCAL_SIZE) -> str:
    """The compute shader of :meth:`GpuShadowTracer.light_visibility` for one light type."""
    return shader_files.render("shadow_light.glsl", local_size=int(local_size),
                               traversal=_traversal_source(),
                               light_function=shader_files.light_function(module),
                               function=module.function, ray_start=_ray_start_source())


def ray_setup_source(module: GlslLightModule, local_size: int = LOCAL_SIZE) -> str:
    """The compute shader of :meth:`GpuLightRays.light_ray_batches` for one light type."""
    return shader_files.render("shadow_ray_setup.glsl", local_size=int(local_size),
                               light_function=shader_files.light_function(module),
                               prep=module.prep_function, prep_struct=module.prep_struct,
                               sample=module.sample_function, ray_start=_ray_start_source())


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
        _set(prog, name, value)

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
        _dispatch(prog, rays, self.desc.local_size)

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
                         out_offset: int = 0, index: Any = 0,
                         first_sample: int = 0) -> ShadowVisibility:
        """Shadow-ray visibility of one light's ``samples`` samples at ``n`` points:
        light samples ``first_sample .. first_sample + samples - 1`` (row ``j`` of the
        result is sample ``first_sample + j``).

        The GPU twin of :func:`lightspeed.compiler.bake.shade.light_visibility` (which
        returns the transpose): sample ``j`` of point ``i`` uses the shading kernel's
        sample numbers ``light_sample_uv(j, index)`` (``index``: the points' bake
        indices, an int for ``index .. index + n - 1`` or an array of ``n``), the light
        function gives ``L`` and the distance,
        and the rays are ``shade.shadow_rays``' (lifted origins, tnear, ``tmax`` just
        short of the light).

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
        if first_sample < 0:
            raise ShadowRayError(f"first_sample must be >= 0, got {first_sample}")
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
            self._set(prog, "u_first_sample", int(first_sample))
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
        return _points(temps, a, n, name)


class GpuLightRays:
    """Shadow rays made on the GPU for a CPU tracer (:meth:`light_rays`).

    Where the CPU traces (Embree, on a software renderer), the light function still runs
    in GLSL: its numpy twin costs seconds at a frame's points. Needs no BVH on the GPU.
    Call :meth:`release` when done.
    """

    def __init__(self, ctx: Any, local_size: int = LOCAL_SIZE) -> None:
        self.ctx = ctx
        self.local_size = local_size
        self._programs: dict[str, Any] = {}
        self._unused = ctx.buffer(b"\0\0\0\0")

    def light_rays(self, module: GlslLightModule, record: np.ndarray, samples: int,
                   P: Any, Ng: Any, n: int | None = None, index: Any = 0,
                   first_sample: int = 0
                   ) -> Iterator[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
        """The shadow rays of :meth:`GpuShadowTracer.light_visibility`, for a CPU
        tracer: per light sample ``j`` (``first_sample .. first_sample + samples - 1``),
        ``(j, origins (n, 3), directions (n, 3), tmax (n,))`` float32 (the rows of
        :meth:`light_ray_batches`, one sample at a time)."""
        for j0, count, o, d, tmax in self.light_ray_batches(
                module, record, samples, P, Ng, n, index, first_sample):
            m = len(tmax) // max(count, 1)
            for k in range(count):
                yield j0 + k, o[k * m:(k + 1) * m], d[k * m:(k + 1) * m], tmax[k * m:(k + 1) * m]

    def light_ray_batches(self, module: GlslLightModule, record: np.ndarray, samples: int,
                          P: Any, Ng: Any, n: int | None = None, index: Any = 0,
                          first_sample: int = 0, batch: int = RAY_BATCH
                          ) -> Iterator[tuple[int, int, np.ndarray, np.ndarray, np.ndarray]]:
        """The shadow rays of :meth:`GpuShadowTracer.light_visibility`, for a CPU
        tracer, ``batch`` light samples at a time: ``(j0, count, origins (count n, 3),
        directions (count n, 3), tmax (count n,))`` float32, ray ``k n + i`` being
        sample ``j0 + k`` of point ``i``, for samples ``first_sample ..
        first_sample + samples - 1``.

        The light function runs here (its numpy twin is slow at a frame's points), its
        prepared part once per point and batch; the origins are lifted and ``tmax``
        shortened exactly as for the GPU's own rays, so a CPU tracer given them traces
        what this tracer would. Arguments as for
        :meth:`GpuShadowTracer.light_visibility`; no masks (blockers and receivers are
        the CPU tracer's and the caller's).
        """
        rec = np.asarray(record, np.float32).reshape(-1)
        if len(rec) != module.size:
            raise ShadowRayError(f"light record has {len(rec)} floats, the "
                                 f"{module.light_type} module expects {module.size}")
        if n is None:
            n = P.size // 12 if _is_buffer(P) else len(np.asarray(P))
        n = int(n)
        batch = max(1, min(int(batch), int(samples)))
        if n * batch * 3 >= 2 ** 32:
            raise ShadowRayError(f"{n} points x {batch} samples is too many for one call "
                                 f"(expected 3 x rays < 2**32)")
        temps = _Temps(self.ctx)
        try:
            pbuf = _points(temps, P, n, "P")
            nbuf = _points(temps, Ng, n, "Ng")
            prog = self._programs.get(module.source)
            if prog is None:
                prog = self._programs[module.source] = self.ctx.compute_shader(
                    ray_setup_source(module, self.local_size))
            temps.upload(rec).bind_to_storage_buffer(3)
            pbuf.bind_to_storage_buffer(4)
            nbuf.bind_to_storage_buffer(5)
            if isinstance(index, (int, np.integer)):
                self._unused.bind_to_storage_buffer(8)  # not read
                _set(prog, "u_first_index", int(index))
                _set(prog, "u_use_index", 0)
            else:
                ix = np.asarray(index)
                if ix.shape != (n,):
                    raise ShadowRayError(f"index has shape {ix.shape}, expected ({n},)")
                temps.upload(ix.astype(np.uint32)).bind_to_storage_buffer(8)
                _set(prog, "u_first_index", 0)
                _set(prog, "u_use_index", 1)
            o_buf = temps.reserve(max(12 * n * batch, 4))
            d_buf = temps.reserve(max(12 * n * batch, 4))
            t_buf = temps.reserve(max(4 * n * batch, 4))
            _set(prog, "u_n", n)
            end = int(first_sample) + int(samples)
            for j0 in range(int(first_sample), end, batch):
                count = min(batch, end - j0)
                rays = count * n
                o = np.empty((rays, 3), np.float32)
                d = np.empty((rays, 3), np.float32)
                tmax = np.empty(rays, np.float32)
                if rays:
                    o_buf.bind_to_storage_buffer(6)
                    d_buf.bind_to_storage_buffer(7)
                    t_buf.bind_to_storage_buffer(9)
                    _set(prog, "u_sample", j0)
                    _set(prog, "u_samples", count)
                    _dispatch(prog, n, self.local_size)
                    o_buf.read_into(o, size=12 * rays)
                    d_buf.read_into(d, size=12 * rays)
                    t_buf.read_into(tmax, size=4 * rays)
                yield j0, count, o, d, tmax
        finally:
            temps.release()

    def release(self) -> None:
        """Release the programs and the placeholder buffer."""
        for prog in self._programs.values():
            prog.release()
        self._programs.clear()
        if self._unused is not None:
            self._unused.release()
            self._unused = None


_set = set_uniform  # unused uniforms are optimised away


def _dispatch(prog: Any, count: int, local_size: int) -> None:
    """``count`` invocations in chunks of at most MAX_GROUPS work groups."""
    step = MAX_GROUPS * local_size
    for first in range(0, count, step):
        _set(prog, "u_first", first)
        prog.run(group_x=(min(step, count - first) + local_size - 1) // local_size)


def _points(temps: "_Temps", a: Any, n: int, name: str):
    if _is_buffer(a):
        if a.size < 12 * n:
            raise ShadowRayError(f"{name} buffer holds {a.size // 12} points "
                                 f"({a.size} bytes), expected {n} (3 float32 each)")
        return a
    arr = np.asarray(a, np.float32)
    if arr.shape != (n, 3):
        raise ShadowRayError(f"{name} has shape {arr.shape}, expected ({n}, 3)")
    return temps.upload(arr)
