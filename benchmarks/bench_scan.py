#!/usr/bin/env python3
"""Benchmark: ``mowerwatch scan`` of a fleet folder with 1 and with 2 worker processes.

Simulates ``--logs`` labelled logs of ``--minutes`` each (default 40 x 10 min, a mix of
fault-free and fault scenarios, lz4 ROS1 bags) into a temporary folder, then scans the
folder into a fresh index with each worker count in turn, through the same library call as
``mowerwatch scan --jobs N`` (process pool, pool start-up included). Prints, per run:

* wall seconds and hours of log per wall hour (total and per worker process), and hours of
  log per CPU hour of the workers (the index's ``cpu_s``: what a core gives when it is free,
  which on a shared machine the wall figure is not);
* per-worker peak RSS (from the index's ``worker_max_rss_mib``: after the worker's first log
  and after its last; flat memory means last / first ~ 1);
* the index size on disk;

and the speed-up of 2 workers over 1, side by side in one run, plus what 100 nodes would
give at the measured per-core rate. The machine's load average is printed: on a shared
machine the speed-up is bounded by the cores actually free.

    python benchmarks/bench_scan.py [--logs 40] [--minutes 10] [--workers 1,2] [--keep DIR]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

from mowerwatch.apps import scan as app_scan
from mowerwatch.sim.writer import write_log

SCENARIOS = (
    "fault_free_mixed",
    "lift_front_driving",
    "collision_driving",
    "fault_free_rough",
    "wheel_slip_driving",
    "lift_side_standing",
    "fault_free_slopes",
    "lift_whole_driving",
)


def make_logs(folder: Path, n: int, minutes: float) -> float:
    """Write ``n`` simulated logs; return the seconds it took."""
    t0 = time.perf_counter()
    for i in range(n):
        scenario = SCENARIOS[i % len(SCENARIOS)]
        path = folder / f"{i:03d}_{scenario}.bag"
        if not path.exists():
            write_log(path, scenario, minutes * 60.0, seed=100 + i, compression="lz4")
    return time.perf_counter() - t0


def du_bytes(folder: Path) -> int:
    """Bytes of every file under ``folder``."""
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


def run(logs: Path, workers: int, index: Path) -> dict[str, float]:
    """Scan ``logs`` into ``index`` with ``workers`` processes; return the figures."""
    shutil.rmtree(index, ignore_errors=True)
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    with app_scan.open_executor("process", workers) as ex:
        stats = app_scan.scan([logs], index, ex)
    wall = time.perf_counter() - t0
    assert stats.failed == 0 and not stats.lost, (stats.failed, stats.lost)
    log_rows, alarms = app_scan.read_index(index)
    per_worker: dict[str, list[tuple[int, float]]] = {}
    for r in log_rows.to_pylist():
        t = int(r["scanned_at"].timestamp() * 1e6)
        per_worker.setdefault(r["worker"], []).append((t, r["worker_max_rss_mib"]))
    firsts, lasts = [], []
    for seq in per_worker.values():
        seq.sort()
        firsts.append(seq[0][1])
        lasts.append(seq[-1][1])
    log_h = stats.log_s / 3600.0
    cpu_h = sum(log_rows["cpu_s"].to_pylist()) / 3600.0
    return {
        "workers": workers,
        "logs": stats.ok,
        "log_h": log_h,
        "wall_s": wall,
        "log_h_per_h": log_h / (wall / 3600.0),
        "log_h_per_h_per_worker": log_h / (wall / 3600.0) / workers,
        "log_h_per_cpu_h": log_h / cpu_h,
        "rss_first_mib": max(firsts),
        "rss_last_mib": max(lasts),
        "rss_growth": max(b / a for a, b in zip(firsts, lasts, strict=True)),
        "index_kib": du_bytes(index) / 1024.0,
        "alarms": alarms.num_rows,
        "load_before": load0,
        "load_after": os.getloadavg()[0],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", type=int, default=40)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    ap.add_argument("--keep", type=Path, help="keep (and reuse) the simulated logs here")
    args = ap.parse_args()
    workers = [int(w) for w in args.workers.split(",")]

    tmp = Path(tempfile.mkdtemp(prefix="mowerwatch-bench-scan-"))
    logs = args.keep or (tmp / "logs")
    logs.mkdir(parents=True, exist_ok=True)
    try:
        gen_s = make_logs(logs, args.logs, args.minutes)
        print(
            f"{args.logs} logs x {args.minutes:g} min simulated in {gen_s:.1f} s "
            f"({du_bytes(logs) / 2**20:.0f} MiB) -> {logs}"
        )
        print(f"cores: {os.cpu_count()}, load average now: {os.getloadavg()[0]:.1f}")
        results = [run(logs, w, tmp / f"index-{w}") for w in workers]
        head = (
            f"{'workers':>7} {'wall s':>8} {'log h':>6} {'log h/h':>8} {'per worker':>10} "
            f"{'per CPU h':>9} "
            f"{'RSS first':>9} {'RSS last':>8} {'growth':>6} {'index KiB':>9} {'alarms':>6} "
            f"{'load':>9}"
        )
        print(head)
        for r in results:
            print(
                f"{r['workers']:>7.0f} {r['wall_s']:>8.1f} {r['log_h']:>6.2f} "
                f"{r['log_h_per_h']:>8.0f} {r['log_h_per_h_per_worker']:>10.0f} "
                f"{r['log_h_per_cpu_h']:>9.0f} "
                f"{r['rss_first_mib']:>8.0f}M {r['rss_last_mib']:>7.0f}M "
                f"{r['rss_growth']:>6.2f} {r['index_kib']:>9.0f} {r['alarms']:>6.0f} "
                f"{r['load_before']:>4.1f}-{r['load_after']:<4.1f}"
            )
        base = results[0]
        for r in results[1:]:
            print(
                f"speed-up {r['workers']:.0f} vs {base['workers']:.0f} worker(s): "
                f"{base['wall_s'] / r['wall_s']:.2f}x"
            )
        alarms = {r["alarms"] for r in results}
        print(f"same alarms in every run: {len(alarms) == 1} ({sorted(alarms)})")
        cores = os.cpu_count() or 1
        wall_core = base["log_h_per_h_per_worker"]
        cpu_core = sum(r["log_h_per_cpu_h"] for r in results) / len(results)
        print(
            f"per core: {wall_core:.0f} h of log per wall hour with 1 worker at this load; "
            f"{cpu_core:.0f} h of log per CPU hour (what a free core gives)"
        )
        print(
            f"100 nodes x {cores} cores: {wall_core * 100 * cores:,.0f} h/h at the wall figure, "
            f"{cpu_core * 100 * cores:,.0f} h/h at the CPU figure"
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
