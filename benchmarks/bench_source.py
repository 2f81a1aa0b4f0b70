"""Benchmark: the log source (read + decode + map to signals) against bare rosbags.

Writes the default-profile log of ``default_log.py`` (180 Hz Imu, 18 Hz JointState, 10 Hz
Twist; 10 minutes unless ``--minutes``; ROS1 with the Noetic definitions, so headers carry
seq, or MCAP), then times in the same run:

(a) ``AnyReader.messages()`` + ``typestore.deserialize_*`` of every message (the baseline),
(b) iterating ``open_log(path).chunks()`` (everything mowerwatch's source does),

and prints both, the ratio, and per-message costs. Run:

    .venv/bin/python benchmarks/bench_source.py [--minutes 10] [--format ros1|mcap] [--repeat 3]
        [--memory]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from default_log import write_default_log
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from mowerwatch.sources.rosbag_source import open_log


def time_baseline(path: Path) -> tuple[float, int]:
    """AnyReader read + deserialize of every message; (seconds, messages)."""
    t0 = time.perf_counter()
    n = 0
    with AnyReader([path], default_typestore=get_typestore(Stores.LATEST)) as reader:
        for conn, _t, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            n += 1
    return time.perf_counter() - t0, n


def time_source(path: Path) -> tuple[float, int]:
    """open_log(...).chunks() to exhaustion; (seconds, rows)."""
    t0 = time.perf_counter()
    rows = 0
    src = open_log(path)
    for chunk in src.chunks():
        rows += len(chunk)
    return time.perf_counter() - t0, rows


def peak_source_memory(path: Path) -> float:
    """Peak Python-allocated memory (MB, tracemalloc) while iterating the source's chunks,
    dropping each chunk as it comes (what a streaming consumer does)."""
    import tracemalloc

    src = open_log(path)
    tracemalloc.start()
    for _chunk in src.chunks():
        pass
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 1e6


def main() -> int:
    """Run the benchmark and print figures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--format", choices=("ros1", "mcap"), default="ros1")
    ap.add_argument("--repeat", type=int, default=3, help="best of N timings")
    ap.add_argument(
        "--memory", action="store_true", help="also print the source's peak traced memory (slower)"
    )
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / ("bench.bag" if args.format == "ros1" else "bench")
        t0 = time.perf_counter()
        n_msgs = write_default_log(path, args.minutes * 60.0, fmt=args.format, seed=7)
        print(
            f"wrote {n_msgs} messages ({args.minutes:g} min, {args.format}) "
            f"in {time.perf_counter() - t0:.1f} s"
        )
        base = min(time_baseline(path)[0] for _ in range(args.repeat))
        best = float("inf")
        rows = 0
        for _ in range(args.repeat):
            dt, rows = time_source(path)
            best = min(best, dt)
        print(f"(a) AnyReader read+deserialize: {base:.3f} s  ({base / n_msgs * 1e6:.2f} us/msg)")
        print(
            f"(b) open_log().chunks():        {best:.3f} s  ({best / n_msgs * 1e6:.2f} us/msg, "
            f"{rows} rows)"
        )
        print(f"ratio (b)/(a): {best / base:.2f}  (target <= 1.5 for the whole replay)")
        if args.memory:
            print(f"source peak traced memory: {peak_source_memory(path):.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
