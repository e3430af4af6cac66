"""Shadow-ray tracers for the reference: the protocol, and the CPU tracer.

A tracer is bound to one bake's shadow geometry when it is made (a
:class:`~lightspeed.compiler.bake.shade.ShadowContext`: the BVH, the per-object lookups
for shadow linking and the transparent triangles) and answers one question per light:
the visibility ``(n, samples)`` of every light sample at every shading point.  The rays
are fixed by :func:`lightspeed.compiler.bake.shade.trace_light` (origins lifted by
``shade.ray_offset``, ``tmax = distance (1 - 1e-4)``, the runtime's light samples);
every tracer must trace those rays, so the reference does not depend on which one ran.

A tracer says what it can do with :meth:`ShadowTracer.supports`; the reference traces
the lights a tracer does not support with the :class:`CpuTracer` over the same
shadow geometry (it evaluates every light, transparent and coloured shadows included,
through ``shade.trace_light``: Embree when ``embreex`` is installed, else the numpy BVH,
the definition).  Tracers outside the compiler (the GPU one in the
relighting library) implement the same protocol; the caller makes one and
passes it in, so the compiler never imports them.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from ..backends.numpy_backend import LightInstance
from ..bake import shade
from ..bake.baker import BakeResult
from ..scene import Light


@runtime_checkable
class ShadowTracer(Protocol):
    """What the reference needs of a shadow-ray tracer.

    ``name``: how it is reported (``"embree"``, ``"numpy"``, ``"gpu"``); ``shadows``: the
    shadow geometry it was made for (the CPU fallback traces the same one).
    """

    name: str
    shadows: shade.ShadowContext

    def supports(self, light: Light) -> bool:
        """Whether this tracer can trace ``light``'s shadows exactly (else: numpy)."""
        ...

    def visibility(self, P: np.ndarray, Ng: np.ndarray, instance: LightInstance,
                   light: Light, blockers: np.ndarray | None,
                   receivers: np.ndarray | None, index: np.ndarray | None = None,
                   first_sample: int = 0) -> np.ndarray:
        """Visibility ``(n, instance.samples - first_sample)`` float32 of one
        shadow-casting light's samples ``first_sample ..`` (the rest of a prefix).

        ``P``/``Ng``: ``(n, 3)`` float32 shading points (terminator-lifted) and their
        geometric normals; ``index``: their shading-sample indices, whose rotated light
        samples they use (None: ``0 .. n - 1``, every point in bake order: sample ``j``
        of point ``i`` uses the light sample of shading sample ``i``); ``instance``: the
        light's program, parameters
        and sample count; ``light``: its snapshot light; ``blockers``: bool per object
        id, which objects may block it (None: every caster); ``receivers``: bool per
        point, which points it reaches (None: all; 0 visibility elsewhere).
        """
        ...

    def release(self) -> None:
        """Free what the tracer holds (GPU buffers, ray-tracing scenes)."""
        ...


class CpuTracer:
    """The CPU tracer (``shade.trace_light``: Embree, else the numpy BVH, as the shadow
    context chose): every light, transparent and coloured shadows included."""

    def __init__(self, shadows: shade.ShadowContext) -> None:
        self.shadows = shadows

    @property
    def name(self) -> str:
        """``embree`` or ``numpy``: which CPU tracer traces."""
        return self.shadows.cpu_tracer

    @classmethod
    def for_bake(cls, result: BakeResult) -> "CpuTracer":
        """A tracer over ``result``'s shadow geometry (its transparent materials let
        light through)."""
        return cls(shadow_geometry(result))

    def supports(self, light: Light) -> bool:
        """Every light."""
        return True

    def visibility(self, P: np.ndarray, Ng: np.ndarray, instance: LightInstance,
                   light: Light, blockers: np.ndarray | None,
                   receivers: np.ndarray | None, index: np.ndarray | None = None,
                   first_sample: int = 0) -> np.ndarray:
        """See :meth:`ShadowTracer.visibility`."""
        vis = shade.trace_light(self.shadows, instance, np.asarray(P, np.float64),
                                np.asarray(Ng, np.float64), blockers, index, first_sample)
        if receivers is not None:
            vis[~np.asarray(receivers, bool)] = 0.0
        return vis

    def release(self) -> None:
        """Drop the CPU tracer's scenes and threads (the geometry stays)."""
        self.shadows.release()


def shadow_geometry(result: BakeResult) -> shade.ShadowContext:
    """The shadow geometry every tracer of ``result`` is made from: all its triangles
    (built even when no light casts shadows, since the world does), transparency from
    its materials."""
    ctx = shade.shadow_context(result.scene, result, world=True)
    assert ctx is not None  # world=True always builds
    return ctx
