"""Attitude from raw IMU data, and a check of the IMU's mounting.

Several detectors need the orientation (``imu.quat_*``) to remove gravity. Many IMU drivers
publish none (OpenMower's ``ll/imu/data_raw``, REP-145 ``orientation_covariance[0] == -1``) or
a placeholder (a constant identity quaternion). :class:`AttitudeEstimator` then estimates it
from angular rate and specific force with VQF (D. Laidig, T. Seel, "VQF: Highly accurate IMU
orientation estimation with bias estimation and magnetic disturbance rejection", Information
Fusion 2023; PyPI ``vqf``), 6D (no magnetometer: the yaw is relative and drifts, roll and
pitch are absolute), with its rest and motion gyro-bias estimation.

Why VQF and not imufusion (Madgwick's Fusion): ``benchmarks/bench_attitude.py`` compares both
against the simulator's true attitude; their roll/pitch errors are of the same size (below
1 deg RMS on slopes, bumps and mixed mowing, each better on some scenarios) while VQF runs a
whole batch in compiled code (``updateBatch``) at about a fifth of imufusion's time per
sample, which needs a Python call per sample.

Causal and cut-invariant: the filter is one VQF object fed every IMU row once, in log order;
its state is carried from one chunk to the next, so the estimate does not depend on where the
log is cut (tested). VQF needs a fixed sample period: the median log-time step of the IMU
topic's first 200 messages, read before the replay starts.

Rule for "no usable orientation" (:func:`orientation_problem`): the profile maps none, the
first message says ``orientation_covariance[0] == -1``, or the first messages' quaternions
are not unit quaternions or are exactly constant (a live filter's output always moves with
the sensor noise; a constant one is a placeholder).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import cast

import numpy as np
from vqf import VQF

from mowerwatch.signals import GROUP_FIELDS, F64Array, Group

_COLS = GROUP_FIELDS[Group.IMU]
ACC = slice(_COLS.index("accel_x_m_s2"), _COLS.index("accel_x_m_s2") + 3)
GYR = slice(_COLS.index("gyro_x_rad_s"), _COLS.index("gyro_x_rad_s") + 3)
QUAT = slice(_COLS.index("quat_w"), _COLS.index("quat_w") + 4)

METHOD = "VQF 6D (vqf) from gyro_* and accel_*"
"""How the estimate is made, as shown by ``info``, the replay summary and the recording."""

CONSTANT_MIN_MESSAGES = 10
"""A quaternion is called constant only when at least this many first messages agree."""


def orientation_problem(quats: Sequence[Sequence[float]]) -> str:
    """Why the first messages' quaternions (w, x, y, z) are no usable orientation, or ``""``.

    Not unit (norm off by more than 0.05, or not finite): a garbage field; exactly constant
    over at least :data:`CONSTANT_MIN_MESSAGES` messages: a placeholder."""
    if not quats:
        return ""
    q = np.asarray(quats, dtype=np.float64)
    with np.errstate(over="ignore", invalid="ignore"):
        norms = np.linalg.norm(q, axis=1)
    if not np.all(np.isfinite(norms)) or np.any(np.abs(norms - 1.0) > 0.05):
        return "the log's orientation is not a unit quaternion"
    if q.shape[0] >= CONSTANT_MIN_MESSAGES and float(np.ptp(q, axis=0).max()) == 0.0:
        w, x, y, z = (float(v) for v in q[0])
        return f"the log's orientation is a constant ({w:g}, {x:g}, {y:g}, {z:g}), a placeholder"
    return ""


class AttitudeEstimator:
    """VQF on the IMU group's rows; :meth:`apply` fills the quaternion columns in place."""

    def __init__(self, sample_period_s: float) -> None:
        if not (math.isfinite(sample_period_s) and sample_period_s > 0.0):
            raise ValueError(f"IMU sample period must be > 0 s, got {sample_period_s}")
        self.sample_period_s = sample_period_s
        self._vqf = VQF(sample_period_s)

    def apply(self, values: F64Array) -> None:
        """Estimate the orientation of rows ``values`` (n, GROUP_FIELDS[imu]) in order and
        write it to their ``quat_*`` columns (w, x, y, z). Rows with a non-finite gyro or
        accel value keep the filter state and get the previous estimate."""
        n = values.shape[0]
        if n == 0:
            return
        gyr = np.ascontiguousarray(values[:, GYR], dtype=np.float64)
        acc = np.ascontiguousarray(values[:, ACC], dtype=np.float64)
        good = cast("list[bool]", np.isfinite(np.hstack([gyr, acc])).all(axis=1).tolist())
        if all(good):
            values[:, QUAT] = self._vqf.updateBatch(gyr, acc)["quat6D"]
            return
        for k in range(n):
            if good[k]:
                self._vqf.update(gyr[k], acc[k])
            values[k, QUAT] = self._vqf.getQuat6D()


GRAVITY_M_S2 = 9.82
MOUNT_WARN_DEG = 20.0
"""Gravity at rest further than this from the IMU's +z axis gives a mounting warning, deg."""
_REST_ROWS = 50


class GravityCheck:
    """Watches the first rows at rest (|gyro| < 0.05 rad/s, |accel| within 1 m/s^2 of g) and,
    once :data:`_REST_ROWS` of them are seen, tells whether the mean specific force is further
    than :data:`MOUNT_WARN_DEG` from +z (REP-145: about +9.8 m/s^2 on z at rest, z-up mount)."""

    def __init__(self) -> None:
        self._sum = np.zeros(3)
        self._n = 0
        self.message = ""
        self.done = False

    def observe(self, values: F64Array) -> None:
        """Feed IMU rows (n, GROUP_FIELDS[imu]); sets :attr:`message` once, when decided."""
        if self.done or values.shape[0] == 0:
            return
        acc, gyr = values[:, ACC], values[:, GYR]
        with np.errstate(over="ignore", invalid="ignore"):  # garbage rows: inf/NaN, not rest
            rest = (np.linalg.norm(gyr, axis=1) < 0.05) & (
                np.abs(np.linalg.norm(acc, axis=1) - GRAVITY_M_S2) < 1.0
            )
        take = acc[rest][: _REST_ROWS - self._n]
        self._sum += take.sum(axis=0)
        self._n += take.shape[0]
        if self._n < _REST_ROWS:
            return
        self.done = True
        mean = self._sum / self._n
        angle = math.degrees(math.acos(max(-1.0, min(1.0, mean[2] / np.linalg.norm(mean)))))
        if angle > MOUNT_WARN_DEG:
            x, y, z = (float(v) for v in mean)
            self.message = (
                f"gravity at rest reads ({x:.2f}, {y:.2f}, {z:.2f}) m/s^2 in the IMU frame, "
                f"{angle:.0f} deg from +z: the IMU is not mounted z-up (REP-145), so detectors "
                "read the mount as a tilt"
            )
