"""The OpenGL context factory: one standalone context (EGL on Linux, the platform's own
elsewhere: glcontext ships only ``wgl`` on Windows and ``darwin`` on macOS).

The compiler's baker rasterises with GL (``bake.raster``) and the runtime shades,
gathers and traces shadows with GL compute shaders; both get their context here (the
runtime may import the compiler, never the other way, so this lives in the compiler).
Mesa's llvmpipe serves machines without a GPU.
"""

from __future__ import annotations

import sys
from typing import Any

#: The OpenGL version the runtime's GL paths need (compute shaders, std430 storage
#: buffers).
REQUIRED_VERSION = 430

#: The OpenGL version the baker's rasteriser needs: vertex and fragment shaders, integer
#: targets and ``gl_PrimitiveID`` only, so it runs where the runtime cannot (macOS stops
#: at 4.1, where relighting falls back to the numpy backend).
RASTER_VERSION = 410


def glsl_version(require: int) -> str:
    """The ``#version`` line of shaders written for OpenGL ``require`` (410, 430)."""
    return f"#version {require} core"


class GLError(RuntimeError):
    """A GL context or resource could not be made, or would pass the device's limits;
    the message says which."""


def context_backend(platform: str = sys.platform) -> str | None:
    """The glcontext backend for ``platform``: ``egl`` on Linux (headless, Mesa's
    llvmpipe without a display), None elsewhere (moderngl's default: WGL, CGL)."""
    return "egl" if platform.startswith("linux") else None


def create_context(require: int = REQUIRED_VERSION) -> Any:
    """A standalone moderngl context of at least OpenGL ``require`` (430: 4.3, the
    runtime; :data:`RASTER_VERSION` for the baker), through EGL on Linux
    (:func:`context_backend`); :class:`GLError` saying why when none can be made (macOS
    stops at OpenGL 4.1)."""
    import moderngl

    backend = context_backend()
    kwargs = {"backend": backend} if backend else {}
    try:
        return moderngl.create_context(standalone=True, require=require, **kwargs)
    except Exception as exc:  # moderngl raises plain Exception subclasses
        via = f" through {backend.upper()}" if backend else ""
        raise GLError(f"cannot create an OpenGL {require // 100}.{require % 100 // 10} "
                      f"context{via}: {exc}") from exc
