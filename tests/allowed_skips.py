"""The one list of reasons a test may be skipped, and the pytest hooks that enforce it in CI.

`.ci/run` sets CI=true; then a skip whose reason matches none of ALLOWED_SKIPS makes the run
fail (exit status 1) and the summary names each such test. Outside CI a skip is only reported.
A missing tool, package or fixture is a failure, never a skip: `scripts/setup.sh` installs what
the tests need. tests/conftest.py imports these hooks; tests/test_allowed_skips.py tests them.
"""

from __future__ import annotations

import os
import re

import pytest

# reason pattern (searched in the skip message) -> why it is allowed
ALLOWED_SKIPS = {
    r"\bCUDA\b": "needs a CUDA device, which CI machines do not have",
}

_BAD = pytest.StashKey[list]()


def allowed(reason: str) -> bool:
    return any(re.search(pattern, reason) for pattern in ALLOWED_SKIPS)


def _enforced() -> bool:
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")


def _reason(report) -> str:
    longrepr = report.longrepr
    if isinstance(longrepr, tuple) and len(longrepr) == 3:
        return str(longrepr[2]).removeprefix("Skipped: ")
    return str(longrepr)


def _record(config, report) -> None:
    if report.skipped and not hasattr(report, "wasxfail"):
        reason = _reason(report)
        if not allowed(reason):
            config.stash.setdefault(_BAD, []).append((report.nodeid, reason))


def pytest_configure(config):
    config.stash[_BAD] = []
    config.pluginmanager.register(_Recorder(config), "tritex-allowed-skips-recorder")


class _Recorder:
    def __init__(self, config):
        self.config = config

    def pytest_runtest_logreport(self, report):
        _record(self.config, report)

    def pytest_collectreport(self, report):
        _record(self.config, report)


@pytest.hookimpl(trylast=True)
def pytest_sessionfinish(session, exitstatus):
    if _enforced() and session.config.stash.get(_BAD, []) and exitstatus in (pytest.ExitCode.OK, pytest.ExitCode.NO_TESTS_COLLECTED):
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    bad = config.stash.get(_BAD, [])
    if not bad:
        return
    verdict = "FAILED: CI=true forbids these skips" if _enforced() else "skips that CI (CI=true) would fail"
    terminalreporter.section(f"not allowed skips ({verdict})", sep="=", red=_enforced())
    for nodeid, reason in bad:
        terminalreporter.line(f"SKIP NOT ALLOWED {nodeid}: {reason}")
    terminalreporter.line(f"allowed skip reasons (tests/allowed_skips.py): {', '.join(ALLOWED_SKIPS.values())}")
