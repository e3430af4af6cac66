"""The stress suite: one EGL context for the session, and one random seed per run.

The context fixture is ``tests/gl/conftest.py``'s own (loaded from there, not copied).
Every random choice in the suite (hypothesis and the long edit sessions) comes from
``STRESS_SEED``: random for each run unless ``LIGHTSPEED_STRESS_SEED`` is set, printed
in the header and on every failure, so a failing run can be repeated exactly.
"""

from __future__ import annotations

import importlib.util
import os
import random
import sys
from pathlib import Path

import pytest

_HERE = Path(__file__).resolve().parent
_GL = _HERE.parent / "gl"
if str(_GL) not in sys.path:
    sys.path.insert(0, str(_GL))  # tests/gl/synthetic.py: the synthetic scene parts

_spec = importlib.util.spec_from_file_location("_lightspeed_gl_conftest", _GL / "conftest.py")
_gl_conftest = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_gl_conftest)
gl_ctx = _gl_conftest.gl_ctx

STRESS_SEED = int(os.environ.get("LIGHTSPEED_STRESS_SEED") or random.SystemRandom()
                  .randrange(2 ** 32))
os.environ["LIGHTSPEED_STRESS_SEED"] = str(STRESS_SEED)  # the test modules read it back


def pytest_report_header(config):  # noqa: D103 - pytest hook
    return f"stress seed: {STRESS_SEED} (repeat with LIGHTSPEED_STRESS_SEED={STRESS_SEED})"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):  # noqa: D103 - pytest hook
    outcome = yield
    report = outcome.get_result()
    if report.failed:
        report.sections.append(("stress seed", f"LIGHTSPEED_STRESS_SEED={STRESS_SEED} "
                                               f"repeats this run's random choices"))
