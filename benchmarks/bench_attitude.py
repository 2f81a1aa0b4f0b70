"""Benchmark: attitude from raw IMU data, VQF against imufusion (Madgwick's Fusion AHRS).

Simulates fault-free mowing on slopes and bumps (seeded), throws away the IMU's own
quaternion and estimates the attitude from angular rate and specific force alone with

(a) ``vqf.VQF`` (6D, rest and motion gyro-bias estimation, ``updateBatch``),
(b) ``imufusion.Ahrs`` (NWU convention, gain 0.5, per-sample ``update_no_magnetometer``),

and prints, side by side in one run, the RMS and maximum error of pitch and roll against the
simulator's true attitude (after a 5 s start-up), the time per sample and the ratio. Run:

    .venv/bin/python benchmarks/bench_attitude.py [--seconds 600] [--seeds 3]
"""

from __future__ import annotations

import argparse
import time

import imufusion
import numpy as np
from vqf import VQF

from mowerwatch.signals import GROUP_FIELDS, Group
from mowerwatch.sim import simulate
from mowerwatch.sim.core import quat_to_pitch_roll

SCENARIOS = ("fault_free_slopes", "fault_free_bumps", "fault_free_mixed")


def run_vqf(gyr: np.ndarray, acc: np.ndarray, dt_s: float) -> np.ndarray:
    """(n, 4) w, x, y, z."""
    est = VQF(dt_s)
    out: np.ndarray = est.updateBatch(np.ascontiguousarray(gyr), np.ascontiguousarray(acc))[
        "quat6D"
    ]
    return out


def run_fusion(gyr: np.ndarray, acc: np.ndarray, dt_s: float) -> np.ndarray:
    """(n, 4) w, x, y, z; Fusion takes deg/s and g."""
    ahrs = imufusion.Ahrs()
    ahrs.set_settings(
        imufusion.AhrsSettings(
            sample_rate=1.0 / dt_s,
            convention=imufusion.CONVENTION_NWU,
            gain=0.5,
            gyroscope_range=2000.0,
            acceleration_rejection=10.0,
            magnetic_rejection=10.0,
            rejection_timeout=5.0,
        )
    )
    ahrs.set_sample_period(dt_s)
    g_deg = np.degrees(gyr)
    a_g = acc / 9.82
    out = np.empty((gyr.shape[0], 4))
    for k in range(gyr.shape[0]):
        ahrs.update_no_magnetometer(g_deg[k], a_g[k])
        out[k] = ahrs.get_quaternion()
    return out


def errors_deg(quat: np.ndarray, pitch: np.ndarray, roll: np.ndarray, skip: int) -> list[float]:
    """RMS pitch, max pitch, RMS roll, max roll errors, deg."""
    p, r = quat_to_pitch_roll(quat)
    ep = np.degrees(p - pitch)[skip:]
    er = np.degrees(r - roll)[skip:]
    return [
        float(np.sqrt(np.mean(ep**2))),
        float(np.abs(ep).max()),
        float(np.sqrt(np.mean(er**2))),
        float(np.abs(er).max()),
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=300.0)
    ap.add_argument("--seeds", type=int, default=2)
    args = ap.parse_args()
    cols = GROUP_FIELDS[Group.IMU]
    ia, ig, iq = cols.index("accel_x_m_s2"), cols.index("gyro_x_rad_s"), cols.index("quat_w")
    totals: dict[str, list[float]] = {"vqf": [0.0, 0.0], "imufusion": [0.0, 0.0]}
    print(
        f"{'scenario':<20} {'seed':>4} {'method':<10} {'pitch rms':>9} {'max':>6} "
        f"{'roll rms':>9} {'max':>6}   (deg)"
    )
    for name in SCENARIOS:
        for seed in range(args.seeds):
            res = simulate(name, args.seconds, seed=seed)
            imu = res.groups[Group.IMU]
            acc = imu.values[:, ia : ia + 3]
            gyr = imu.values[:, ig : ig + 3]
            dt_s = float(np.median(np.diff(imu.t_ns))) * 1e-9
            pitch, roll = res.states["pitch_rad"], res.states["roll_rad"]
            skip = int(5.0 / dt_s)
            rows = {"own filter": errors_deg(imu.values[:, iq : iq + 4], pitch, roll, skip)}
            for method, fn in (("vqf", run_vqf), ("imufusion", run_fusion)):
                t0 = time.perf_counter()
                q = fn(gyr, acc, dt_s)
                totals[method][0] += time.perf_counter() - t0
                totals[method][1] += q.shape[0]
                rows[method] = errors_deg(q, pitch, roll, skip)
            for method, e in rows.items():
                print(
                    f"{name:<20} {seed:>4} {method:<10} {e[0]:9.3f} {e[1]:6.2f} "
                    f"{e[2]:9.3f} {e[3]:6.2f}"
                )
    us = {m: 1e6 * t / n for m, (t, n) in totals.items()}
    print(
        f"time per sample: vqf {us['vqf']:.3f} us, imufusion {us['imufusion']:.3f} us, "
        f"ratio imufusion/vqf {us['imufusion'] / us['vqf']:.1f}"
    )


if __name__ == "__main__":
    main()
