#!/usr/bin/env python3
"""Benchmark: ``compare`` with K variants on one log vs K separate replays.

Writes a default-profile ROS1 log (``default_log.py``, 10 minutes by default, cached in
``--workdir``), then measures in this one process, round robin over ``--repeat`` rounds
(median kept), for K = 1, 2, 4 variants (every detector; variant i has threshold_scale
1 + i/2 on every detector, so the work per variant is the same):

* ``decode``: the log read, decoded and merged once, no detector (the shared part);
* ``separate``: K replays of the log (K decodes + K times the detector work);
* ``compare``: one pass feeding K sets of detectors (:func:`replay_variants`: one decode +
  K times the detector work).

No recording is written (the sink costs the same per variant either way). Prints the
seconds side by side, compare / separate, and compare - decode per variant (the detector
work). ::

    python benchmarks/bench_compare.py [--minutes 10] [--repeat 3] [--workdir DIR]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

from default_log import write_default_log

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mowerwatch.apps.compare import build_runs, parse_variants, replay_variants
from mowerwatch.detectors import REGISTRY
from mowerwatch.engine.replay import replay
from mowerwatch.sources.rosbag_source import open_log


def specs(k: int) -> list[str]:
    """K variants, every detector, threshold_scale 1, 1.5, 2, ..."""
    out = []
    for i in range(k):
        over = ",".join(f"{d}.threshold_scale={1 + i / 2}" for d in REGISTRY)
        out.append(f"V{i}=default,{over}")
    return out


def run_decode(log: Path) -> float:
    t = time.perf_counter()
    replay(open_log(log), [], None)
    return time.perf_counter() - t


def run_separate(log: Path, k: int) -> float:
    variants = parse_variants(specs(k))
    t = time.perf_counter()
    for v in variants:
        source = open_log(log)
        (run,) = build_runs(source, [v])
        replay(source, run.detectors, None, skipped=run.skipped)
    return time.perf_counter() - t


def run_compare(log: Path, k: int) -> float:
    variants = parse_variants(specs(k))
    t = time.perf_counter()
    source = open_log(log)
    runs = build_runs(source, variants)
    replay_variants(source, runs, [None] * k, [{}] * k)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--workdir", type=Path, default=Path("/tmp/mowerwatch-bench"))
    args = ap.parse_args()
    args.workdir.mkdir(parents=True, exist_ok=True)
    log = args.workdir / f"default_{args.minutes:g}min.bag"
    if not log.exists():
        n = write_default_log(log, args.minutes * 60.0)
        print(f"wrote {log} ({n} messages)")
    ks = (1, 2, 4)
    times: dict[str, list[float]] = {"decode": []}
    for k in ks:
        times[f"separate{k}"] = []
        times[f"compare{k}"] = []
    for _ in range(args.repeat):  # round robin: load drifts hit every job alike
        times["decode"].append(run_decode(log))
        for k in ks:
            times[f"separate{k}"].append(run_separate(log, k))
            times[f"compare{k}"].append(run_compare(log, k))
    med = {name: statistics.median(v) for name, v in times.items()}
    print(
        f"log {log.name}, {args.minutes:g} min, {len(REGISTRY)} detectors per variant, "
        f"median of {args.repeat}"
    )
    print(f"decode only (no detector): {med['decode']:.2f} s")
    print(
        f"{'K':>2} {'separate s':>11} {'compare s':>10} {'compare/separate':>17} "
        f"{'detector s/variant':>19}"
    )
    for k in ks:
        s, c = med[f"separate{k}"], med[f"compare{k}"]
        print(f"{k:>2} {s:11.2f} {c:10.2f} {c / s:17.2f} {(c - med['decode']) / k:19.2f}")


if __name__ == "__main__":
    main()
