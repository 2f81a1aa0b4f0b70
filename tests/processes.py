"""Processes started by tests, ended as a whole (issue 15).

A command such as the ``rerun`` entry point is a Python wrapper that runs the real binary as
its own child: ending the wrapper alone orphans the binary. So every process a test starts
runs in a new session (its own process group), and ending it means SIGTERM to the whole
group and to every descendant, then SIGKILL to whatever is still alive after a timeout.

``conftest.py`` hands :func:`start_group` to tests as the ``start_process`` fixture and checks
at the end of the session that no process started by the tests is still alive: each test
process carries :data:`SESSION_TAG` in its environment (inherited from pytest), so even an
orphan whose parent has died and that now belongs to init is found.
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Sequence
from contextlib import suppress
from typing import Any

import psutil

#: Environment variable set to a per-session token in the pytest process (and so in every
#: process the tests start, unless a test replaces the environment as a whole).
SESSION_TAG = "MOWERWATCH_TEST_SESSION"

TERM_TIMEOUT_S = 5.0
"""Seconds a process group gets to exit on SIGTERM before it is sent SIGKILL."""


def start_group(cmd: Sequence[str], **popen_kwargs: Any) -> subprocess.Popen[Any]:
    """Start ``cmd`` as the leader of a new session (process group id = its pid)."""
    return subprocess.Popen(list(cmd), start_new_session=True, **popen_kwargs)


def group_members(pgid: int) -> list[psutil.Process]:
    """Live processes of process group ``pgid`` (found by listing them: no blind killpg)."""
    members = []
    for p in psutil.process_iter():
        with suppress(psutil.Error, OSError):
            if os.getpgid(p.pid) == pgid:
                members.append(p)
    return _alive(members)


def _alive(procs: list[psutil.Process]) -> list[psutil.Process]:
    """The processes of ``procs`` that still run (a zombie has ended: it only awaits reaping)."""
    alive = []
    for p in procs:
        with suppress(psutil.NoSuchProcess):
            if p.is_running() and p.status() != psutil.STATUS_ZOMBIE:
                alive.append(p)
    return alive


def end_processes(procs: list[psutil.Process], timeout_s: float = TERM_TIMEOUT_S) -> None:
    """SIGTERM each of ``procs``, then SIGKILL those alive after ``timeout_s``; wait for them."""
    for p in procs:
        with suppress(psutil.NoSuchProcess):
            p.terminate()
    _, alive = psutil.wait_procs(_alive(procs), timeout=timeout_s)
    for p in _alive(alive):
        with suppress(psutil.NoSuchProcess):
            p.kill()
    psutil.wait_procs(_alive(alive), timeout=timeout_s)


def end_group(proc: subprocess.Popen[Any], timeout_s: float = TERM_TIMEOUT_S) -> None:
    """End ``proc`` (started by :func:`start_group`), its process group and its descendants:
    SIGTERM to each, SIGKILL to those alive after ``timeout_s``."""
    try:
        descendants = psutil.Process(proc.pid).children(recursive=True)
    except psutil.NoSuchProcess:
        descendants = []
    others = {p.pid: p for p in [*group_members(proc.pid), *descendants] if p.pid != proc.pid}
    if proc.poll() is None:
        proc.terminate()
    for p in others.values():
        with suppress(psutil.NoSuchProcess):
            p.terminate()
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=timeout_s)
    end_processes(list(others.values()), timeout_s)
    end_processes(group_members(proc.pid), timeout_s)  # any started while it was ending


def run_group(
    cmd: Sequence[str], *, timeout_s: float, **popen_kwargs: Any
) -> subprocess.CompletedProcess[str]:
    """Like ``subprocess.run(cmd, capture_output=True, text=True)``; on a timeout the whole
    process group is ended (not only the leader) before ``TimeoutExpired`` is raised."""
    proc = start_group(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen_kwargs
    )
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        end_group(proc)
        proc.communicate()
        raise
    finally:
        if proc.poll() is None:  # interrupted (e.g. KeyboardInterrupt)
            end_group(proc)
    end_processes(group_members(proc.pid))  # children that outlived their leader
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def tagged_processes(token: str) -> list[psutil.Process]:
    """Live processes, other than this one, whose environment has ``SESSION_TAG=token``."""
    me = os.getpid()
    found = []
    for p in psutil.process_iter():
        if p.pid == me:
            continue
        with suppress(psutil.Error, OSError):
            if p.environ().get(SESSION_TAG) == token and _alive([p]):
                found.append(p)
    return found


#: Helpers that ``multiprocessing`` starts once per interpreter (a forkserver or spawn pool
#: starts them) and that end by themselves when this interpreter exits (their pipe closes).
INTERPRETER_HELPERS = (
    "from multiprocessing.forkserver import main",
    "from multiprocessing.resource_tracker import main",
)


def is_interpreter_helper(p: psutil.Process) -> bool:
    """True for a child of this process that is one of :data:`INTERPRETER_HELPERS`."""
    try:
        cmdline = p.cmdline()
        return p.ppid() == os.getpid() and any(
            arg.startswith(INTERPRETER_HELPERS) for arg in cmdline[1:]
        )
    except psutil.Error:
        return False


def leftover_processes(token: str) -> list[psutil.Process]:
    """Live descendants of this process plus live processes carrying the session ``token``,
    except multiprocessing's own helpers (:func:`is_interpreter_helper`)."""
    try:
        mine = psutil.Process().children(recursive=True)
    except psutil.NoSuchProcess:
        mine = []
    found = {p.pid: p for p in _alive(mine)}
    for p in tagged_processes(token):
        found.setdefault(p.pid, p)
    kept = [p for p in found.values() if not is_interpreter_helper(p)]
    return sorted(kept, key=lambda p: p.pid)


def describe(p: psutil.Process) -> str:
    """``pid N (parent M): command line`` for a report."""
    try:
        return f"pid {p.pid} (parent {p.ppid()}): {' '.join(p.cmdline()) or p.name()}"
    except psutil.Error:
        return f"pid {p.pid} (ended while being described)"
