"""Shared test configuration.

Layers: ``tests/unit`` needs neither GL nor bpy, ``tests/gl`` shares one EGL context
(``tests/gl/conftest.py``), ``tests/blender`` needs the bpy module.  In CI (``CI`` set)
a skipped test is reported as a failure: CI has bpy, EGL/llvmpipe, OpenImageIO and
usd-core, so a skip there would hide a missing part.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
if str(REPO_ROOT) not in sys.path:
    # blender_scenes/ is a folder of scripts, not an installed package.
    sys.path.insert(0, str(REPO_ROOT))

IN_CI = os.environ.get("CI", "").lower() in ("1", "true", "yes")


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
