"""Data gaps: what lost messages do to the detectors, with and without the restart after a gap.

Run (not in CI; a few minutes on 2 cores)::

    .venv/bin/python benchmarks/bench_gaps.py [--config mower.toml] [--workers 2]

A log nobody here wrote loses messages: a recorder that fell behind, a bridge that dropped,
a Foxglove server that sheds the oldest messages of a slow client. This script takes the
``mowing_tune`` suite's logs straight from the simulator (fault logs, seeds 50+, 150 s, every
case on every terrain; fault-free mowing, seeds 300+, 10 min per terrain), cuts holes in them
and replays them through calibrated detectors twice, side by side: with the engine's restart
after a gap (:mod:`mowerwatch.engine.step`, ``--restart-gap`` s) and without it.

Holes (:class:`mowerwatch.sim.holes.HoledSource`): blocks of ``L`` s (``--lengths``) at
exponential intervals of mean ``--every`` s (seeded by the log's seed, the same for both runs),
in the IMU alone (``imu``) or in every topic (``all``: a recorder pause). For each, it prints
the combined decision's events detected (within the evaluation's window), its false alarms
(in the fault-free time of all logs), and the share of fault-free time in which
``odometry_kf`` could not decide (blind).

Calibration: ``--config`` (e.g. the ``mowing`` suite's ``mower.toml``), else fitted here on
10 minutes of fault-free mowing per terrain (seeds 100+, as the suites).

``--suite-dir DIR --profile P --config C`` replays a written suite instead (its ``mowing_*``
fault logs and its held-out fault-free logs, seeds 200+), e.g. the ``mowing`` suite in the
``raw-imu`` layout, whose attitude is estimated across the holes.
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from mowerwatch.engine.step import RESTART_GAP_S
from mowerwatch.sim.suites import (
    HELD_OUT_SEEDS_FROM,
    MOWING_TERRAINS,
    MOWING_TUNE_HELD_OUT_FROM,
    MOWING_TUNE_SEEDS_FROM,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_quiet_hours import calibrate

FAULT_S = 150.0
FREE_S = 600.0


def run_one(job: tuple[Any, ...]) -> dict[str, Any]:
    """Replay one log ``(log, config, holes, restart_gap_ns)`` with ``log`` either a simulated
    one ``(scenario, terrain, seed, duration_s)`` or a file ``(path, profile)`` (holes:
    ``(groups, length_s, every_s)`` or None)."""
    from mowerwatch.evaluation.matching import score_log
    from mowerwatch.evaluation.runs import RunSpec, build_detectors, run_source
    from mowerwatch.signals import Group
    from mowerwatch.sim.holes import HoledSource, random_holes
    from mowerwatch.sim.source import SimSource
    from mowerwatch.sources.mounting import apply_config_mount
    from mowerwatch.sources.rosbag_source import open_log

    log, config, holes, restart_gap_ns = job
    truth_path: Path | None = None
    if len(log) == 2:  # a file: its truth sidecar, the config's mounting
        truth_path = Path(log[0])
        base: Any = open_log(truth_path, log[1])
        apply_config_mount(base, config)
        seed = int(truth_path.stem.rsplit("_s", 1)[1])
    else:
        scenario, terrain, seed, duration_s = log
        base = SimSource(scenario, duration_s, seed, terrain=terrain)
    src: Any = base
    if holes is not None:
        groups, length_s, every_s = holes
        spans = random_holes(length_s, every_s, 3600.0, seed)
        src = HoledSource(base, [Group(g) for g in groups], spans)
    detectors, skipped = build_detectors(src.available, RunSpec(config=config), base)
    run = run_source(
        src,
        detectors,
        skipped=skipped,
        require_truth=False,
        truth_path=truth_path,
        restart_gap_ns=restart_gap_ns,
    )
    score = score_log(run.combined, run.truth, run.t_start_ns, run.t_end_ns, driving=run.driving)
    kf = score_log(
        run.detector_alarms.get("odometry_kf", []),
        run.truth,
        run.t_start_ns,
        run.t_end_ns,
        blind=run.blind.get("odometry_kf"),
    )
    return {
        "events": len(score.matches),
        "detected": sum(m.detected for m in score.matches),
        "false_alarms": len(score.false_alarms),
        "fault_free_ns": score.fault_free_ns,
        "kf_blind_ns": kf.blind_ns or 0,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--config", type=Path, help="mower.toml to use instead of calibrating")
    ap.add_argument(
        "--suite-dir",
        type=Path,
        help="replay this suite's written logs (e.g. the mowing suite in another layout, "
        "with its --config) instead of simulating mowing_tune",
    )
    ap.add_argument("--profile", help="profile of the --suite-dir logs")
    ap.add_argument("--lengths", default="0.2,0.3,0.5,1.0", help="hole lengths, s")
    ap.add_argument("--groups", default="imu,all", help="imu and/or all")
    ap.add_argument("--every", type=float, default=60.0, help="mean interval of holes, s")
    ap.add_argument(
        "--restart-gap", type=float, default=RESTART_GAP_S, help="restart gap, s (the engine's)"
    )
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    from mowerwatch.config import load_config
    from mowerwatch.sim.scenarios import FAULT_CASES

    t0 = time.perf_counter()
    config = load_config(args.config) if args.config else calibrate(list(MOWING_TERRAINS), 10.0)
    logs: list[tuple[Any, ...]]
    if args.suite_dir is not None:  # the fault logs and the held-out fault-free ones
        from mowerwatch.errors import MowerwatchError
        from mowerwatch.sources.profiles import get_profile

        try:
            get_profile(args.profile or "default")
        except MowerwatchError as err:
            print(f"ERROR: {err}", file=sys.stderr)
            return 2
        paths = sorted(args.suite_dir.glob("mowing_*.bag")) + [
            p
            for p in sorted(args.suite_dir.glob("fault_free_mowing_*.bag"))
            if int(p.stem.rsplit("_s", 1)[1]) >= HELD_OUT_SEEDS_FROM
        ]
        logs = [(str(p), args.profile) for p in paths]
        title = f"{args.suite_dir} ({len(logs)} logs)"
    else:
        logs = [
            (f"mowing_{kind.value}", terrain, MOWING_TUNE_SEEDS_FROM + i, FAULT_S)
            for kind in FAULT_CASES
            for i, terrain in enumerate(MOWING_TERRAINS)
        ] + [
            ("fault_free_mowing", terrain, MOWING_TUNE_HELD_OUT_FROM + i, FREE_S)
            for i, terrain in enumerate(MOWING_TERRAINS)
        ]
        title = "mowing_tune"
    variants: list[tuple[str, Any]] = [("none", None)]
    groups = {"imu": ("imu",), "all": ("imu", "wheels", "cmd")}
    for g in args.groups.split(","):
        for length in (float(x) for x in args.lengths.split(",")):
            variants.append((f"{g} {length:.2f} s", (groups[g], length, args.every)))
    restart_ns = round(args.restart_gap * 1e9)
    jobs = [
        (log, config, holes, gap)
        for _, holes in variants
        for gap in (restart_ns, None)
        for log in logs
    ]
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(run_one, jobs, chunksize=4))
    print(
        f"{title}, holes every {args.every:.0f} s on average; restart gap "
        f"{args.restart_gap:.2f} s: on / off"
    )
    print(f"{'holes':<12} {'detected':>17} {'false alarms':>14} {'odometry_kf blind':>20}")
    k = 0
    for name, _ in variants:
        row = []
        for _gap in ("on", "off"):
            part = results[k : k + len(logs)]
            k += len(logs)
            free_ns = sum(r["fault_free_ns"] for r in part)
            row.append(
                (
                    sum(r["detected"] for r in part),
                    sum(r["events"] for r in part),
                    sum(r["false_alarms"] for r in part),
                    100.0 * sum(r["kf_blind_ns"] for r in part) / free_ns,
                )
            )
        (d1, n, f1, b1), (d0, _, f0, b0) = row
        print(f"{name:<12} {d1:>4}/{n} / {d0:>4}/{n} {f1:>6} / {f0:<6} {b1:>8.2f} / {b0:.2f} %")
    print(f"({len(jobs)} replays in {time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
