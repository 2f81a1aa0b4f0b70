"""Detection figures of the standstill and static pitch-current detectors on simulator logs.

Not a test: prints, per fault case, events detected, label-correct, detection delay, and
false alarms on fault-free logs, with both detectors calibrated on fault-free logs of other
seeds. Run from the repository root::

    .venv/bin/python -m tests.detectors.measure --seeds 5 --calibrate-on mixed,slopes

Matching (as in :mod:`tests.detectors.detkit`): an event is detected by the first alarm
onset in [start - 0.1 s, end + 1 s]; it is label-correct when an onset in that window has
the event's label; a false alarm is an alarm episode (intervals merged over gaps < 0.5 s)
starting outside every event window.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np

from mowerwatch.calibration import calibrate_logs
from mowerwatch.detectors.base import Detector
from mowerwatch.detectors.pitch_current import PitchCurrentStatic
from mowerwatch.detectors.standstill import Standstill
from tests.detectors.detkit import NS, detections, false_onsets, intervals, run, sim_log

CASES = ("lift_front", "lift_back", "lift_whole", "lift_side", "collision", "wheel_slip")
FAULT_FREE = ("mixed", "slopes", "flat", "rough", "bumps", "turns", "standing")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3, help="seeds per scenario (from 20)")
    ap.add_argument("--duration", type=float, default=120.0, help="seconds per log")
    ap.add_argument("--calibrate-on", default="mixed,slopes", help="fault-free terrains")
    ap.add_argument("--settings", default="{}", help='JSON {"standstill": {...}, ...}')
    args = ap.parse_args()
    settings: dict[str, dict[str, Any]] = json.loads(args.settings)
    terrains = args.calibrate_on.split(",")
    cal = calibrate_logs(
        [sim_log(f"fault_free_{k}", 240.0, 101 + i)[0] for i, k in enumerate(terrains)],
        detectors=["pitch_current_static", "standstill"],
    )
    print(f"calibrated on fault_free_{{{args.calibrate_on}}} (4 min each, seeds 101+)")
    seeds = range(20, 20 + args.seeds)

    def make(name: str) -> Detector:
        kw = settings.get(name, {})
        if name == "standstill":
            return Standstill(calibration=cal["standstill"], **kw)
        return PitchCurrentStatic(calibration=cal["pitch_current_static"], **kw)

    for name, mode in (("standstill", "standing"), ("pitch_current_static", "driving")):
        print(f"\n{name} ({mode} cases) {settings.get(name, {})}")
        print(f"  {'case':12s} {'detected':>9s} {'label ok':>9s} {'delay median':>13s} {'max':>6s}")
        for kind in CASES:
            n = hit_n = label_n = 0
            delays: list[float] = []
            for s in seeds:
                data, truth, _ = sim_log(f"{kind}_{mode}", args.duration, s)
                out = run(make(name), data)
                ivs = intervals(out)
                for e, hit in detections(out, truth):
                    n += 1
                    if hit is None:
                        continue
                    hit_n += 1
                    delays.append((hit.start_ns - e.start_ns) / NS)
                    lo, hi = e.start_ns - NS // 10, e.end_ns + NS
                    label_n += any(iv.fault == kind for iv in ivs if lo <= iv.start_ns <= hi)
            d = np.array(delays) if delays else np.array([np.nan])
            print(
                f"  {kind:12s} {hit_n:>4d}/{n:<4d} {label_n:>4d}/{n:<4d} "
                f"{np.median(d):>11.2f} s {np.max(d):>5.2f} s"
            )
        total, hours = 0, 0.0
        for terrain in FAULT_FREE:
            fa = 0
            for s in seeds:
                data, truth, _ = sim_log(f"fault_free_{terrain}", args.duration, s)
                fa += len(false_onsets(run(make(name), data), truth))
            h = len(seeds) * args.duration / 3600.0
            total, hours = total + fa, hours + h
            print(f"  fault_free_{terrain:9s} {fa:3d} false alarms in {h * 60:.0f} min")
        print(f"  all fault-free: {total} false alarms in {hours:.2f} h = {total / hours:.1f}/h")


if __name__ == "__main__":
    main()
