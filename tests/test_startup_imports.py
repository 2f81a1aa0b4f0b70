"""``mowerwatch --help``, ``--version`` and every ``<command> --help`` import nothing heavy.

The start-up time itself is measured by ``benchmarks/bench_startup.py``; this test checks the
cause, the import graph, which does not depend on the machine's load: it runs the CLI's entry
point in a fresh interpreter and lists the modules that interpreter ended up importing.
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from mowerwatch.cli import COMMANDS

#: Packages that cost a start-up 0.05-2 s each and that no ``--help`` needs.
HEAVY = (
    "numpy",
    "scipy",
    "rerun",
    "rerun_bindings",
    "pyarrow",
    "rosbags",
    "pydantic",
    "rich",
    "mowerwatch.detectors",
    "mowerwatch.engine",
    "mowerwatch.sources",
    "mowerwatch.sinks",
    "mowerwatch.sim",
)

_PROBE = """
import json, sys
sys.argv = ["mowerwatch", *json.loads(sys.argv[1])]
from mowerwatch.cli import main
try:
    main()
except SystemExit as stop:
    code = stop.code
else:
    code = 0
sys.stdout.flush()
sys.stderr.write("\\n" + json.dumps({"code": code, "modules": sorted(sys.modules)}) + "\\n")
"""


def imported_by(*args: str) -> tuple[int, set[str]]:
    """Exit code and the set of modules imported by ``mowerwatch ARGS`` in a fresh Python."""
    proc = subprocess.run(
        [sys.executable, "-c", _PROBE, json.dumps(list(args))],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    last = proc.stderr.strip().splitlines()[-1]
    report = json.loads(last)
    return int(report["code"] or 0), set(report["modules"])


def heavy_in(modules: set[str]) -> list[str]:
    """The modules of ``modules`` that belong to one of :data:`HEAVY`."""
    return sorted(m for m in modules if any(m == h or m.startswith(h + ".") for h in HEAVY))


# Until the evaluation library (mowerwatch/evaluation, issue 7) lands, cli/evaluate.py holds
# it and imports the detectors at module level: a known failure, checked as one (strict).
# Once the package exists, `evaluate --help` must be light like every other command.
_EVALUATE_HEAVY = pytest.mark.xfail(
    importlib.util.find_spec("mowerwatch.evaluation") is None,
    reason="cli/evaluate.py holds the evaluation library until mowerwatch/evaluation lands",
    strict=True,
)


def _cases() -> list[object]:
    cases: list[object] = [("--help",), ("--version",)]
    for name in COMMANDS:
        marks = [_EVALUATE_HEAVY] if name == "evaluate" else []
        cases.append(pytest.param((name, "--help"), marks=marks))
    return cases


@pytest.mark.parametrize("args", _cases(), ids=lambda args: " ".join(args))
def test_help_and_version_import_no_heavy_module(args: tuple[str, ...]) -> None:
    code, modules = imported_by(*args)
    assert code == 0
    heavy = heavy_in(modules)
    assert not heavy, f"{len(heavy)} heavy modules, e.g. {heavy[:5]}"


def test_root_help_imports_no_command_module() -> None:
    _, modules = imported_by("--help")
    assert sorted(m for m in modules if m.startswith("mowerwatch.cli.")) == []


def test_the_probe_sees_the_heavy_imports_of_a_command_that_runs(tmp_path: Path) -> None:
    """The check above can fail: running a command does import what it needs."""
    code, modules = imported_by("info", str(tmp_path / "missing.bag"))
    assert code == 2  # ERROR: no such log
    heavy = {m.split(".")[0] for m in heavy_in(modules)}
    assert {"numpy", "rosbags"} <= heavy
