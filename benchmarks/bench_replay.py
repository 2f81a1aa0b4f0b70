#!/usr/bin/env python3
"""Benchmark: whole replay vs rosbags' own read + deserialize, and memory vs log length.

Writes a default-profile ROS1 log of 10 minutes and of 1 hour (180 Hz Imu, 18 Hz
JointState, 10 Hz Twist; the hour is ~750k messages), then, each in a fresh child process
so peak memory is its own, measures:

* ``decode``: rosbags AnyReader reading and deserializing every message (the baseline);
* ``replay``: ``mowerwatch replay LOG --save out.rrd`` (read, decode, every detector, .rrd).

Prints wall seconds, CPU seconds (user + system, all threads) and peak RSS for each, and the
two target ratios: replay / decode wall time on the hour (target <= 1.0; the CPU-time ratio
is printed next to it, as it is less disturbed by other jobs on a shared machine) and replay
peak RSS 1 h / 10 min (target <= 1.2). ``--repeat N`` runs each job N times, alternating,
and keeps each one's fastest run. Logs (see ``default_log.py``) are cached in ``--workdir`` (default
/tmp/mowerwatch-bench).

    python benchmarks/bench_replay.py [--minutes-long 60] [--workdir DIR]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from default_log import write_default_log


def _child_decode(log: Path) -> None:
    from rosbags.highlevel import AnyReader

    n = 0
    with AnyReader([log]) as reader:
        for conn, _t, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            n += 1
    print(json.dumps({"messages": n}))


def _child_replay(log: Path, out: Path) -> None:
    from mowerwatch.cli import main

    sys.argv = ["mowerwatch", "replay", str(log), "--save", str(out)]
    try:
        main()
    except SystemExit as exc:
        if exc.code:
            raise


def measure(mode: str, log: Path, workdir: Path) -> dict[str, float]:
    """Run one job in a child process; return wall and CPU seconds and peak RSS (MiB)."""
    code = (  # noqa: UP031
        "import resource, sys, time, json; sys.path.insert(0, %r);"
        "import bench_replay as b; from pathlib import Path; t=time.perf_counter();"
        "b._child_%s(%s); dt=time.perf_counter()-t;"
        "u=resource.getrusage(resource.RUSAGE_SELF);"
        "print('BENCH', json.dumps({'seconds': dt, 'cpu_s': u.ru_utime + u.ru_stime, "
        "'rss_mib': u.ru_maxrss/1024}))"
    ) % (
        str(Path(__file__).parent),
        mode,
        f"Path({str(log)!r})"
        if mode == "decode"
        else f"Path({str(log)!r}), Path({str(workdir / (log.stem + '.rrd'))!r})",
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{mode} on {log} failed:\n{proc.stderr[-2000:]}")
    line = next(x for x in proc.stdout.splitlines() if x.startswith("BENCH "))
    result: dict[str, float] = json.loads(line[6:])
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes-short", type=float, default=10.0)
    ap.add_argument("--minutes-long", type=float, default=60.0)
    ap.add_argument("--workdir", type=Path, default=Path("/tmp/mowerwatch-bench"))
    ap.add_argument("--repeat", type=int, default=1, help="runs per job; the fastest is kept")
    args = ap.parse_args()
    args.workdir.mkdir(parents=True, exist_ok=True)
    logs = {}
    for label, minutes in (("short", args.minutes_short), ("long", args.minutes_long)):
        log = args.workdir / f"default_{minutes:g}min.bag"
        if not log.exists():
            t = time.perf_counter()
            n = write_default_log(log, minutes * 60.0)
            print(
                f"wrote {log} ({n} messages, {log.stat().st_size / 2**20:.0f} MiB) "
                f"in {time.perf_counter() - t:.1f} s",
                flush=True,
            )
        logs[label] = log
    rows: dict[tuple[str, str], dict[str, float]] = {}
    for label, log in logs.items():
        for _ in range(args.repeat):
            for mode in ("decode", "replay"):
                r = measure(mode, log, args.workdir)
                print(
                    f"{label:5s} {mode:6s} {r['seconds']:7.2f} s  CPU {r['cpu_s']:7.2f} s  "
                    f"peak RSS {r['rss_mib']:7.1f} MiB",
                    flush=True,
                )
                best = rows.get((label, mode))
                if best is None or r["seconds"] < best["seconds"]:
                    rows[(label, mode)] = r
    long_r, long_d = rows[("long", "replay")], rows[("long", "decode")]
    time_ratio = long_r["seconds"] / long_d["seconds"]
    cpu_ratio = long_r["cpu_s"] / long_d["cpu_s"]
    mem_ratio = long_r["rss_mib"] / rows[("short", "replay")]["rss_mib"]
    print(
        f"replay / rosbags decode time ({args.minutes_long:g} min log): {time_ratio:.2f}x "
        f"(target <= 1.0); CPU time {cpu_ratio:.2f}x"
    )
    print(
        f"replay peak RSS {args.minutes_long:g} min / {args.minutes_short:g} min: "
        f"{mem_ratio:.2f}x (target <= 1.2)"
    )
    rrd = args.workdir / (logs["long"].stem + ".rrd")
    print(f"recording size ({args.minutes_long:g} min): {rrd.stat().st_size / 2**20:.1f} MiB")


if __name__ == "__main__":
    main()
