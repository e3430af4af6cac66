"""The GL backend of a session: dynamic programs and the gather as compute shaders.

Per material, the cached channels live in one SSBO for the session; a kernel per
material and set of light types (``compiler.backends.glsl.build_kernel``: the surface
code and the light code generated separately and combined here) shades the samples a
level needs, writing into one colour buffer at the material's offset.  The gather
(``runtime.gather.GpuGather``) then walks the indirect framebuffer.  Shadows come from
the GPU ray tracer when it is available (``runtime.shadow_rays``), else from the numpy
tracer.  Every GL object is released by :meth:`GLBackend.release`.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from lightspeed.compiler.backends import glsl
from lightspeed.compiler.backends import numpy_backend as nb
from lightspeed.compiler.bake import shade as bshade
from lightspeed.compiler.bake.ifb import LEVELS

from .gather import GpuGather


class GLBackend:
    """GPU shading and gather for one bake (see the module docstring)."""

    def __init__(self, bake: Any, ctx: Any = None) -> None:
        self.bake = bake
        self.own_ctx = ctx is None
        if ctx is None:
            from lightspeed.compiler.bake.raster import create_context

            ctx = create_context()
        self.ctx = ctx
        self.n = len(bake.sample_triangle)
        self._res: list = []
        self._kernels: dict[tuple, Any] = {}
        self._modules = {k: glsl.generate_glsl(m.dynamic, m.layout, f"m{k}")
                         for k, m in enumerate(bake.materials)}
        try:
            self.channels = [self._keep(ctx.buffer(np.ascontiguousarray(
                m.channels, dtype=np.float32).tobytes() or b"\0" * 4))
                for m in bake.materials]
            self.out = self._keep(ctx.buffer(reserve=max(self.n, 1) * 12))
            self.base = self._keep(ctx.buffer(reserve=max(self.n, 1) * 12))
            self.gatherer = GpuGather(ctx, bake.ifb)
            self.colors = self._keep(ctx.buffer(reserve=max(self.n, 1) * 12))
        except Exception:
            self.release()
            raise
        self._tracer = None

    def _keep(self, obj):
        self._res.append(obj)
        return obj

    def release(self) -> None:
        """Release every GL object (and the context when this backend made it)."""
        for prog in self._kernels.values():
            prog.release()
        self._kernels.clear()
        if getattr(self, "gatherer", None) is not None:
            self.gatherer.release()
            self.gatherer = None
        if self._tracer is not None:
            self._tracer.release()
            self._tracer = None
        for obj in reversed(self._res):
            obj.release()
        self._res.clear()
        if self.own_ctx and self.ctx is not None:
            self.ctx.release()
            self.ctx = None

    # ------------------------------------------------------------------ kernels

    def _kernel(self, k: int, programs: tuple) -> tuple[Any, glsl.GlslKernel]:
        key = (k, programs)
        if key not in self._kernels:
            mods = [glsl.generate_light_glsl(p) for p in programs]
            kern = glsl.build_kernel(self._modules[k], mods, shadows=True)
            self._kernels[key] = self.ctx.compute_shader(kern.source)
            self._kernels[key]._ls_kernel = kern  # description kept with its program
        prog = self._kernels[key]
        return prog, prog._ls_kernel

    @staticmethod
    def _set(prog, name: str, value: Any) -> None:
        if name in prog:
            prog[name].value = value

    def shade(self, level: int, lights: Sequence[nb.LightInstance],
              vis: Sequence[np.ndarray | None], params: dict, emission: bool) -> np.ndarray:
        """Colours ``(n, 3)`` of ``lights`` (plus emission) over the level's samples."""
        programs = tuple(dict.fromkeys(li.program for li in lights))
        out = np.zeros((self.n, 3), np.float32)
        for k, mb in enumerate(self.bake.materials):
            count = mb.prefix[level] if level < LEVELS - 1 else mb.count
            if count == 0:
                continue
            prog, kern = self._kernel(k, programs)
            for u in kern.surface.uniforms:
                v = params.get(u.param, u.default)
                self._set(prog, u.glsl, tuple(float(x) for x in v)
                          if isinstance(v, (tuple, list)) else v)
            rows = glsl.visibility_rows(
                lights, [None if v is None else v[mb.start:mb.start + count] for v in vis],
                count)
            lbuf = self.ctx.buffer(kern.pack_lights(list(lights)).tobytes())
            sbuf = self.ctx.buffer(rows.tobytes())
            try:
                self.channels[k].bind_to_storage_buffer(0)
                lbuf.bind_to_storage_buffer(1)
                self.out.bind_to_storage_buffer(2)
                sbuf.bind_to_storage_buffer(3)
                self.base.bind_to_storage_buffer(4)
                self._set(prog, "u_n", count)
                self._set(prog, "u_out_offset", mb.start)
                self._set(prog, "u_light_first", 0)
                self._set(prog, "u_light_count", len(lights))
                self._set(prog, "u_vis_first", 0)
                self._set(prog, "u_vis_stride", count)
                self._set(prog, "u_emission", 1 if emission else 0)
                self._set(prog, "u_use_base", 0)
                self._set(prog, "u_scale", 1.0)
                prog.run(group_x=(count + kern.local_size - 1) // kern.local_size)
            finally:
                lbuf.release()
                sbuf.release()
            a = mb.start
            out[a:a + count] = np.frombuffer(self.out.read(size=count * 12, offset=a * 12),
                                             np.float32).reshape(count, 3)
        return out

    def gather(self, colors: np.ndarray, level: int, background, transparent: bool
               ) -> np.ndarray:
        """The image of ``level`` from per-sample colours."""
        self.colors.write(np.ascontiguousarray(colors, dtype=np.float32).tobytes())
        self.gatherer.run(self.colors, background, level, transparent)
        return self.gatherer.read()

    # ------------------------------------------------------------------ shadows

    def visibility(self, st: Any, points: dict, shadow_ctx: Any, receive) -> np.ndarray | None:
        """Visibility ``(n, samples)`` of one light at every shading sample.

        Traced on the GPU (``shadow_rays.GpuShadowTracer``, equal to the numpy tracer)
        unless some material casts transparent shadows, which only the numpy tracer
        evaluates so far.
        """
        if shadow_ctx is None or not st.light.cast_shadow or shadow_ctx.transparent is not None:
            return bshade.light_visibility(shadow_ctx, self.bake.scene, st.light, st.instance,
                                           points["P"].astype(np.float64),
                                           points["Ng"].astype(np.float64), receive)
        from .shadow_rays import GpuShadowTracer

        if self._tracer is None:
            self._tracer = GpuShadowTracer(self.ctx, shadow_ctx.bvh)
            self._points = (np.ascontiguousarray(points["P"], np.float32),
                            np.ascontiguousarray(points["Ng"], np.float32))
        module = glsl.generate_light_glsl(st.instance.program)
        record = module.pack(st.instance.params)
        mask = bshade.blocker_mask(shadow_ctx, self.bake.scene, st.light)
        res = self._tracer.light_visibility(module, record, st.instance.samples,
                                            self._points[0], self._points[1],
                                            blocker_mask=mask, receiver_mask=receive)
        try:
            return np.ascontiguousarray(res.read().T)
        finally:
            res.release()
