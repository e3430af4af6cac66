"""Shared test configuration: one GL context, the backend fixture, layers by marker.

The folders mirror the packages (``compiler/``, ``runtime/``, ``addon/``, ``cli/``), plus
``fidelity/`` (comparisons with Cycles) and ``stress/``; ``support/`` holds the helpers
they share, imported as ``tests.support``.  What a test needs is marked from what it
uses, not from where it lives: a test that takes ``gl_ctx`` (directly, or through the
``backend`` fixture's ``gl`` value) is marked ``gl``; a test in a module that imports
bpy is marked ``blender``.  ``-m "not gl and not blender"`` is the fast layer.

In CI (``CI`` set) a skipped test is reported as a failure: CI has bpy, EGL/llvmpipe,
OpenImageIO and usd-core, so a skip there would hide a missing part.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
IN_CI = os.environ.get("CI", "").lower() in ("1", "true", "yes")
#: The relighting backends every backend-parametrised test runs on.
BACKENDS = ("numpy", "gl")


@pytest.fixture(scope="session")
def gl_ctx():
    """The one standalone OpenGL 4.3 context (EGL; llvmpipe in CI), released at the end."""
    from lightspeed.compiler.gl_context import create_context

    try:
        ctx = create_context()
    except Exception as exc:  # no skip: CI has EGL and llvmpipe
        pytest.fail(f"cannot create an OpenGL 4.3 context through EGL: {exc}")
    yield ctx
    ctx.release()


@pytest.fixture(params=BACKENDS)
def backend(request) -> str:
    """Each relighting backend by name; the ``gl`` case makes the shared context first."""
    if request.param == "gl":
        request.getfixturevalue("gl_ctx")
    return request.param


def _uses_gl(item: pytest.Item) -> bool:
    if "gl_ctx" in getattr(item, "fixturenames", ()):  # asked for, directly or by a fixture
        return True
    callspec = getattr(item, "callspec", None)
    return callspec is not None and callspec.params.get("backend") == "gl"


def pytest_collection_modifyitems(config, items):  # noqa: D103 - pytest hook
    for item in items:
        if _uses_gl(item):
            item.add_marker(pytest.mark.gl)
        module = getattr(item, "module", None)
        if module is not None and "bpy" in vars(module):
            item.add_marker(pytest.mark.blender)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):  # noqa: D103 - pytest hook
    outcome = yield
    report = outcome.get_result()
    if IN_CI and report.skipped and not hasattr(report, "wasxfail"):
        report.outcome = "failed"
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else report.longrepr
        report.longrepr = f"skipped in CI, where every component must be present: {reason}"


@pytest.fixture
def repo_root() -> Path:
    """The repository root."""
    return REPO_ROOT


@pytest.fixture(scope="session")
def bundled_scenes(tmp_path_factory: pytest.TempPathFactory):
    """Every ``blender_scenes`` scene saved and exported once per session, on first use
    (``tests.support.scenes``): several files bake each scene, each at its own settings."""
    from tests.support.scenes import BundledScenes

    return BundledScenes(tmp_path_factory.mktemp("bundled_scenes"))




@pytest.fixture
def backend_ctx(request, backend: str):
    """The GL context for the ``gl`` case of ``backend``, None for ``numpy``."""
    return request.getfixturevalue("gl_ctx") if backend == "gl" else None
