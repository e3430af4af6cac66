"""The stress suite: one EGL context for the session, and one random seed per run.

The context fixture is the one of ``tests/conftest.py``.
Every random choice in the suite (hypothesis and the long edit sessions) comes from
``STRESS_SEED``: random for each run unless ``LIGHTSPEED_STRESS_SEED`` is set, printed
in the header and on every failure, so a failing run can be repeated exactly.
"""

from __future__ import annotations

import os
import random

import pytest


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
