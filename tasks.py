#!/usr/bin/env python3
"""Set up and run mowerwatch's two Quick-start jobs with nothing but Python 3.11 and pip.

    python3 tasks.py demo   # venv + install, replay a shipped sample log to out/demo.rrd
    python3 tasks.py test   # venv + install with test extras, run the whole test suite

The virtual environment lives in ``.venv`` next to this file (override with
``MOWERWATCH_VENV``). Installing is skipped when the installed package already matches
``pyproject.toml``, so Rerun's large wheel is downloaded once per environment.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = Path(os.environ.get("MOWERWATCH_VENV", ROOT / ".venv"))
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")
PY = BIN / ("python.exe" if os.name == "nt" else "python")
SAMPLE = ROOT / "samples" / "lift_front_driving.bag"


def _run(*cmd: str | Path) -> None:
    print("+", " ".join(str(c) for c in cmd), flush=True)
    rc = subprocess.call([str(c) for c in cmd], cwd=ROOT)
    if rc != 0:
        sys.exit(rc)


def ensure_env(extras: str) -> None:
    """Create the venv and install the package (editable) with ``extras`` if needed."""
    if sys.version_info < (3, 11):  # noqa: UP036  (run with any python3, say why it fails)
        sys.exit(f"mowerwatch needs Python >= 3.11, this is {sys.version.split()[0]}")
    if not PY.exists():
        print(f"creating virtual environment {VENV}", flush=True)
        venv.EnvBuilder(with_pip=True).create(VENV)
    stamp = VENV / f".mowerwatch-installed-{extras}"
    want = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    if stamp.exists() and stamp.read_text() == want:
        return
    _run(PY, "-m", "pip", "install", "--disable-pip-version-check", "-q", "-e", f".[{extras}]")
    stamp.write_text(want)


def demo() -> None:
    """Replay the shipped sample into out/demo.rrd and out/report.json."""
    ensure_env("test")
    out = ROOT / "out"
    out.mkdir(exist_ok=True)
    _run(
        BIN / "mowerwatch",
        "replay",
        SAMPLE,
        "--save",
        out / "demo.rrd",
        "--report",
        out / "report.json",
    )


def test() -> None:
    """Run the whole test suite."""
    ensure_env("test")
    _run(PY, "-m", "pytest", "tests", *sys.argv[2:])


def main() -> None:
    jobs = {"demo": demo, "test": test}
    if len(sys.argv) < 2 or sys.argv[1] not in jobs:
        sys.exit(f"usage: python3 tasks.py {{{'|'.join(jobs)}}} [pytest args]")
    jobs[sys.argv[1]]()


if __name__ == "__main__":
    main()
