"""Test-suite settings shared by every test folder.

Hypothesis profiles: ``ci`` (chosen when the environment variable ``CI`` is set) replays a
fixed, derandomized set of examples so that a CI run is repeatable; locally the default
profile draws new examples each run, and ``--hypothesis-profile=deep`` draws many more
(run it when touching a detector: it is how batching bugs are found).

Processes: a test that starts a process uses the ``start_process`` fixture, which ends the
process's whole group when the test ends; the session fails when a process started by the
tests is still alive at its end (see ``tests/processes.py``).
"""

from __future__ import annotations

import os
import subprocess
import uuid
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import psutil
import pytest
from hypothesis import settings

from tests.processes import (
    SESSION_TAG,
    describe,
    end_group,
    end_processes,
    leftover_processes,
    start_group,
)

settings.register_profile("ci", derandomize=True, deadline=None)
settings.register_profile("deep", max_examples=80, deadline=None)  # tests that fix
# max_examples themselves keep it; vary --hypothesis-seed to draw other examples there
if os.environ.get("CI"):
    settings.load_profile("ci")


# -- processes started by tests (issue 15) -----------------------------------------------------
# Every process a test starts is ended when the test ends (the ``start_process`` fixture), and
# the session fails when one is still alive at its end (``pytest_sessionfinish``).

_SESSION_TOKEN = uuid.uuid4().hex
os.environ[SESSION_TAG] = _SESSION_TOKEN  # inherited by every process the tests start
_LEFTOVERS: list[str] = []


@pytest.fixture
def start_process() -> Iterator[Callable[..., subprocess.Popen[Any]]]:
    """``start_process(cmd, **popen_kwargs)`` starts ``cmd`` in a process group of its own;
    when the test ends, pass or fail, the whole group and every descendant is ended (SIGTERM,
    then SIGKILL after :data:`tests.processes.TERM_TIMEOUT_S`)."""
    started: list[subprocess.Popen[Any]] = []

    def start(cmd: Sequence[str], **popen_kwargs: Any) -> subprocess.Popen[Any]:
        proc = start_group(cmd, **popen_kwargs)
        started.append(proc)
        return proc

    try:
        yield start
    finally:
        for proc in reversed(started):
            end_group(proc)


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    """Fail the run when a process started by the tests is still alive; then end it."""
    leftovers = leftover_processes(_SESSION_TOKEN)
    if leftovers:  # one that is exiting right now gets a moment
        _, leftovers = psutil.wait_procs(leftovers, timeout=2.0)
    if not leftovers:
        return
    _LEFTOVERS.extend(describe(p) for p in leftovers)
    end_processes(leftovers)
    session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    if _LEFTOVERS:
        terminalreporter.section("processes left running by the tests", red=True)
        for line in _LEFTOVERS:
            terminalreporter.write_line(f"ERROR: still alive at the end of the session: {line}")
        terminalreporter.write_line("(they have been ended now; the run fails)")
