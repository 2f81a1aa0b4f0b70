"""The tree is ``ruff format``ted and ``ruff check`` clean, with the ruff pinned in pyproject.

So CI enforces the style: a change that is not formatted, or that ruff's lint rules reject,
fails the suite with ruff's own message.
"""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def ruff(*args: str) -> subprocess.CompletedProcess[str]:
    """Run the installed ruff (the test extra's) on the repository root."""
    return subprocess.run(
        [sys.executable, "-m", "ruff", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


def pinned_ruff_version() -> str:
    """The ``ruff==X`` of the test extra in pyproject.toml."""
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"
    ]
    for requirement in extras["test"]:
        found = re.fullmatch(r"ruff\s*==\s*([\w.]+)", requirement)
        if found:
            return found.group(1)
    raise AssertionError("the test extra pins no ruff==X")


def test_the_installed_ruff_is_the_pinned_one() -> None:
    proc = ruff("--version")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split()[-1] == pinned_ruff_version()


def test_the_tree_is_ruff_formatted() -> None:
    proc = ruff("format", "--check", "--diff", ".")
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]


def test_the_tree_passes_ruff_check() -> None:
    proc = ruff("check", "--no-cache", "--output-format=concise", ".")
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
