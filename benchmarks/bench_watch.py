"""Alarm latency of ``watch``: sample logs streamed through a real Foxglove server.

Each labelled sample log is published by foxglove-sdk's WebSocket server on 127.0.0.1 at
``--speed`` times real time (1.0 = as on the robot) and watched with the library call the
command uses (no Rerun output). Latency of an alarm = wall time its ALARM line is printed
minus the arrival of the newest message at or before the alarm's sample time.

    .venv/bin/python benchmarks/bench_watch.py [--speed 1.0] [LOG ...]

Prints per log the alarms and their latencies, then the median / p99 / max over all.
Needs the test extra (foxglove-sdk).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mowerwatch.apps.watch import watch  # noqa: E402
from mowerwatch.engine.setup import make_detectors  # noqa: E402
from mowerwatch.sources.foxglove import open_foxglove  # noqa: E402
from tests.apps.test_watch import LogServer  # noqa: E402

DEFAULT_LOGS = [
    "lift_front_driving.bag",
    "lift_side_driving.bag",
    "collision_driving.bag",
    "wheel_slip_driving.bag",
    "lift_back_driving.mcap",
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", nargs="*", default=[str(ROOT / "samples" / n) for n in DEFAULT_LOGS])
    ap.add_argument("--speed", type=float, default=1.0)
    args = ap.parse_args()
    every: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        for log in args.logs:
            srv = LogServer(Path(log), speed=args.speed)
            try:
                source = open_foxglove(srv.url)
                detectors, skipped = make_detectors(source.available)
                n = len(srv.msgs)
                source.until = lambda s=source, srv=srv, n=n: (
                    srv.done.is_set() and (sum(st.read for st in s.topic_stats()) >= n)
                )
                t = time.monotonic()
                run = watch(
                    source,
                    detectors,
                    None,
                    skipped=skipped,
                    duration_s=600.0,
                    print_line=lambda _line: None,
                    record=Path(tmp) / (Path(log).stem + Path(log).suffix),
                )
                wall = time.monotonic() - t
            finally:
                srv.close()
            lat = run.start_latencies_s
            every += lat
            alarms = ", ".join(a.fault for a in run.result.alarms) or "none"
            print(
                f"{Path(log).name}: {wall:.1f} s wall, alarms: {alarms}; latency s: "
                + ", ".join(f"{x:.3f}" for x in lat)
            )
    if every:
        arr = np.asarray(every)
        print(
            f"alarm latency over {arr.size} alarm start(s) at {args.speed:g}x real time: "
            f"median {np.median(arr):.3f} s, p99 {np.percentile(arr, 99):.3f} s, "
            f"max {arr.max():.3f} s"
        )


if __name__ == "__main__":
    main()
