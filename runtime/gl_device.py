"""What the OpenGL device is, and where shadow rays are traced because of it.

The GL runtime shades and gathers on its OpenGL device; its shadow rays go either to
the GLSL BVH tracer on that device (``runtime.shadow_rays``) or to the CPU tracer behind
``compiler.bake.shade.light_visibility`` (Embree when ``embreex`` is importable, the
numpy BVH otherwise), whose visibility is then uploaded.  On a hardware GPU the GLSL
tracer wins; on a software renderer (Mesa llvmpipe, softpipe, SwiftShader...) the "GPU"
is the same CPU cores running shader code, and Embree is about ten times faster
(``shared/STACK.md``).  :func:`resolve_shadow_device` makes that choice once per
backend, with a sentence saying why, for ``Session.backend_note``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

#: The shadow devices a session may be asked for.
SHADOW_DEVICES = ("auto", "cpu", "gpu")

#: Lower-case fragments of ``GL_RENDERER`` strings of renderers that run on the CPU:
#: Mesa's llvmpipe, softpipe and swrast (classic "Software Rasterizer"), lavapipe under
#: zink, Google's SwiftShader, Apple's and Microsoft's software renderers.
SOFTWARE_RENDERERS = ("llvmpipe", "softpipe", "software rasterizer", "swrast", "lavapipe",
                      "swiftshader", "apple software renderer",
                      "microsoft basic render driver", "gdi generic")

#: What the GPU tracer is called in notes.
GPU_TRACER_NAME = "GLSL BVH tracer"
#: What the CPU tracer is called when the compiler cannot say (an older compiler).
FALLBACK_CPU_TRACER_NAME = "numpy BVH"


def gl_renderer(ctx: Any) -> str:
    """The ``GL_RENDERER`` string of a moderngl context, or of its ``info`` mapping
    (``""`` when it names none)."""
    info = ctx if isinstance(ctx, Mapping) else getattr(ctx, "info", None) or {}
    return str(info.get("GL_RENDERER", "") or "")


def is_software_renderer(ctx: Any) -> bool:
    """Whether the OpenGL device of ``ctx`` (a context or its ``info`` mapping) renders
    on the CPU (:data:`SOFTWARE_RENDERERS`).  An unnamed renderer counts as hardware."""
    name = gl_renderer(ctx).lower()
    return any(frag in name for frag in SOFTWARE_RENDERERS)


def cpu_tracer_name() -> str:
    """The CPU shadow tracer ``shade.light_visibility`` uses, in words (e.g.
    "Embree 4 (2 threads)" or "numpy BVH")."""
    from lightspeed.compiler.bake import shade

    fn = getattr(shade, "cpu_tracer_name", None)
    return str(fn()) if callable(fn) else FALLBACK_CPU_TRACER_NAME


def cpu_tracer_is_fast(name: str) -> bool:
    """Whether the CPU tracer called ``name`` beats the GLSL tracer on a software
    renderer: Embree does (about 10x); the numpy BVH does not."""
    return "embree" in name.lower()


@dataclass(frozen=True)
class ShadowDevice:
    """Where a backend traces shadow rays: ``device`` is "cpu" or "gpu"; ``note`` the
    sentence that says so and why (for ``Session.backend_note``)."""

    device: str
    note: str


def resolve_shadow_device(choice: str, ctx: Any, cpu_tracer: str | None = None
                          ) -> ShadowDevice:
    """The shadow device for ``choice`` ("auto", "cpu" or "gpu") on the GL device of
    ``ctx`` (a context or its ``info`` mapping).

    "auto" is the CPU when the GL device is a software renderer and the CPU tracer is
    Embree (:func:`cpu_tracer_is_fast`), else the GPU: without Embree the GLSL tracer is
    the faster one even on llvmpipe.  ``cpu_tracer``: the CPU tracer's name (default
    :func:`cpu_tracer_name`).
    """
    if choice not in SHADOW_DEVICES:
        raise ValueError(f"shadow_device must be one of {', '.join(SHADOW_DEVICES)}, "
                         f"not {choice!r}")
    tracer = cpu_tracer_name() if cpu_tracer is None else cpu_tracer
    renderer = gl_renderer(ctx) or "an unnamed GL device"
    on_cpu = f"shadow rays on the CPU ({tracer})"
    on_gpu = f"shadow rays on the GPU ({GPU_TRACER_NAME} on {renderer})"
    if choice == "cpu":
        return ShadowDevice("cpu", f"{on_cpu}: shadow_device='cpu' asked for")
    if choice == "gpu":
        return ShadowDevice("gpu", f"{on_gpu}: shadow_device='gpu' asked for")
    if not is_software_renderer(ctx):
        return ShadowDevice("gpu", f"{on_gpu}: a hardware GL device")
    if cpu_tracer_is_fast(tracer):
        return ShadowDevice("cpu", f"{on_cpu}: the GL device is {renderer}, a software "
                                   f"renderer")
    return ShadowDevice("gpu", f"{on_gpu}: a software renderer, but the CPU tracer is the "
                               f"{tracer}, slower still (install embreex for Embree)")
