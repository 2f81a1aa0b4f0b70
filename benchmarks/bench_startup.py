"""Start-up time of the real ``mowerwatch`` entry point: ``--help``, ``--version``, each
``<command> --help``, side by side with ``python -c pass`` (the floor no command can beat).

    .venv/bin/python benchmarks/bench_startup.py [--runs 9] [--target-s 0.3] [--replay-imports]

Every case runs ``--runs`` times as a fresh process, the cases taking turns (round robin) so
that a load change on the machine hits them all alike; the median wall time of each is
printed, with its margin over the floor, its ratio to ``import scipy.signal`` (what every
command paid before commands were imported lazily) and its median CPU time (user + system,
which depends less on the machine's load than wall time). Exit code 1 when a case's median
is above the target (default 0.3 s). ``--replay-imports`` adds, without a target, what a
replay imports before its first sample (the detectors, engine, sources and report), the
detectors' shared test module alone, and ``import scipy.optimize``: where start-up time goes
once a command runs.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path


def entry_point() -> list[str]:
    """The installed console script next to this Python, else ``python -c main()``."""
    script = Path(sys.executable).with_name("mowerwatch")
    if script.exists():
        return [str(script)]
    return [sys.executable, "-c", "from mowerwatch.cli import main; main()"]


REPLAY_IMPORTS = (
    "import mowerwatch.engine.setup, mowerwatch.engine.replay, "
    "mowerwatch.sources.rosbag_source, mowerwatch.sinks.report"
)
"""What ``mowerwatch replay LOG`` imports before it reads the log."""


def replay_import_cases() -> dict[str, list[str]]:
    """Label -> command line of the imports a running command pays (no target)."""
    py = sys.executable
    return {
        "import scipy.optimize": [py, "-c", "import scipy.optimize"],
        "import detectors.evaluation": [py, "-c", "import mowerwatch.detectors.evaluation"],
        "replay imports (detectors...)": [py, "-c", REPLAY_IMPORTS],
    }


def cases() -> dict[str, list[str]]:
    """Label -> command line, the floor first."""
    from mowerwatch.cli import COMMANDS  # light: this is what the benchmark is about

    cli = entry_point()
    out = {
        "python -c pass": [sys.executable, "-c", "pass"],
        "python -c 'import scipy.signal'": [sys.executable, "-c", "import scipy.signal"],
        "mowerwatch --version": [*cli, "--version"],
        "mowerwatch --help": [*cli, "--help"],
    }
    for name in COMMANDS:
        out[f"mowerwatch {name} --help"] = [*cli, name, "--help"]
    return out


def run_once(cmd: list[str]) -> tuple[float, float]:
    """Wall time and CPU time (user + system) of one run of ``cmd``, s (it must exit 0)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=9, help="runs per case (median is shown)")
    parser.add_argument("--target-s", type=float, default=0.3, help="target per command, s")
    parser.add_argument(
        "--replay-imports", action="store_true", help="also time what a replay imports"
    )
    args = parser.parse_args()
    todo = cases()
    if args.replay_imports:
        todo.update(replay_import_cases())
    times: dict[str, list[float]] = {label: [] for label in todo}
    cpus: dict[str, list[float]] = {label: [] for label in todo}
    for cmd in todo.values():  # one warm-up each (page cache, .pyc files)
        run_once(cmd)
    for _ in range(args.runs):
        for label, cmd in todo.items():
            wall, cpu = run_once(cmd)
            times[label].append(wall)
            cpus[label].append(cpu)
    median = {label: statistics.median(ts) for label, ts in times.items()}
    floor = median["python -c pass"]
    scipy_s = median["python -c 'import scipy.signal'"]
    print(f"median of {args.runs} runs each, round robin; target <= {args.target_s:.2f} s")
    print(f"load average (1 min) at the end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    head = f"{'case':<34} {'median s':>9} {'min s':>7} {'- floor s':>9} {'/ scipy':>8}"
    print(f"{head} {'cpu s':>7}")
    worst = 0.0
    for label, ts in times.items():
        print(
            f"{label:<34} {median[label]:9.3f} {min(ts):7.3f} {median[label] - floor:9.3f} "
            f"{median[label] / scipy_s:8.2f} {statistics.median(cpus[label]):7.3f}"
        )
        if label.startswith("mowerwatch"):
            worst = max(worst, median[label])
    verdict = "OK" if worst <= args.target_s else "ABOVE TARGET"
    print(f"slowest mowerwatch case: {worst:.3f} s (target {args.target_s:.2f} s): {verdict}")
    return 0 if worst <= args.target_s else 1


if __name__ == "__main__":
    sys.exit(main())
