"""Check: the 12 cases on OpenMower-layout logs of a mower model the defaults were not made for.

Simulates a heavier mower (``--mass``, default 13 kg against the reference 11 kg), writes
every run in OpenMower's layout (raw ``ll/imu/data_raw`` without orientation, two
``mower_msgs/ESCStatus`` topics with int16 rpm and current, ``cmd_vel``), calibrates on its
own fault-free log (``fault_free_mixed``, 600 s) with the ``openmower`` profile, then replays
the 12 fault cases (6 faults, standing and driving) and prints per case whether a combined
alarm overlaps the ground-truth event (up to 2 s after its end), the number of alarms, how
many of them overlap no event (false), and their labels. ``--layout default`` runs the same
on the simulator's own default layout (IMU with orientation, JointState) for comparison,
``--layout raw-imu`` on the default layout without the IMU's orientation (attitude
estimated, ESC data not involved).
On the OpenMower layout the attitude comes from :mod:`mowerwatch.sources.attitude` (the
layout has none). The logs are written by ``mowerwatch simulate --layout``
(:mod:`mowerwatch.sim.layouts`). Run:

    .venv/bin/python scripts/check_openmower_layout.py [--mass 13] [--seed 21] [--out DIR]
        [--layout openmower|default|raw-imu]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mowerwatch.calibration import calibrate, write_calibration
from mowerwatch.config import load_config
from mowerwatch.engine.replay import replay
from mowerwatch.engine.setup import make_detectors
from mowerwatch.sim import simulate
from mowerwatch.sim.layouts import LAYOUTS, get_layout
from mowerwatch.sim.writer import write_log
from mowerwatch.sources.rosbag_source import open_log

FAULTS = ("lift_front", "lift_back", "lift_whole", "lift_side", "collision", "wheel_slip")
LATE_NS = 2_000_000_000


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mass", type=float, default=13.0)
    ap.add_argument("--seed", type=int, default=21)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--layout", choices=LAYOUTS, default="openmower")
    args = ap.parse_args()
    profile = get_layout(args.layout).profile

    def write(path: Path, scenario: str, seconds: float, seed: int) -> Path:
        write_log(
            path, scenario, seconds, seed, overwrite=True, layout=args.layout, mass_kg=args.mass
        )
        return path

    out = args.out or Path(tempfile.mkdtemp(prefix="mw_openmower_"))
    out.mkdir(parents=True, exist_ok=True)
    ff = write(out / "fault_free.bag", "fault_free_mixed", 600.0, 11)
    doc = calibrate([ff], profile, args.mass, strict=False)
    write_calibration(out / "mower.toml", doc)
    cfg = load_config(out / "mower.toml")
    print(f"calibrated on {ff.name}: {', '.join(k for k in doc if k != 'meta')}")
    for why in doc["meta"].get("not_calibrated", []):
        print(f"  not calibrated: {why}")
    found = 0
    n_false = 0
    for mode in ("driving", "standing"):
        for fault in FAULTS:
            name = f"{fault}_{mode}"
            res = simulate(name, 40.0, seed=args.seed, mass_kg=args.mass)
            src = open_log(write(out / f"{name}.bag", name, 40.0, args.seed), profile)
            dets, skipped = make_detectors(src.available, cfg)
            result = replay(src, dets, None, skipped=skipped)
            hit = any(
                a.start_ns <= e.end_ns + LATE_NS and a.end_ns >= e.start_ns
                for a in result.alarms
                for e in res.truth
            )
            false = sum(
                not any(
                    a.start_ns <= e.end_ns + LATE_NS and a.end_ns >= e.start_ns for e in res.truth
                )
                for a in result.alarms
            )
            found += hit
            n_false += false
            labels = ", ".join(a.fault for a in result.alarms[:5])
            print(
                f"{name:22s} {'DETECTED' if hit else 'missed  '} alarms={len(result.alarms):2d} "
                f"false={false} [{labels}] skipped={sorted(skipped) or '-'}"
            )
    print(
        f"{args.layout} layout: detected {found} of 12 cases, {n_false} false alarm(s) in "
        f"12 x 40 s (mass {args.mass} kg, seed {args.seed}; logs in {out})"
    )


if __name__ == "__main__":
    main()
