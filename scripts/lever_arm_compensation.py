"""False alarms and thresholds of ``odometry_kf`` with the IMU on the axle, 10 cm ahead, and
10 cm ahead compensated (``[mower] imu_offset_x_m = 0.1``), each calibrated on its own
fault-free logs (2 x 5 min) and replayed on 4 others (5 min each), per scenario.

    .venv/bin/python scripts/lever_arm_compensation.py [SCENARIO ...]

Prints the alarm intervals, the mean ``vy`` residual spread and the calibrated driving peaks
(which set the thresholds: a larger peak is a less sensitive detector).
"""

from __future__ import annotations

import sys

import numpy as np

from mowerwatch.alarms import intervals_from_codes
from mowerwatch.detectors.base import CalibrationData
from mowerwatch.detectors.common import MowerGeometry
from mowerwatch.detectors.odometry import OdometryKalmanDetector, whole_log_batch
from mowerwatch.sim import simulate


def main(scenarios: list[str]) -> None:
    on_axle, ahead = MowerGeometry(), MowerGeometry(imu_offset_x_m=0.1)
    cases = {"axle": (0.0, on_axle), "ahead": (0.1, on_axle), "compensated": (0.1, ahead)}
    for scen in scenarios or ["fault_free_turns", "fault_free_mowing"]:
        logs = {
            x: [dict(simulate(scen, 300.0, seed=s, imu_offset_x_m=x).groups) for s in (11, 12)]
            for x in (0.0, 0.1)
        }
        cals = {
            name: OdometryKalmanDetector.fit(CalibrationData(logs[x], geometry=geo))
            for name, (x, geo) in cases.items()
        }
        alarms = dict.fromkeys(cases, 0)
        spread: dict[str, list[float]] = {name: [] for name in cases}
        for seed in (21, 22, 23, 24):
            test = {
                x: dict(simulate(scen, 300.0, seed=seed, imu_offset_x_m=x).groups)
                for x in (0.0, 0.1)
            }
            for name, (x, geo) in cases.items():
                det = OdometryKalmanDetector(calibration=cals[name], geometry=geo)
                out = det.update(whole_log_batch(test[x]))
                alarms[name] += len(intervals_from_codes(out.t_ns, out.fault_code))
                spread[name].append(float(np.nanstd(out.residuals["vy_m_s"])))
        for name in cases:
            peaks = {
                c: round(float(cals[name][f"{c}_driving_peak"]), 4) for c in ("vx", "vy", "dz")
            }
            print(
                f"{scen} {name:>11}: {alarms[name]} alarms, vy sigma "
                f"{np.mean(spread[name]):.4f} m/s, driving peaks {peaks}"
            )


if __name__ == "__main__":
    main(sys.argv[1:])
