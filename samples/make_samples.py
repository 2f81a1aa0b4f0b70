"""Regenerate the committed sample logs in this folder (deterministic: same bytes each run).

Run from the repository root::

    python samples/make_samples.py

Writes short logs covering the fault cases, each with its ``.truth.json`` sidecar. The
Quick start replays ``lift_front_driving.bag`` (ROS1, uncompressed, default layout); the
other bags use LZ4 chunk compression to stay small; one log is ROS2 MCAP.

The seeds were not picked for a good detector result: each is simply 1..6 in order. Random
streams are keyed by (seed, scenario) (``mowerwatch/sim/seeding.py``); since that change
``mowerwatch replay samples/lift_front_driving.bag`` (seed 1) raises one lift_front alarm
(9.11-14.50 s) overlapping the truth event (8.75-11.40 s).
"""

from __future__ import annotations

from pathlib import Path

from mowerwatch.sim.core import LOG_EPOCH_NS
from mowerwatch.sim.writer import write_log

HERE = Path(__file__).resolve().parent

# (file, scenario, duration s, seed, compression)
SAMPLES: list[tuple[str, str, float, int, str | None]] = [
    ("lift_front_driving.bag", "lift_front_driving", 25.0, 1, None),
    ("lift_back_driving.mcap", "lift_back_driving", 12.0, 2, None),
    ("lift_whole_standing.bag", "lift_whole_standing", 20.0, 3, "lz4"),
    ("lift_side_driving.bag", "lift_side_driving", 20.0, 4, "lz4"),
    ("collision_driving.bag", "collision_driving", 20.0, 5, "lz4"),
    ("wheel_slip_driving.bag", "wheel_slip_driving", 20.0, 6, "lz4"),
]


def main() -> None:
    """Write every sample, replacing old files, and print their sizes."""
    total = 0
    for name, scenario, duration_s, seed, compression in SAMPLES:
        path = HERE / name
        summary = write_log(
            path, scenario, duration_s, seed, overwrite=True, compression=compression
        )
        size = path.stat().st_size
        total += size
        events = ", ".join(
            f"{e.kind} {e.size:g} {e.size_unit} @ {(e.start_ns - LOG_EPOCH_NS) / 1e9:.1f} s"
            for e in summary.truth
        )
        print(f"{name:28s} {size / 1e6:5.2f} MB  {events}")
    print(f"total {total / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
