#!/usr/bin/env python3
"""Profile ``mowerwatch replay LOG --save OUT.rrd`` with cProfile on CPU time.

CPU time (``time.process_time``) rather than wall time, so that other jobs on a shared
machine do not inflate the figures. Prints the functions with the most own time and the
cumulative time of the main parts (imports, reading, decoding, each detector, the sink).

    python benchmarks/profile_replay.py LOG [--top 30] [--out replay.prof]
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import tempfile
import time
from pathlib import Path


def main() -> None:
    """Run the replay under the profiler and print the summary."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", type=Path)
    ap.add_argument("--top", type=int, default=30)
    ap.add_argument("--out", type=Path, default=None, help="also save the raw profile here")
    args = ap.parse_args()
    prof = cProfile.Profile(time.process_time)
    with tempfile.TemporaryDirectory() as tmp:
        sys.argv = ["mowerwatch", "replay", str(args.log), "--save", f"{tmp}/out.rrd"]
        t0 = time.process_time()
        prof.enable()
        try:
            from mowerwatch.cli import main as cli_main

            cli_main()
        except SystemExit as exc:
            if exc.code:
                raise
        finally:
            prof.disable()
        total = time.process_time() - t0
    if args.out is not None:
        prof.dump_stats(str(args.out))
    stats = pstats.Stats(prof, stream=sys.stdout)
    print(f"total CPU {total:.2f} s")
    parts = {
        "imports": ("<frozen importlib._bootstrap>", "_find_and_load"),
        "source.chunks": ("rosbag_source.py", "chunks"),
        "engine.step": ("step.py", "step"),
        "sink.log_detector": ("rerun_sink.py", "log_detector"),
        "sink.log_inputs": ("rerun_sink.py", "log_inputs"),
    }
    raw = stats.stats  # type: ignore[attr-defined]
    for label, (file_end, func) in parts.items():
        cum = sum(v[3] for k, v in raw.items() if k[0].endswith(file_end) and k[2] == func)
        print(f"  {label:20s} {cum:7.2f} s (cumulative)")
    for k, v in sorted(raw.items()):
        if k[0].endswith(".py") and "/detectors/" in k[0] and k[2] == "update":
            print(f"  detector {Path(k[0]).stem}:{k[1]:<6d} {v[3]:7.2f} s (cumulative)")
    stats.sort_stats("tottime").print_stats(args.top)


if __name__ == "__main__":
    main()
