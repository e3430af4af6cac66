"""One OpenGL 4.3 context (EGL; llvmpipe in CI) shared by every GL test."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def gl_ctx():
    """A standalone moderngl EGL context, released explicitly after the session."""
    import moderngl

    try:
        ctx = moderngl.create_context(standalone=True, backend="egl", require=430)
    except Exception as exc:  # no skip: CI has EGL and llvmpipe
        pytest.fail(f"cannot create an OpenGL 4.3 context through EGL: {exc}")
    yield ctx
    ctx.release()
