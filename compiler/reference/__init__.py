"""The one in-house reference renderer and the shadow-ray tracers it takes.

``render_reference(result, lights, tracer)`` (:mod:`.render`) is the image every preview
is checked against; the CLI (``lightspeed reference``), the demo, the bench and the
tests all call it.  A tracer (:class:`ShadowTracer`, :mod:`.tracers`) is made by the
caller for the bake's shadow geometry: :class:`CpuTracer` here, a GPU tracer in the
relighting library; lights a tracer does not support fall back to numpy.
"""

from .render import (LIGHT_SAMPLES, WORLD_SAMPLES, reference_colors, reference_visibility,
                     render_reference)
from .tracers import CpuTracer, ShadowTracer, shadow_geometry

__all__ = ["LIGHT_SAMPLES", "WORLD_SAMPLES", "CpuTracer", "ShadowTracer",
           "reference_colors", "reference_visibility", "render_reference",
           "shadow_geometry"]
