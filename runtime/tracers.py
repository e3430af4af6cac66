"""Shadow-ray tracers of the runtime behind the reference's tracer protocol.

:class:`GpuTracer` is :class:`lightspeed.compiler.reference.ShadowTracer` over
:class:`~lightspeed.runtime.shadow_rays.GpuShadowTracer`: the same rays as the numpy
tracer, the same float32 arithmetic, bit-equal results (``tests/runtime/
test_shadow_rays.py``), about ten times faster on llvmpipe.  It does not evaluate
transparent shadows: for a bake with transparent materials it supports no light, and
the reference traces them with the numpy tracer instead, as the runtime does
(``runtime/gl_backend.py``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lightspeed.compiler.backends import glsl
from lightspeed.compiler.backends.numpy_backend import LightInstance
from lightspeed.compiler.bake.baker import BakeResult
from lightspeed.compiler.bake.shade import ShadowContext
from lightspeed.compiler.reference import shadow_geometry
from lightspeed.compiler.scene import Light

from .gl_device import resolve_shadow_device
from .shadow_rays import GpuShadowTracer, ShadowRayError


class GpuTracer:
    """The GLSL BVH tracer on a moderngl context (OpenGL 4.3).

    Made for one bake's shadow geometry; the shading points are uploaded once and kept
    while the same arrays are passed.  Call :meth:`release` (or use ``with``) when done.
    """

    name = "gpu"

    def __init__(self, ctx: Any, shadows: ShadowContext) -> None:
        self.ctx = ctx
        self.shadows = shadows
        self._tracer = GpuShadowTracer(ctx, shadows.bvh)
        self._points: tuple[np.ndarray, np.ndarray, Any, Any] | None = None

    @classmethod
    def for_bake(cls, ctx: Any, result: BakeResult) -> "GpuTracer":
        """A tracer over ``result``'s shadow geometry (``reference.shadow_geometry``)."""
        return cls(ctx, shadow_geometry(result))

    def supports(self, light: Light) -> bool:
        """Every light of an opaque bake; none when some material casts transparent
        shadows (only the numpy tracer evaluates them)."""
        return self.shadows.transparent is None

    def visibility(self, P: np.ndarray, Ng: np.ndarray, instance: LightInstance,
                   light: Light, blockers: np.ndarray | None,
                   receivers: np.ndarray | None, index: np.ndarray | None = None,
                   first_sample: int = 0) -> np.ndarray:
        """See :meth:`lightspeed.compiler.reference.ShadowTracer.visibility`."""
        module = glsl.generate_light_glsl(instance.program)  # cheap; programs cached by source
        count = instance.samples - first_sample
        if index is None:  # every point: the resident arrays
            pbuf, nbuf = self._resident(P, Ng)
            res = self._tracer.light_visibility(module, module.pack(instance.params),
                                                count, pbuf, nbuf, n=len(P),
                                                blocker_mask=blockers,
                                                receiver_mask=receivers,
                                                first_sample=first_sample)
        else:  # a subset (adaptive sampling's second pass): uploaded for this call
            res = self._tracer.light_visibility(
                module, module.pack(instance.params), count,
                np.ascontiguousarray(P, np.float32), np.ascontiguousarray(Ng, np.float32),
                blocker_mask=blockers, receiver_mask=receivers, index=np.asarray(index),
                first_sample=first_sample)
        try:
            return np.ascontiguousarray(res.read().T)  # the tracer's is sample-major
        finally:
            res.release()

    def _resident(self, P: np.ndarray, Ng: np.ndarray) -> tuple[Any, Any]:
        # Every light of one reference traces from the same points: upload them once.
        if self._points is not None and self._points[0] is P and self._points[1] is Ng:
            return self._points[2], self._points[3]
        self._free_points()
        bufs = [self.ctx.buffer(np.ascontiguousarray(a, np.float32).tobytes() or b"\0" * 4)
                for a in (P, Ng)]
        self._points = (P, Ng, bufs[0], bufs[1])
        return bufs[0], bufs[1]

    def _free_points(self) -> None:
        if self._points is not None:
            self._points[2].release()
            self._points[3].release()
            self._points = None

    def release(self) -> None:
        """Free the GL objects."""
        self._free_points()
        self._tracer.release()

    def __enter__(self) -> "GpuTracer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def tracer_for(ctx: Any, result: BakeResult, choice: str = "auto") -> tuple[Any, list[str]]:
    """The reference's tracer that a session on ``ctx`` would trace with
    (``gl_device.resolve_shadow_device``: the GLSL tracer on a hardware GPU, the CPU
    tracer, Embree, on a software renderer; ``choice``: "auto", "cpu" or "gpu"), with
    notes saying why.  ``ctx`` None: the CPU tracer.  With "auto", a scene the GPU tracer
    cannot trace (a BVH deeper than its stack) goes to the CPU tracer; with "gpu" that
    raises :class:`ShadowRayError`.  The caller releases the tracer."""
    from lightspeed.compiler.reference import CpuTracer

    notes: list[str] = []
    device = "cpu"
    if ctx is not None and choice != "cpu":
        chosen = resolve_shadow_device(choice, ctx)
        device = chosen.device
        notes.append(chosen.note)
    if device == "gpu":
        try:
            return GpuTracer.for_bake(ctx, result), notes
        except ShadowRayError as exc:
            if choice == "gpu":
                raise
            notes.append(f"GPU tracer unavailable ({exc})")
    return CpuTracer.for_bake(result), notes
