"""The OpenGL context factory: one standalone context through EGL.

The compiler's baker rasterises with GL (``bake.raster``) and the runtime shades,
gathers and traces shadows with GL compute shaders; both get their context here (the
runtime may import the compiler, never the other way, so this lives in the compiler).
Mesa's llvmpipe serves machines without a GPU.
"""

from __future__ import annotations

from typing import Any

#: The OpenGL version every GL path needs (compute shaders, std430 storage buffers).
REQUIRED_VERSION = 430


class GLError(RuntimeError):
    """A GL context or resource could not be made, or would pass the device's limits;
    the message says which."""


def create_context(require: int = REQUIRED_VERSION) -> Any:
    """A standalone moderngl context of at least OpenGL ``require`` (430: 4.3) through
    EGL; :class:`GLError` saying why when none can be made."""
    import moderngl

    try:
        return moderngl.create_context(standalone=True, backend="egl", require=require)
    except Exception as exc:  # moderngl raises plain Exception subclasses
        raise GLError(f"cannot create an OpenGL {require // 100}.{require % 100 // 10} "
                      f"context through EGL: {exc}") from exc
