"""The GL backend of a session: dynamic programs and the gather as compute shaders.

Per material, the cached channels live in one SSBO for the session; a kernel per
material and set of light types (``compiler.backends.glsl_kernel.build_kernel``: the
surface code and the light code generated separately and combined here) shades the
samples a level needs, writing into one colour buffer at the material's offset.  The gather
(``runtime.gather.GpuGather``) then walks the indirect framebuffer.  Shadows come from
the backend's *shadow device* (``runtime.gl_device.resolve_shadow_device``): the GPU
ray tracer (``runtime.shadow_rays``) or the CPU tracer behind
``compiler.bake.shade.light_visibility`` (Embree, else the numpy BVH), whose visibility
is uploaded like the GPU's; transparent shadows always take the CPU tracer.  Every GL
object is released by :meth:`GLBackend.release`.

What one frame costs, and what it does not redo: a light's visibility is uploaded once
per visibility array (per material, ``(light samples, samples)`` blocks in one buffer,
kept while the session keeps the array), every material's kernel is dispatched before
the first readback (one wait, not one per material), only the level's prefix of each
material is read back, and the gather uploads only the colours the level references.

:class:`GLBackendBase` holds what this backend shares with the streaming one
(``runtime.tiled.TiledGLBackend``, for caches over the memory budget): the kernels,
their dispatch and the shadow rays.
"""

from __future__ import annotations

import weakref
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Sequence

import numpy as np

from lightspeed.compiler.backends import glsl, glsl_kernel, glsl_runner
from lightspeed.compiler.backends import numpy_backend as nb
from lightspeed.compiler.bake import shade as bshade
from lightspeed.compiler.bake.ifb import LEVELS

from .gather import GpuGather
from .gl_device import SHADOW_DEVICES, ShadowDevice, resolve_shadow_device
from .shadow_rays import RAY_BATCH, GpuLightRays, GpuShadowTracer

#: Byte alignment of storage-buffer binding offsets we rely on (the largest
#: GL_SHADER_STORAGE_BUFFER_OFFSET_ALIGNMENT of common drivers).
SSBO_ALIGN = 256


class GLBackendBase:
    """What every GL relighting backend shares: the context, the per-material kernels
    (compiled on first use), their dispatch, and the shadow rays (on the GPU tracer or
    the CPU one: ``shadow_device``, "auto", "cpu" or "gpu", resolved on the context's
    GL device; :meth:`set_shadow_device` changes it).

    Subclasses own the data (resident for :class:`GLBackend`, streamed for
    ``runtime.tiled.TiledGLBackend``) and release it before calling
    :meth:`release` here.
    """

    def __init__(self, bake: Any, ctx: Any = None, shadow_device: str = "auto") -> None:
        if shadow_device not in SHADOW_DEVICES:  # before a context is made
            raise ValueError(f"shadow_device must be one of {', '.join(SHADOW_DEVICES)}, "
                             f"not {shadow_device!r}")
        self.bake = bake
        self.own_ctx = ctx is None
        if ctx is None:
            from lightspeed.compiler.gl_context import create_context

            ctx = create_context()
        self.ctx = ctx
        self.n = len(bake.sample_triangle)
        self._res: list = []
        self._kernels: dict[tuple, Any] = {}
        self._tracer = None
        self._light_rays = None  # GLSL-made rays for the CPU tracer (shadow_rays.GpuLightRays)
        self._modules = {k: glsl.generate_glsl(m.dynamic, m.layout, f"m{k}")
                         for k, m in enumerate(bake.materials)}
        self.shadow: ShadowDevice = resolve_shadow_device(shadow_device, ctx)
        # (n, 3) float32 per shading sample: what light programs see as geom('Ng') (the
        # world light samples about it); the session sets it (``shade.light_normals``),
        # the kernels of a world read it.
        self.light_normals: np.ndarray | None = None

    def _light_normals(self, rows: slice | np.ndarray) -> np.ndarray:
        """The light normals of the shading samples ``rows`` (a kernel reads them)."""
        if self.light_normals is None:
            raise RuntimeError("a light samples about the shading normal but the backend "
                               "has no light_normals: the session sets them "
                               "(shade.light_normals(bake))")
        return np.ascontiguousarray(self.light_normals[rows], np.float32)

    @property
    def shadow_device(self) -> str:
        """Where shadow rays are traced: "cpu" or "gpu" (resolved)."""
        return self.shadow.device

    def set_shadow_device(self, choice: str) -> ShadowDevice:
        """Trace shadow rays on ``choice`` ("auto", "cpu" or "gpu") from now on;
        returns the resolved device with its note.  Visibility already traced stays."""
        self.shadow = resolve_shadow_device(choice, self.ctx)
        return self.shadow

    def traces_on_gpu(self, light: Any, shadow_ctx: Any) -> bool:
        """Whether :meth:`visibility` traces ``light``'s rays with the GPU tracer: the
        shadow device is the GPU, the light casts shadows, and no material casts
        transparent shadows (only the CPU tracer evaluates them)."""
        return (self.shadow.device == "gpu" and shadow_ctx is not None
                and light.cast_shadow and shadow_ctx.transparent is None)

    def _keep(self, obj):
        self._res.append(obj)
        return obj

    def release(self) -> None:
        """Release the kernels, the shadow tracer, the kept GL objects and the context
        (when this backend made it)."""
        for prog in self._kernels.values():
            prog.release()
        self._kernels.clear()
        if self._tracer is not None:
            self._tracer.release()
            self._tracer = None
        if self._light_rays is not None:
            self._light_rays.release()
            self._light_rays = None
        for obj in reversed(self._res):
            obj.release()
        self._res.clear()
        if self.own_ctx and self.ctx is not None:
            self.ctx.release()
            self.ctx = None

    # ------------------------------------------------------------------ kernels

    def _kernel(self, k: int, programs: tuple) -> tuple[Any, glsl_kernel.GlslKernel]:
        key = (k, programs)
        if key not in self._kernels:
            mods = [glsl.generate_light_glsl(p) for p in programs]
            kern = glsl_kernel.build_kernel(self._modules[k], mods, shadows=True)
            self._kernels[key] = self.ctx.compute_shader(kern.source)
            self._kernels[key]._ls_kernel = kern  # description kept with its program
        prog = self._kernels[key]
        return prog, prog._ls_kernel

    _set = staticmethod(glsl_runner.set_uniform)

    def _set_params(self, prog, kern: glsl_kernel.GlslKernel, params: dict) -> None:
        """The material's editable inputs (their baked defaults where not edited)."""
        for u in kern.surface.uniforms:
            v = params.get(u.param, u.default)
            self._set(prog, u.glsl, tuple(float(x) for x in v)
                      if isinstance(v, (tuple, list)) else v)

    def _dispatch(self, prog, kern: glsl_kernel.GlslKernel, count: int, out_offset: int,
                  light_count: int, vis_stride: int, emission: bool,
                  first_index: int | None = None, use_index: bool = False,
                  first_row: int = 0, vis_row: tuple[int, int] = (0, 0)) -> None:
        """Run a material kernel over rows ``first_row..count`` (buffers already bound).

        ``first_index``: the bake index of row 0 (its light-sample rotation; default
        ``out_offset``); ``use_index``: the indices are in the buffer bound at 5;
        ``vis_row``: ``(light samples per row, row of row 0)`` of a visibility buffer
        with a row per shading sample (``(0, 0)``: a row per light sample, of
        ``vis_stride`` values).
        """
        self._set(prog, "u_n", count)
        self._set(prog, "u_first_row", first_row)
        self._set(prog, "u_out_offset", out_offset)
        self._set(prog, "u_first_index", out_offset if first_index is None else first_index)
        self._set(prog, "u_use_index", 1 if use_index else 0)
        self._set(prog, "u_light_first", 0)
        self._set(prog, "u_light_count", light_count)
        self._set(prog, "u_vis_first", 0)
        self._set(prog, "u_vis_stride", vis_stride)
        self._set(prog, "u_vis_row_size", vis_row[0])
        self._set(prog, "u_vis_row0", vis_row[1])
        self._set(prog, "u_emission", 1 if emission else 0)
        self._set(prog, "u_use_base", 0)
        self._set(prog, "u_scale", 1.0)
        rows = max(count - first_row, 0)
        prog.run(group_x=max((rows + kern.local_size - 1) // kern.local_size, 1))

    # ------------------------------------------------------------------ shadows

    def _cpu_visibility(self, st: Any, points: dict, shadow_ctx: Any, receive,
                        index: np.ndarray | None, first_sample: int = 0) -> np.ndarray:
        """Visibility through the CPU tracer (``shade.trace_rays``: Embree, else the
        numpy BVH), of rays made here by the GLSL light function
        (``shadow_rays.GpuLightRays``): the same rays the GPU tracer would trace, and
        far cheaper to make than with the light's numpy twin."""
        if self._light_rays is None:
            self._light_rays = GpuLightRays(self.ctx)
        P = np.ascontiguousarray(points["P"], np.float32)
        Ng = np.ascontiguousarray(points["Ng"], np.float32)
        module = glsl.generate_light_glsl(st.instance.program)
        mask = bshade.blocker_mask(shadow_ctx, self.bake.scene, st.light)
        record = module.pack(st.instance.params)
        n = len(P)
        count = st.instance.samples - first_sample
        vis = np.ones((n, count), dtype=np.float32)
        step = self._rays_chunk(n)

        def trace(a: int, b: int, j: int, samples: int, o, d, tmax) -> None:
            v = bshade.trace_rays(shadow_ctx, o, d, tmax, mask)  # sample-major
            c = j - first_sample
            vis[a:b, c:c + samples] = v.reshape(samples, b - a).T

        # GL makes the next batch of samples' rays (on this thread: the context is
        # current here) while the CPU tracer, which releases the GIL, traces this one's.
        with ThreadPoolExecutor(1) as pool:
            pending = None
            for a in range(0, n, step):
                b = min(a + step, n)
                for j, samples, o, d, tmax in self._light_rays.light_ray_batches(
                        module, record, count, P[a:b], Ng[a:b],
                        index=a if index is None else index[a:b],
                        first_sample=first_sample):
                    if pending is not None:
                        pending.result()
                    pending = pool.submit(trace, a, b, j, samples, o, d, tmax)
            if pending is not None:
                pending.result()
        if receive is not None:
            vis[~np.asarray(receive, bool)] = 0.0
        return vis

    #: GL bytes per point while making CPU rays: P, Ng (12 each) and the bake index
    #: (4), then per light sample of a batch an origin, a direction (12 each) and tmax.
    RAY_BYTES = 28 + RAY_BATCH * 28

    def _rays_chunk(self, points: int) -> int:
        """Points per GLSL ray-making call for the CPU tracer (all of them here)."""
        return max(points, 1)

    def _visibility_chunk(self, samples: int, points: int) -> int:
        """Shading points traced per tracer call (all of them here)."""
        return max(points, 1)

    def visibility(self, st: Any, points: dict, shadow_ctx: Any, receive,
                   subset: bool = False, index: np.ndarray | None = None,
                   first_sample: int = 0) -> np.ndarray | None:
        """Visibility ``(n, samples - first_sample)`` of one light's samples
        ``first_sample ..`` at the shading points ``points``.

        Traced on the GPU (``shadow_rays.GpuShadowTracer``, equal to the numpy tracer)
        when :meth:`traces_on_gpu`, else by the CPU tracer on rays the GLSL light
        function makes (:meth:`_cpu_visibility`: Embree or the numpy BVH).  GPU
        points are traced in chunks of :meth:`_visibility_chunk` (rays are
        independent: the chunking does not change the result).  ``index``: the
        points' bake indices (their light-sample rotation), needed for a subset; None:
        the points are every sample, in order.  Either way the array is uploaded by
        :meth:`GLBackend.shade` (a coarse level's rows only).
        """
        if subset and index is None:
            raise ValueError("a subset of the shading samples needs their bake indices")
        if shadow_ctx is None or not st.light.cast_shadow:
            return bshade.light_visibility(None, self.bake.scene, st.light, st.instance,
                                           points["P"], points["Ng"], receive, index,
                                           first_sample)
        if not self.traces_on_gpu(st.light, shadow_ctx):
            return self._cpu_visibility(st, points, shadow_ctx, receive, index,
                                        first_sample)
        if self._tracer is None:
            self._tracer = GpuShadowTracer(self.ctx, shadow_ctx.bvh)
        if subset:  # a coarse level's samples only
            P = np.ascontiguousarray(points["P"], np.float32)
            Ng = np.ascontiguousarray(points["Ng"], np.float32)
        else:
            if getattr(self, "_points", None) is None:
                self._points = (np.ascontiguousarray(points["P"], np.float32),
                                np.ascontiguousarray(points["Ng"], np.float32))
            P, Ng = self._points
        module = glsl.generate_light_glsl(st.instance.program)
        record = module.pack(st.instance.params)
        mask = bshade.blocker_mask(shadow_ctx, self.bake.scene, st.light)
        samples = st.instance.samples - first_sample
        n = len(P)
        step = self._visibility_chunk(samples, n)
        parts = []
        for a in range(0, max(n, 1), step):  # one call when n == 0 (an empty result)
            b = min(a + step, n)
            recv = receive if receive is None or (a == 0 and b == n) else receive[a:b]
            res = self._tracer.light_visibility(module, record, samples, P[a:b], Ng[a:b],
                                                blocker_mask=mask, receiver_mask=recv,
                                                index=a if index is None else index[a:b],
                                                first_sample=first_sample)
            try:
                parts.append(np.ascontiguousarray(res.read().T))
            finally:
                res.release()
        return parts[0] if len(parts) == 1 else np.concatenate(parts)


class GLBackend(GLBackendBase):
    """GPU shading and gather for one bake (see the module docstring)."""

    def __init__(self, bake: Any, ctx: Any = None, shadow_device: str = "auto") -> None:
        super().__init__(bake, ctx, shadow_device)
        ctx = self.ctx  # the base made one when none was given
        try:
            self.channels = [self._keep(ctx.buffer(np.ascontiguousarray(
                m.channels, dtype=np.float32).tobytes() or b"\0" * 4))
                for m in bake.materials]
            self.out = self._keep(ctx.buffer(reserve=max(self.n, 1) * 12))
            self.base = self._keep(ctx.buffer(reserve=max(self.n, 1) * 12))
            self.gatherer = GpuGather(ctx, bake.ifb)
            self.colors = self._keep(ctx.buffer(reserve=max(self.n, 1) * 12))
            counts = [m.count for m in bake.materials]
            # Fully visible lights read ones with a row stride of 0.
            self.ones = self._keep(ctx.buffer(np.ones(max(counts + [1]), np.float32)
                                              .tobytes()))
        except Exception:
            self.release()
            raise
        # id(visibility array) -> (weak reference, GL buffer, byte offset per material)
        self._vis_gpu: dict[int, tuple[Any, Any, list[int]]] = {}
        self._normal_bufs: list | None = None  # per material, made when a kernel reads them

    def gpu_bytes(self) -> dict[str, int]:
        """Bytes held in GL buffers, by use (estimated from the array sizes)."""
        n = max(self.n, 1)
        out = {"channels": sum(max(np.asarray(m.channels).size, 1) * 4
                               for m in self.bake.materials),
               "colors": 3 * n * 12,  # shading output, base, gather input
               "gather": self.gatherer.gpu_bytes if self.gatherer is not None else 0,
               "visibility": sum(e[1].size for e in self._vis_gpu.values()
                                 if e[1] is not None),
               "shadow_bvh": self._tracer.desc.gpu_bytes if self._tracer is not None else 0}
        if self._tracer is not None:
            out["shadow_points"] = 2 * n * 12
        out["total"] = sum(out.values())
        return out

    def release(self) -> None:
        """Release every GL object (and the context when this backend made it)."""
        for entry in getattr(self, "_vis_gpu", {}).values():
            entry[1].release()
        self._vis_gpu = {}
        if getattr(self, "gatherer", None) is not None:
            self.gatherer.release()
            self.gatherer = None
        super().release()

    def _counts(self, level: int | None) -> list[int]:
        return [mb.count if level is None or level >= LEVELS - 1 else mb.prefix[level]
                for mb in self.bake.materials]

    def _resident_visibility(self, v: np.ndarray, samples: int, level: int | None = None
                             ) -> tuple[Any, list[int]]:
        """The GL copy of visibility ``v`` (``(n, samples)`` or ``(n,)``), made once,
        and per material the buffer row of its first sample.

        A row per shading sample (the kernel's ``u_vis_row_size`` layout), so the
        array is uploaded as it is, without a transpose: all of it, or, for an array
        traced for a coarse ``level`` only, each material's prefix of that level (a
        moved light's 4x4 level uploads a sixteenth of the rows).  Kept while ``v`` is
        alive; visibility arrays are never changed in place (a moved light gets a new
        one).
        """
        for key in [k for k, e in self._vis_gpu.items() if e[0]() is None]:
            self._vis_gpu.pop(key)[1].release()  # its array is gone
        key = (id(v), level)
        entry = self._vis_gpu.get(key)
        if entry is not None and entry[0]() is v:
            return entry[1], entry[2]
        v32 = np.asarray(v, np.float32)
        if v32.ndim == 1:  # one value for every light sample
            v32 = np.repeat(v32[:, None], samples, axis=1)
        if level is None:
            data = np.ascontiguousarray(v32)
            first = [mb.start for mb in self.bake.materials]
        else:
            rows = self._counts(level)
            first = [int(x) for x in np.cumsum([0] + rows[:-1])]
            data = np.concatenate([v32[mb.start:mb.start + r]
                                   for mb, r in zip(self.bake.materials, rows)])
        buf = self.ctx.buffer(data if data.size else np.zeros(1, np.float32))
        self._vis_gpu[key] = (weakref.ref(v), buf, first)
        return buf, first

    def shade(self, level: int, lights: Sequence[nb.LightInstance],
              vis: Sequence[np.ndarray | None], params: dict, emission: bool,
              materials: set[int] | None = None, coarse_vis: bool = False,
              first_rows: dict[int, int] | None = None) -> np.ndarray:
        """Colours ``(n, 3)`` of ``lights`` (plus emission) over the level's samples of
        ``materials`` (indices; None: every material).

        ``coarse_vis``: the visibility was traced for this level's prefix only (only
        those rows are uploaded).  ``first_rows``: per material, the rows below it are
        not shaded (the caller has them).  Samples outside the level's prefix of each
        shaded material, and below its first row, are 0.
        """
        lights = list(lights)
        programs = tuple(dict.fromkeys(li.program for li in lights))
        out = np.zeros((self.n, 3), np.float32)
        single = len(lights) == 1 and len(vis) >= 1
        resident = None
        if single and vis[0] is not None and isinstance(vis[0], np.ndarray):
            resident = self._resident_visibility(vis[0], lights[0].samples,
                                                 level if coarse_vis else None)
        temps: list = []
        done: list[tuple[int, int]] = []
        try:
            lbuf = None
            for k, mb in enumerate(self.bake.materials):
                count = mb.prefix[level] if level < LEVELS - 1 else mb.count
                first = min(first_rows.get(k, 0), count) if first_rows else 0
                if count == first or (materials is not None and k not in materials):
                    continue
                prog, kern = self._kernel(k, programs)
                self._set_params(prog, kern, params)
                if lbuf is None:  # the same light records for every material's kernel
                    lbuf = self.ctx.buffer(kern.pack_lights(lights).tobytes())
                    temps.append(lbuf)
                self.channels[k].bind_to_storage_buffer(0)
                lbuf.bind_to_storage_buffer(1)
                self.out.bind_to_storage_buffer(2)
                vis_row = (0, 0)
                if not lights or (single and vis[0] is None):
                    self.ones.bind_to_storage_buffer(3)
                    stride = 0
                elif resident is not None:
                    buf, first_vis = resident
                    buf.bind_to_storage_buffer(3)
                    vis_row = (lights[0].samples, first_vis[k])
                    stride = 0
                else:
                    rows = glsl_kernel.visibility_rows(
                               lights, [None if v is None else v[mb.start:mb.start + count]
                                        for v in vis], count)
                    sbuf = self.ctx.buffer(rows.tobytes())
                    temps.append(sbuf)
                    sbuf.bind_to_storage_buffer(3)
                    stride = count
                self.base.bind_to_storage_buffer(4)
                if kern.normals:
                    if self._normal_bufs is None:
                        self._normal_bufs = [self._keep(self.ctx.buffer(
                            self._light_normals(slice(m.start, m.start + m.count)).tobytes()
                            or b"\0" * 12)) for m in self.bake.materials]
                    self._normal_bufs[k].bind_to_storage_buffer(6)
                self._dispatch(prog, kern, count, mb.start, len(lights), stride, emission,
                               first_row=first, vis_row=vis_row)
                done.append((mb.start + first, count - first))
            for a, count in done:  # the first read waits for every dispatch
                self.out.read_into(out, size=count * 12, offset=a * 12, write_offset=a * 12)
        finally:
            for b in temps:
                b.release()
        return out

    def gather(self, colors: np.ndarray, level: int, background, transparent: bool
               ) -> np.ndarray:
        """The image of ``level`` from per-sample colours.

        Only the colours the level references (each material's prefix) are uploaded.
        """
        colors = np.ascontiguousarray(colors, dtype=np.float32)
        if level >= LEVELS - 1:
            self.colors.write(colors)
        else:
            for mb in self.bake.materials:
                count = mb.prefix[level]
                if count:
                    self.colors.write(colors[mb.start:mb.start + count], offset=mb.start * 12)
        self.gatherer.run(self.colors, background, level, transparent)
        return self.gatherer.read()
