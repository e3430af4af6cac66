"""Fixtures for the bpy layer."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def gl_ctx_blender():
    """An EGL context for tests that need GL next to bpy (released at the end)."""
    from lightspeed.compiler.bake.raster import create_context

    try:
        ctx = create_context()
    except Exception as exc:  # CI has EGL/llvmpipe: never skip
        pytest.fail(str(exc))
    yield ctx
    ctx.release()
