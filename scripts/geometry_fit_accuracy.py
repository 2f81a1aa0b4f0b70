"""Accuracy of the geometry fit on the simulator: estimate - truth over seeds.

    .venv/bin/python scripts/geometry_fit_accuracy.py [SCENARIO] [SECONDS] [SEEDS] [NAME=VALUE ...]

e.g. ``scripts/geometry_fit_accuracy.py fault_free_mowing 600 6 imu_offset_x_m=0.1
wheel_radius_m=0.15``. Prints per seed the fitted radius, track and lever arm with their
standard errors, then the largest relative (radius, track) and absolute (lever arm) errors,
and the spread over seeds beside the mean reported stderr (are the stderrs honest?).
"""

from __future__ import annotations

import sys

import numpy as np

from mowerwatch.geometry_fit import fit_geometry
from mowerwatch.sim import MowerParams, simulate


def main(argv: list[str]) -> None:
    scenario = argv[0] if argv else "fault_free_mowing"
    seconds = float(argv[1]) if len(argv) > 1 else 600.0
    n_seeds = int(argv[2]) if len(argv) > 2 else 6
    overrides = {k: float(v) for k, v in (a.split("=", 1) for a in argv[3:])}
    truth = MowerParams().with_overrides(**overrides)
    true = {
        "wheel_radius_m": truth.wheel_radius_m,
        "track_width_m": truth.track_width_m,
        "imu_offset_x_m": getattr(truth, "imu_offset_x_m", 0.0),
        "imu_offset_y_m": getattr(truth, "imu_offset_y_m", 0.0),
    }
    rows: dict[str, list[tuple[float, float]]] = {k: [] for k in true}
    for seed in range(1, n_seeds + 1):
        fit = fit_geometry([simulate(scenario, seconds, seed=seed, **overrides).groups])
        line = [f"seed {seed}: tau {fit.tau_s:.3g} s ({fit.filter_frame})"]
        for key in true:
            e = fit.estimates[key]
            rows[key].append((e.value, e.stderr))
            line.append(f"{key} {e.value:.4f} ± {e.stderr:.4f}{'' if e.kept else ' (not kept)'}")
        print("; ".join(line))
    for key, t in true.items():
        v = np.array([r[0] for r in rows[key]])
        se = np.array([r[1] for r in rows[key]])
        if key.startswith("imu_offset"):
            err = f"largest |error| {np.max(np.abs(v - t)) * 100:.2f} cm"
        else:
            err = f"errors {100 * (v.min() - t) / t:+.2f} .. {100 * (v.max() - t) / t:+.2f} %"
        print(
            f"{key}: truth {t:.4f}; {err}; spread over seeds {np.std(v):.4f}, "
            f"mean stderr {np.mean(se):.4f}"
        )


if __name__ == "__main__":
    main(sys.argv[1:])
