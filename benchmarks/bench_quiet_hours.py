"""False alarms over many quiet hours: fault-free mowing with turns on every terrain.

Run (not in CI; ~30 simulated hours, several minutes on 2 cores)::

    .venv/bin/python benchmarks/bench_quiet_hours.py [--hours-per-terrain 6] [--workers 2]

1. Calibrates every detector (:func:`mowerwatch.calibration.calibrate_logs`, as
   ``mowerwatch calibrate`` does) on separate fault-free logs: ``fault_free_mowing`` for
   ``--calibration-min`` minutes on each terrain (seeds 100+, as the ``mowing`` suite).
2. Simulates ``--hours-per-terrain`` hours of ``fault_free_mowing`` (short legs, turns on the
   spot, arcs, standing pauses) on each terrain in 1-hour logs with seeds 1000+ (used nowhere
   else; ``--seed-base 5000`` gives separate hours to tune on) and replays each through the
   calibrated detectors, in a process pool
   (:class:`concurrent.futures.ProcessPoolExecutor`), straight from the simulator
   (:class:`mowerwatch.sim.source.SimSource`, the same samples a written log gives).
3. Prints false alarms (alarm episodes merged within 0.5 s, as ``mowerwatch evaluate``) per
   hour per terrain and per detector, and per situation at the alarm's onset (turning on the
   spot, arc, straight, standing, and within 3 s after a stop command), with ``--json`` the
   same as a file.

``--layout raw-imu|openmower`` writes every log (calibration and quiet hours) in that topic
layout (``mowerwatch simulate --layout``) and reads it back with the layout's profile, so the
attitude is estimated and (OpenMower) the wheels come from int16 ESC rpm.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from mowerwatch.sim.suites import CALIBRATION_SEEDS_FROM, MOWING_TERRAINS

SCENARIO = "fault_free_mowing"
COMBINED = "combined"
SITUATIONS = ("after_stop", "turn", "arc", "straight", "standing")


def _situation(plan: Any, t_s: float) -> str:
    """What the mower was commanded to do at ``t_s`` (``after_stop``: the last command
    change before ``t_s``, at most 3 s earlier, took the forward speed to zero)."""
    c = plan.cmd_at(t_s)
    if c.linear_m_s == 0.0:
        for prev, cur in zip(plan.cmd, plan.cmd[1:], strict=False):
            if cur.t0_s <= t_s < cur.t0_s + 3.0 and prev.linear_m_s > 0.0 and cur.linear_m_s == 0:
                return "after_stop"
        return "turn" if c.angular_rad_s != 0.0 else "standing"
    return "arc" if c.angular_rad_s != 0.0 else "straight"


@contextmanager
def layout_source(
    terrain: str, seed: int, duration_s: float, layout: str
) -> Iterator[tuple[Any, Any]]:
    """``(source, plan)`` of one fault-free log: straight from the simulator for the
    ``default`` layout, else written in ``layout`` (``mowerwatch simulate --layout``) to a
    temporary file and read back with the layout's profile (removed afterwards)."""
    from mowerwatch.sim.layouts import get_layout
    from mowerwatch.sim.source import SimSource
    from mowerwatch.sim.writer import write_log
    from mowerwatch.sources.rosbag_source import open_log

    sim = SimSource(SCENARIO, duration_s, seed, terrain=terrain)
    if layout == "default":
        yield sim, sim.plan
        return
    with tempfile.TemporaryDirectory(prefix="quiet-") as tmp:
        path = Path(tmp) / f"{SCENARIO}_{terrain}_s{seed}.bag"
        write_log(path, SCENARIO, duration_s, seed, terrain=terrain, layout=layout)
        yield open_log(path, get_layout(layout).profile), sim.plan


def calibrate(terrains: list[str], minutes: float, layout: str = "default") -> dict[str, Any]:
    """Detector tables fitted on ``minutes`` of fault-free mowing per terrain (in
    ``layout``)."""
    from mowerwatch.calibration import calibrate_logs
    from mowerwatch.engine.replay import collect

    logs = []
    for i, t in enumerate(terrains):
        with layout_source(t, CALIBRATION_SEEDS_FROM + i, 60.0 * minutes, layout) as (src, _):
            logs.append(collect(src))
    return calibrate_logs(logs, names=[f"{SCENARIO}/{t}" for t in terrains], strict=False)


def with_setting(config: dict[str, Any], item: str) -> dict[str, Any]:
    """``config`` with one ``DETECTOR.KEY=VALUE`` setting (VALUE parsed as TOML) in
    DETECTOR's table; exits with one ``ERROR:`` line for a malformed item or a bad setting."""
    from mowerwatch.config import parse_setting
    from mowerwatch.errors import ConfigError

    try:
        name, key, value = parse_setting(item)
    except ConfigError as err:
        print(f"ERROR: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    return {**config, name: {**config.get(name, {}), key: value}}


def run_one(job: tuple[Any, ...]) -> dict[str, Any]:
    """Replay one held-out log ``(terrain, seed, duration_s, config[, layout])``; false
    alarms per detector with their situations."""
    from mowerwatch.evaluation.matching import score_log
    from mowerwatch.evaluation.runs import RunSpec, build_detectors, run_source

    terrain, seed, duration_s, config, *rest = job
    layout = rest[0] if rest else "default"
    t0 = time.perf_counter()
    with layout_source(terrain, seed, duration_s, layout) as (src, plan):
        detectors, skipped = build_detectors(src.available, RunSpec(config=config))
        run = run_source(src, detectors, skipped=skipped, require_truth=False)
    out: dict[str, Any] = {
        "terrain": terrain,
        "seed": seed,
        "hours": (run.t_end_ns - run.t_start_ns) / 3.6e12,
        "wall_s": time.perf_counter() - t0,
        "false_alarms": {},
        "situations": {},
    }
    for name, alarms in [*run.detector_alarms.items(), (COMBINED, run.combined)]:
        score = score_log(alarms, [], run.t_start_ns, run.t_end_ns, driving=run.driving)
        out["false_alarms"][name] = len(score.false_alarms)
        out["situations"][name] = dict(
            Counter(
                _situation(plan, (fa.start_ns - run.t_start_ns) * 1e-9) for fa in score.false_alarms
            )
        )
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--hours-per-terrain", type=int, default=6)
    ap.add_argument("--log-hours", type=float, default=1.0, help="length of one log, h")
    ap.add_argument("--calibration-min", type=float, default=10.0)
    ap.add_argument("--terrain", action="append", help="terrain (repeatable); default: all five")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", help="write the figures here")
    ap.add_argument(
        "--seed-base",
        type=int,
        default=1000,
        help="first seed of the quiet hours (default 1000: the test hours; 5000+: tuning hours)",
    )
    ap.add_argument(
        "--layout",
        default="default",
        help="topic layout of the logs (default, raw-imu, openmower): written, then read back "
        "with the layout's profile (default: straight from the simulator)",
    )
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="DETECTOR.KEY=VALUE",
        help="a detector setting over the calibrated tables (repeatable; VALUE in TOML), e.g. "
        "pitch_current_static.in_combined=true",
    )
    args = ap.parse_args()
    terrains = list(args.terrain or MOWING_TERRAINS)

    t0 = time.perf_counter()
    config = calibrate(terrains, args.calibration_min, args.layout)
    for item in args.set:
        config = with_setting(config, item)
    print(
        f"calibrated {', '.join(sorted(config))} on {args.calibration_min:g} min per terrain "
        f"in {time.perf_counter() - t0:.0f} s",
        flush=True,
    )
    n_logs = max(1, round(args.hours_per_terrain / args.log_hours))
    jobs = [
        (t, args.seed_base + 100 * i + k, 3600.0 * args.log_hours, config, args.layout)
        for i, t in enumerate(terrains)
        for k in range(n_logs)
    ]
    results: list[dict[str, Any]] = []
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        for r in pool.map(run_one, jobs):
            results.append(r)
            print(
                f"  {r['terrain']:12s} seed {r['seed']}: {r['hours']:.2f} h in "
                f"{r['wall_s']:.0f} s, combined {r['false_alarms'][COMBINED]} false alarms",
                flush=True,
            )
    wall = time.perf_counter() - t0

    names = [*sorted({n for r in results for n in r["false_alarms"]} - {COMBINED}), COMBINED]
    hours = {t: sum(r["hours"] for r in results if r["terrain"] == t) for t in terrains}
    total_h = sum(hours.values())
    table: dict[str, dict[str, int]] = {t: Counter() for t in [*terrains, "all"]}
    where: dict[str, Counter[str]] = {n: Counter() for n in names}
    for r in results:
        for n, k in r["false_alarms"].items():
            table[r["terrain"]][n] += k
            table["all"][n] += k
        for n, c in r["situations"].items():
            where[n].update(c)
    hours["all"] = total_h

    print(
        f"\n{total_h:.1f} fault-free hours of {SCENARIO} ({len(results)} logs) in {wall:.0f} s wall"
    )
    print("false alarms per hour (count in brackets):")
    head = f"| terrain | hours | {' | '.join(names)} |"
    print(head)
    print("|" + "---|" * (len(names) + 2))
    for t in [*terrains, "all"]:
        cells = [f"{table[t][n] / hours[t]:.2f} ({table[t][n]})" for n in names]
        print(f"| {t} | {hours[t]:.1f} | {' | '.join(cells)} |")
    print("\nfalse alarms by situation at onset:")
    print(f"| detector | {' | '.join(SITUATIONS)} |")
    print("|" + "---|" * (len(SITUATIONS) + 1))
    for n in names:
        print(f"| {n} | {' | '.join(str(where[n][s]) for s in SITUATIONS)} |")
    if args.json:
        doc = {
            "hours": hours,
            "false_alarms": table,
            "situations": where,
            "logs": results,
            "command": " ".join(sys.argv),
            "layout": args.layout,
        }
        with open(args.json, "w") as fh:
            json.dump(doc, fh, indent=2, default=dict)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
