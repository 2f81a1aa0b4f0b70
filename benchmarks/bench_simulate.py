"""Simulator speed: simulated seconds per wall second (target >= 50x real time, one core).

Run::

    python benchmarks/bench_simulate.py [--duration 3600]

Prints the figure for the array API (``simulate``), for writing a ROS1 bag and an MCAP log,
and for the direct feed (``SimSource``).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from mowerwatch.sim import simulate
from mowerwatch.sim.source import SimSource
from mowerwatch.sim.writer import write_log


def _report(label: str, sim_s: float, wall_s: float) -> None:
    print(f"{label:38s} {sim_s:7.0f} s simulated in {wall_s:6.1f} s wall = {sim_s / wall_s:6.0f}x")


def main() -> None:
    """Time each path once on ``fault_free_mixed`` (turns, slopes, bumps, standing)."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=3600.0, help="simulated seconds")
    ap.add_argument("--scenario", default="fault_free_mixed")
    args = ap.parse_args()
    dur = args.duration

    t0 = time.perf_counter()
    simulate(args.scenario, dur, seed=1)
    _report(f"simulate() {args.scenario}", dur, time.perf_counter() - t0)

    t0 = time.perf_counter()
    n = sum(len(c) for c in SimSource(args.scenario, dur, seed=1).chunks())
    _report(f"SimSource ({n} rows)", dur, time.perf_counter() - t0)

    with tempfile.TemporaryDirectory() as tmp:
        for fmt, comp in (("bag", None), ("bag", "lz4"), ("mcap", None)):
            path = Path(tmp) / f"bench.{fmt}"
            path.unlink(missing_ok=True)
            t0 = time.perf_counter()
            write_log(path, args.scenario, dur, 1, compression=comp)
            wall = time.perf_counter() - t0
            size_mb = path.stat().st_size / 1e6
            _report(f"write {fmt}{'+' + comp if comp else ''} ({size_mb:.0f} MB)", dur, wall)
            path.unlink()

    t0 = time.perf_counter()
    simulate("lift_back_driving", 600.0, seed=1)
    _report("simulate() lift_back_driving", 600.0, time.perf_counter() - t0)


if __name__ == "__main__":
    main()
