"""Orientation and gravity helpers shared by the detectors and the simulator.

Conventions (see :mod:`mowerwatch.signals`):

* REP-103 body axes: x forward, y left, z up; world z up.
* Quaternions are ``(w, x, y, z)`` columns, (n, 4), rotating body axes into world axes
  (body to world), as in ``sensor_msgs/Imu.orientation`` and :data:`QUAT_FIELDS`.
* Euler angles are ZYX (yaw, then pitch, then roll), in rad. **Positive pitch = nose down**
  (right-hand rotation about body +y), so driving uphill has negative pitch; positive roll =
  left side up (rotation about body +x).
* REP-145 specific force: the accelerometer reads ``f = a - g_world`` in body axes, about
  ``+G_M_S2`` on z at rest.

Every function works on whole arrays (n rows at a time).
"""

from __future__ import annotations

import math

import numpy as np

from mowerwatch.signals import G_M_S2, F64Array

QUAT_FIELDS: tuple[str, ...] = ("quat_w", "quat_x", "quat_y", "quat_z")
"""The IMU group's quaternion columns, in ``(w, x, y, z)`` order."""
ACCEL_FIELDS: tuple[str, ...] = ("accel_x_m_s2", "accel_y_m_s2", "accel_z_m_s2")
"""The IMU group's specific-force columns (m/s^2), in body x, y, z order."""


def quat_from_rpy(roll_rad: F64Array, pitch_rad: F64Array, yaw_rad: F64Array) -> F64Array:
    """Quaternion (w, x, y, z), shape (n, 4), of the ZYX rotation yaw-pitch-roll (rad each,
    (n,)): body to world. Not normalised beyond what the trigonometry gives (unit length)."""
    cr, sr = np.cos(0.5 * roll_rad), np.sin(0.5 * roll_rad)
    cp, sp = np.cos(0.5 * pitch_rad), np.sin(0.5 * pitch_rad)
    cyw, syw = np.cos(0.5 * yaw_rad), np.sin(0.5 * yaw_rad)
    return np.column_stack(
        [
            cr * cp * cyw + sr * sp * syw,
            sr * cp * cyw - cr * sp * syw,
            cr * sp * cyw + sr * cp * syw,
            cr * cp * syw - sr * sp * cyw,
        ]
    )


def pitch_rad(quat_wxyz: F64Array) -> F64Array:
    """Pitch, rad, (n,), of (n, 4) quaternions w, x, y, z (ZYX Euler; positive = nose down).

    The quaternions need not be unit length (the sine is divided by the squared norm); a zero
    quaternion gives NaN.
    """
    w, x, y, z = (quat_wxyz[:, i] for i in range(4))
    norm2 = w * w + x * x + y * y + z * z
    s = 2.0 * (w * y - z * x) / np.where(norm2 > 0, norm2, np.nan)
    return np.arcsin(np.clip(s, -1.0, 1.0))


def roll_rad(quat_wxyz: F64Array) -> F64Array:
    """Roll, rad, (n,), of (n, 4) quaternions w, x, y, z (ZYX Euler; positive = left side
    up). Scale-free: the quaternions need not be unit length."""
    w, x, y, z = (quat_wxyz[:, i] for i in range(4))
    return np.arctan2(2.0 * (w * x + y * z), w * w - x * x - y * y + z * z)


def pitch_roll_rad(quat_wxyz: F64Array) -> tuple[F64Array, F64Array]:
    """Pitch (positive = nose down) and roll (positive = left side up), rad, (n,) each, of
    (n, 4) quaternions w, x, y, z (see :func:`pitch_rad`, :func:`roll_rad`)."""
    return pitch_rad(quat_wxyz), roll_rad(quat_wxyz)


def up_in_body(quat_wxyz: F64Array) -> F64Array:
    """World up (unit vector, dimensionless) in body axes, (n, 3), from (n, 4) quaternions
    w, x, y, z: ``R^T [0, 0, 1]``, the third row of the body-to-world rotation matrix R.

    Quaternions are normalised first; a zero quaternion (a damaged sample) gives NaN. Level:
    ``[0, 0, 1]``; nose down (pitch > 0): x < 0.
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        q = quat_wxyz / np.linalg.norm(quat_wxyz, axis=1, keepdims=True)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.column_stack(
        (2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))
    )


def gravity_free_accel(specific_force_m_s2: F64Array, quat_wxyz: F64Array) -> F64Array:
    """Kinematic acceleration in body axes, m/s^2, (n, 3): ``f - G_M_S2 * up_body`` (Norin
    2017 eq. 4.5), from the (n, 3) specific force in m/s^2 (REP-145) and (n, 4) quaternions."""
    return specific_force_m_s2 - G_M_S2 * up_in_body(quat_wxyz)


def gravity_load_n(pitch: F64Array, mass_kg: float) -> F64Array:
    """Along-track gravity load the wheels must overcome, N: ``-m g sin(pitch)`` with pitch in
    rad (positive = nose down), so uphill (pitch < 0) gives a positive load (thesis ``A``)."""
    return -mass_kg * G_M_S2 * np.sin(pitch)


class LeverArm:
    """Moves accelerations measured at the IMU to the middle of the rear axle (rigid body).

    An IMU at ``p`` m from the axle midpoint (body axes) reads, besides the axle's own
    acceleration, ``dω/dt × p + ω × (ω × p)`` (tangential and centripetal terms, body
    axes, ω the gyro's angular rate in rad/s). :meth:`to_axle` subtracts them. ``dω`` is the
    change of the gyro since the previous row (carried across calls, so a stream cut
    anywhere gives the same result, and ``(dω/dt) * dt`` sums to the exact change of ω over
    any stretch); a row without a finite gyro uses the last finite one. With ``p = 0``
    nothing is computed and the input is returned as is.

    ``filter_tau_s``: the time constant of the IMU's own attitude filter (see
    :func:`mowerwatch.geometry_fit.attitude_filter_tau`). Such a filter takes a sustained
    acceleration for tilt, so the gravity-free acceleration computed with its orientation
    holds only what its first-order low-pass leaves of the lever-arm terms; along x and y
    only that part is removed (per body axis, the filter state carried; ``inf``: all).
    """

    def __init__(
        self, offset_m: tuple[float, float, float], filter_tau_s: float = math.inf
    ) -> None:
        self.offset_m = np.asarray(offset_m, dtype=np.float64)
        self.active = bool(np.any(self.offset_m != 0.0))
        self.filter_tau_s = float(filter_tau_s)
        self.reset()

    def reset(self) -> None:
        """Forget the carried gyro row and filter state."""
        self._last: F64Array | None = None
        self._low = np.zeros(2)  # the attitude filter's low-pass of the x, y terms, m/s^2

    def to_axle(self, accel_m_s2: F64Array, gyro_rad_s: F64Array, dt_s: F64Array) -> F64Array:
        """(n, 3) accelerations, m/s^2, at the axle midpoint from (n, 3) ones at the IMU, the
        (n, 3) gyro rows, rad/s, and the (n,) intervals, s, ending at each row (0: no
        tangential term for that row)."""
        n = accel_m_s2.shape[0]
        if not self.active or n == 0:
            return accel_m_s2
        finite = np.isfinite(gyro_rad_s).all(axis=1)
        rows = np.concatenate(
            (np.zeros((1, 3)) if self._last is None else self._last[None], gyro_rad_s)
        )
        have = np.concatenate(([self._last is not None], finite))
        idx = np.maximum.accumulate(np.where(have, np.arange(n + 1), 0))
        known = have[idx]
        filled = np.where(known[:, None], rows[idx], 0.0)  # forward-filled, 0 before any
        omega = filled[1:]
        prev = np.where(known[:-1, None], filled[:-1], omega)  # first row ever: no change
        d_omega = omega - prev
        p = self.offset_m
        rate = np.zeros_like(d_omega)
        np.divide(d_omega, dt_s[:, None], out=rate, where=dt_s[:, None] > 0)
        lever = np.cross(rate, p) + np.cross(omega, np.cross(omega, p))
        if known[-1]:
            self._last = filled[-1].copy()
        if math.isfinite(self.filter_tau_s):
            # y_k = a y_(k-1) + (1 - a) u_k, a = tau / (tau + dt) at each row's own interval
            tau = self.filter_tau_s
            lx, ly = (float(v) for v in self._low)
            low = np.empty((n, 2))
            for i, (ux, uy, dt) in enumerate(
                zip(lever[:, 0].tolist(), lever[:, 1].tolist(), dt_s.tolist(), strict=True)
            ):
                a = tau / (tau + dt) if tau + dt > 0 else 0.0
                lx, ly = a * lx + (1.0 - a) * ux, a * ly + (1.0 - a) * uy
                low[i] = (lx, ly)
            self._low = np.array([lx, ly])
            lever[:, :2] -= low
        return np.asarray(accel_m_s2 - lever, dtype=np.float64)
