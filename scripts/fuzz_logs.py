#!/usr/bin/env python3
"""Fuzz `mowerwatch replay` with corrupted simulated logs (long runs; the test suite runs a
bounded version in tests/sources/test_fuzz.py).

Each case takes a small simulated ROS1 bag or MCAP file, damages it (byte flips, a cut, two
blocks swapped, garbage inserted), replays it and checks the property: either exit 0 with
every message accounted for (per topic read = decoded + rejected, and the log's own index
counts matched or the difference reported as rejected), or one ``ERROR:`` line and exit 2.
Never a traceback, never a silent loss.

    .venv/bin/python scripts/fuzz_logs.py --cases 400 --seed 1
"""

from __future__ import annotations

import argparse
import random
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.fuzzing import OUTCOMES, check_replay, corrupt, make_base_logs  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = random.Random(args.seed)
    failures: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        base = make_base_logs(Path(tmp))
        for i in range(args.cases):
            src = rng.choice(base)
            data, how = corrupt(src.read_bytes(), rng)
            path = Path(tmp) / f"case{i}{src.suffix}"
            path.write_bytes(data)
            problem = check_replay(path, Path(tmp) / f"case{i}.json")
            if problem:
                failures.append(f"case {i} ({src.name}, {how}): {problem}")
                print(failures[-1], flush=True)
            path.unlink()
    print(f"{args.cases} cases, {len(failures)} failures; outcomes: {OUTCOMES}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
