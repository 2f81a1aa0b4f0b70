"""Processes started by tests end with the test, and a leftover fails the session (issue 15)."""

from __future__ import annotations

import multiprocessing
import os
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import psutil
import pytest

from tests.processes import (
    SESSION_TAG,
    end_group,
    end_processes,
    is_interpreter_helper,
    leftover_processes,
    run_group,
    start_group,
    tagged_processes,
)

ROOT = Path(__file__).resolve().parents[1]

# A wrapper like the ``rerun`` entry point: it runs its real work as a child that ignores
# SIGTERM, prints the child's pid and waits for it.
WRAPPER = """
import subprocess, sys
child = subprocess.Popen([sys.executable, "-c",
    "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); time.sleep(300)"])
print(child.pid, flush=True)
child.wait()
"""


def gone(pid: int) -> bool:
    """True when ``pid`` has ended (a zombie counts as ended)."""
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def test_end_group_ends_a_wrapper_and_its_child_that_ignores_sigterm() -> None:
    proc = start_group([sys.executable, "-c", WRAPPER], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    child_pid = int(proc.stdout.readline())
    assert not gone(child_pid)
    t0 = time.monotonic()
    end_group(proc, timeout_s=1.0)
    assert proc.returncode is not None
    deadline = time.monotonic() + 5
    while not gone(child_pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert gone(child_pid)
    assert time.monotonic() - t0 < 4  # SIGKILL came after the 1 s timeout, not never


def test_run_group_ends_the_whole_group_on_a_timeout() -> None:
    script = "import subprocess; subprocess.call(['sleep', '300'])"
    try:
        run_group([sys.executable, "-c", script], timeout_s=1.0)
    except subprocess.TimeoutExpired:
        pass
    else:
        raise AssertionError("run_group did not time out")
    assert [p for p in psutil.Process().children(recursive=True) if not gone(p.pid)] == []


def test_an_orphan_is_found_by_its_session_tag_and_ended() -> None:
    token = f"probe-{os.getpid()}-{time.monotonic_ns()}"
    env = {**os.environ, SESSION_TAG: token}
    subprocess.run(["sh", "-c", "sleep 300 >/dev/null 2>&1 &"], env=env, check=True)
    deadline = time.monotonic() + 5
    found = tagged_processes(token)

    def settled() -> bool:  # the forked shell has become `sleep` (exec can lag the fork)
        try:
            return [p.name() for p in found] == ["sleep"]
        except psutil.NoSuchProcess:
            return False

    while not settled() and time.monotonic() < deadline:
        time.sleep(0.05)
        found = tagged_processes(token)
    assert [p.name() for p in found] == ["sleep"]
    assert found[0].ppid() != os.getpid()  # an orphan: not a descendant any more
    assert [p.pid for p in leftover_processes(token)] == [found[0].pid]
    end_processes(found, timeout_s=2.0)
    assert tagged_processes(token) == []


def test_a_process_pool_is_no_leftover_once_shut_down_but_its_live_workers_are() -> None:
    """multiprocessing's forkserver and resource tracker end with the interpreter: not
    leftovers. A pool's workers while it runs are."""
    token = os.environ[SESSION_TAG]
    context = multiprocessing.get_context("forkserver")
    pool = ProcessPoolExecutor(max_workers=1, mp_context=context)
    try:
        assert pool.submit(abs, -3).result(timeout=60) == 3
        workers = {p.pid for p in leftover_processes(token)}
        assert workers  # the worker is alive, so it is found
    finally:
        pool.shutdown(wait=True)
    assert not workers & {p.pid for p in leftover_processes(token)}
    helpers = [p for p in psutil.Process().children() if is_interpreter_helper(p)]
    assert helpers  # the forkserver stays, and it is not reported
    assert not {p.pid for p in helpers} & {p.pid for p in leftover_processes(token)}


@pytest.mark.slow
def test_a_session_that_leaves_a_process_running_fails(tmp_path: Path) -> None:
    (tmp_path / "test_leak.py").write_text(
        "import subprocess\n\n"
        "def test_leaks() -> None:\n"
        "    subprocess.run(['sh', '-c', 'sleep 300 >/dev/null 2>&1 &'], check=True)\n\n"
        "def test_cleans_up(start_process) -> None:\n"
        "    start_process(['sh', '-c', 'sleep 301; true'])\n"
    )
    inner = ["-q", "-p", "tests.conftest", "-p", "no:cacheprovider", "--rootdir", str(tmp_path)]
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", *inner, str(tmp_path / "test_leak.py")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "2 passed" in proc.stdout
    leaked = [line for line in proc.stdout.splitlines() if "still alive" in line]
    assert len(leaked) == 1 and "sleep 300" in leaked[0]
