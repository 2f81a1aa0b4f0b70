"""Corruption of simulated logs and the property every replay of one must hold (shared by
tests/sources/test_fuzz.py and scripts/fuzz_logs.py)."""

from __future__ import annotations

import json
import random
from pathlib import Path

from typer.testing import CliRunner

from mowerwatch.cli import get_app
from mowerwatch.sim.writer import write_log


def make_base_logs(folder: Path) -> list[Path]:
    """A short simulated ROS1 bag and MCAP file (a few thousand messages each)."""
    out = []
    for name, fmt in (("base.bag", "bag"), ("base.mcap", "mcap")):
        path = folder / name
        write_log(path, "lift_back_driving", 6.0, seed=2, fmt=fmt)
        out.append(path)
    return out


def corrupt(data: bytes, rng: random.Random) -> tuple[bytes, str]:
    """One random damage of ``data``: (damaged bytes, what was done)."""
    b = bytearray(data)
    n = len(b)
    kind = rng.choice(["flip", "flips", "cut", "swap", "insert", "zero"])
    if kind == "flip":
        i = rng.randrange(n)
        b[i] ^= 1 << rng.randrange(8)
        return bytes(b), f"bit flip at {i}"
    if kind == "flips":
        at = sorted(rng.randrange(n) for _ in range(rng.randint(2, 20)))
        for i in at:
            b[i] = rng.randrange(256)
        return bytes(b), f"{len(at)} random bytes from {at[0]}"
    if kind == "cut":
        i = rng.randrange(8, n)
        return bytes(b[:i]), f"cut at {i}"
    if kind == "swap":
        size = rng.randint(16, 4096)
        i, j = sorted(rng.randrange(n - size) for _ in range(2))
        if j - i < size:
            return bytes(b), "swap (no-op)"
        b[i : i + size], b[j : j + size] = b[j : j + size], b[i : i + size]
        return bytes(b), f"swap {size} bytes at {i} and {j}"
    if kind == "insert":
        i = rng.randrange(n)
        junk = bytes(rng.randrange(256) for _ in range(rng.randint(1, 64)))
        return bytes(b[:i]) + junk + bytes(b[i:]), f"{len(junk)} bytes inserted at {i}"
    i = rng.randrange(n)
    size = rng.randint(1, 256)
    b[i : i + size] = bytes(min(size, n - i))
    return bytes(b), f"{size} bytes zeroed at {i}"


OUTCOMES: dict[str, int] = {}
"""How the checked replays ended: ``error`` (one ERROR line, exit 2), ``counted`` (exit 0 with
messages rejected or lost and warned), ``clean`` (exit 0, nothing rejected)."""


def _outcome(kind: str) -> None:
    OUTCOMES[kind] = OUTCOMES.get(kind, 0) + 1


def check_replay(path: Path, report: Path) -> str | None:
    """Replay ``path``; None when the outcome is allowed, else what went wrong."""
    result = CliRunner().invoke(get_app(), ["replay", str(path), "--report", str(report)])
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        return f"traceback: {type(result.exception).__name__}: {result.exception}"
    stderr = result.stderr
    if result.exit_code == 2:
        lines = [x for x in stderr.splitlines() if x.strip()]
        if len(lines) != 1 or not lines[0].startswith("ERROR: "):
            return f"exit 2 without one ERROR line: {stderr[:300]!r}"
        _outcome("error")
        return None
    if result.exit_code != 0:
        return f"exit {result.exit_code}: {stderr[:300]!r}"
    rep = json.loads(report.read_text())
    for t in rep["topics"]:
        if t["read"] != t["decoded"] + sum(t["rejected"].values()):
            return f"topic {t['topic']}: read {t['read']} != decoded + rejected"
    promised = rep["input"]["messages"]
    for t in rep["topics"]:
        if t["read"] < promised.get(t["topic"], 0):
            return f"topic {t['topic']}: index lists {promised[t['topic']]}, read {t['read']}"
    lost = sum(t["rejected"].get("lost_in_chunk", 0) for t in rep["topics"])
    if lost and not any("lost_in_chunk" in w for w in rep["warnings"]):
        return f"{lost} messages lost without a warning"
    rejected = sum(sum(t["rejected"].values()) for t in rep["topics"] if t["group"])
    _outcome("counted" if rejected else "clean")
    return None
