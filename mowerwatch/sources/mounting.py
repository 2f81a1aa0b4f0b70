"""The IMU's mounting rotation: estimated by ``calibrate``, applied on replay.

The detectors read the IMU in REP-103 body axes (x forward, y left, z up). An IMU mounted
otherwise (the Husky bag's gravity on +y, an upside-down board's -z) reads the mount as a
tilt. :func:`fit_mount` estimates the rotation ``R`` that takes IMU-frame vectors into the
body frame from fault-free logs:

* **roll and pitch of the mount** from gravity at rest: the mean specific force over rows at
  rest (``|gyro| < 0.05 rad/s``, ``|accel|`` within 1 m/s^2 of g), rotated onto +z by the
  smallest rotation;
* **yaw of the mount** from driving: the levelled horizontal specific force against the body
  acceleration (the wheels' ``dv/dt`` forward; their ``v`` times the gyro's levelled yaw
  rate to the left, as skid-steer wheels overstate turns), both smoothed over 0.5 s and then
  less their moving mean over :data:`HIGH_PASS_S` (the gravity a slope adds changes slowly),
  as the angle that best maps one onto the other (2-D Procrustes, rows where the wheel
  acceleration exceeds 0.1 m/s^2). Its standard error comes from the same fit on
  :data:`YAW_BLOCKS` consecutive blocks of those rows (the rows themselves, smoothed over
  0.5 s, are far from independent). Without such driving, when the two do not agree
  (:data:`MIN_YAW_AGREEMENT`), or when the yaw is within :data:`YAW_SIGNIFICANCE` standard
  errors of 0, the yaw stays 0 and the table says why. (Before, without the high-pass and
  with the wheels' turn rate, the public Jackal bag's first 30 s fitted -66 deg, its blocks
  spread over 92 deg, and replay turned its straight IMU by that much.)

The table ``[imu_mount]`` of ``mower.toml`` holds ``R`` as extrinsic x-y-z Euler angles
(``roll_deg``, ``pitch_deg``, ``yaw_deg``) with standard errors, and ``apply``: true only when
gravity at rest is more than :data:`APPLY_DEG` (20 deg) from +z or the yaw is more than
that. A smaller tilt at rest cannot be told from the slope the mower stood on, so a nearly
z-up IMU is left as it is (calibration and replay alike). :class:`Mount` applies it to
IMU rows: ``accel' = R accel``, ``gyro' = R gyro``, and a quaternion ``q`` (IMU orientation)
becomes the body orientation ``q R^-1``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from mowerwatch.errors import ConfigError
from mowerwatch.signals import (
    GROUP_FIELDS,
    WHEEL_RADIUS_M,
    BoolArray,
    F64Array,
    Group,
    GroupChunk,
    I64Array,
)

MOUNT_TABLE = "imu_mount"
"""Name of the mounting table in ``mower.toml``."""
G_M_S2 = 9.82
_COLS = GROUP_FIELDS[Group.IMU]
_ACC = [_COLS.index(f"accel_{a}_m_s2") for a in "xyz"]
_GYR = [_COLS.index(f"gyro_{a}_rad_s") for a in "xyz"]
_QUAT = [_COLS.index(f"quat_{a}") for a in "wxyz"]
APPLY_DEG = 20.0
"""A mount is applied only when its tilt or its yaw exceeds this, deg."""
MIN_REST_ROWS = 50
"""Rows at rest needed for roll and pitch."""
MIN_DRIVE_ROWS = 50
"""Rows of clear wheel acceleration needed for the yaw."""
HIGH_PASS_S = 3.0
"""The yaw fit compares the levelled specific force and the wheels' acceleration less their
moving mean over this long, s (slopes out, speed changes and turns in)."""
YAW_BLOCKS = 6
"""The yaw is also fitted on this many consecutive blocks of the driving rows."""
MIN_YAW_AGREEMENT = 0.3
"""The yaw is used only when the turned specific force and the wheels' acceleration agree
at least this well (``yaw_fit_agreement``: 1 = equal up to a scale, 0 = unrelated; the
simulator's logs 0.82-0.99, the public Husky bag 0.41-0.46 and Jackal bag 0.58-0.78, an
IMU whose horizontal axes read noise 0.05-0.19)."""
YAW_SIGNIFICANCE = 3.0
"""A yaw within this many standard errors (from the blocks' spread) of 0 is left at 0."""


@dataclass(frozen=True)
class Mount:
    """A mounting rotation ``R`` (IMU frame -> body frame)."""

    rotation: Rotation

    @classmethod
    def from_table(cls, table: Mapping[str, Any]) -> Mount:
        """From ``[imu_mount]`` (``roll_deg``, ``pitch_deg``, ``yaw_deg``); ConfigError if bad."""
        try:
            angles = [float(table[k]) for k in ("roll_deg", "pitch_deg", "yaw_deg")]
        except (KeyError, TypeError, ValueError) as err:
            raise ConfigError(
                f"[{MOUNT_TABLE}] needs numbers roll_deg, pitch_deg, yaw_deg ({err})"
            ) from None
        if not all(math.isfinite(a) for a in angles):
            raise ConfigError(f"[{MOUNT_TABLE}] angles must be finite")
        return cls(Rotation.from_euler("xyz", angles, degrees=True))

    def apply(self, values: F64Array) -> None:
        """Rotate IMU rows (n, GROUP_FIELDS[imu]) in place into the body frame."""
        if values.shape[0] == 0:
            return
        mat = self.rotation.as_matrix()
        values[:, _ACC] = values[:, _ACC] @ mat.T
        values[:, _GYR] = values[:, _GYR] @ mat.T
        q = values[:, _QUAT]
        ok = np.isfinite(q).all(axis=1) & (np.linalg.norm(q, axis=1) > 0.5)
        if ok.any():
            xyzw = q[ok][:, [1, 2, 3, 0]]
            body = (Rotation.from_quat(xyzw) * self.rotation.inv()).as_quat()
            values[np.flatnonzero(ok)[:, None], _QUAT] = body[:, [3, 0, 1, 2]]


def _rest_mask(imu: F64Array) -> BoolArray:
    acc, gyr = imu[:, _ACC], imu[:, _GYR]
    return np.asarray(
        (np.linalg.norm(gyr, axis=1) < 0.05) & (np.abs(np.linalg.norm(acc, axis=1) - G_M_S2) < 1.0)
    )


def _smooth(x: F64Array, n: int) -> F64Array:
    if n <= 1 or x.shape[0] < n:
        return x
    k = np.ones(n) / n
    return np.asarray(np.convolve(x, k, mode="same"))


def _smooth2(x: F64Array, n: int) -> F64Array:
    """Both columns of an (m, 2) array through :func:`_smooth`."""
    return np.column_stack([_smooth(x[:, 0], n), _smooth(x[:, 1], n)])


def _wheel_accel(
    imu_t_ns: I64Array, wheels: GroupChunk, radius_m: float, yaw_rate: F64Array
) -> F64Array | None:
    """(n, 2) body acceleration at the IMU times: the wheels' ``dv/dt`` and ``v * yaw rate``
    with ``yaw_rate`` the gyro's levelled, smoothed yaw rate (rad/s, one per IMU row; a
    mount's yaw does not change it, and skid-steer wheels overstate the turn). Rows at one
    instant (two ESC topics) count once, the last one."""
    cols = GROUP_FIELDS[Group.WHEELS]
    t_ns = wheels.t_ns
    last = np.append(t_ns[1:] != t_ns[:-1], True) if t_ns.shape[0] else t_ns.astype(bool)
    wl = wheels.values[:, cols.index("speed_left_rad_s")]
    wr = wheels.values[:, cols.index("speed_right_rad_s")]
    ok = np.isfinite(wl) & np.isfinite(wr) & last
    if ok.sum() < 10:
        return None
    t0 = int(t_ns[ok][0])
    t = (t_ns[ok] - t0).astype(np.float64) * 1e-9
    imu_t = (imu_t_ns - t0).astype(np.float64) * 1e-9
    v = radius_m * (wl[ok] + wr[ok]) / 2.0
    period = float(np.median(np.diff(t))) if t.shape[0] > 1 else 0.0
    if period <= 0.0:
        return None
    n = max(1, round(0.5 / period))
    v_s = _smooth(v, n)
    dv = np.gradient(v_s, t)
    ax = np.interp(imu_t, t, dv, left=np.nan, right=np.nan)
    ay = np.interp(imu_t, t, v_s, left=np.nan, right=np.nan) * yaw_rate
    return np.column_stack([ax, ay])


def fit_mount(
    logs: Sequence[Mapping[Group, GroupChunk]],
    *,
    radius_m: float = WHEEL_RADIUS_M,
) -> dict[str, Any]:
    """The ``[imu_mount]`` table from fault-free logs (see the module docstring).

    Raises ValueError naming what is missing when there are too few rows at rest."""
    rest_acc: list[F64Array] = []
    for log in logs:
        imu = log.get(Group.IMU)
        if imu is not None and len(imu):
            rest_acc.append(imu.values[_rest_mask(imu.values)][:, _ACC])
    acc = np.concatenate(rest_acc) if rest_acc else np.empty((0, 3))
    if acc.shape[0] < MIN_REST_ROWS:
        raise ValueError(
            f"only {acc.shape[0]} IMU rows at rest (needs {MIN_REST_ROWS}: |gyro| < 0.05 rad/s, "
            "|accel| within 1 m/s^2 of g)"
        )
    mean = acc.mean(axis=0)
    up = mean / np.linalg.norm(mean)
    if up[2] < -0.999999:  # upside down: any half turn about a horizontal axis
        level = Rotation.from_euler("x", 180.0, degrees=True)
    else:
        level, _ = Rotation.align_vectors([[0.0, 0.0, 1.0]], [up])
    tilt = np.degrees(np.arccos(np.clip(acc @ up / np.linalg.norm(acc, axis=1), -1.0, 1.0)))
    tilt_se = float(np.sqrt(np.mean(tilt**2)) / math.sqrt(acc.shape[0]))
    meas: list[F64Array] = []
    ref: list[F64Array] = []
    for log in logs:
        imu, wheels = log.get(Group.IMU), log.get(Group.WHEELS)
        if imu is None or wheels is None or not len(imu) or not len(wheels):
            continue
        period = float(np.median(np.diff(imu.t_ns))) * 1e-9 if len(imu) > 1 else 0.0
        n = max(1, round(0.5 / period)) if period > 0 else 1
        yaw_rate = _smooth((imu.values[:, _GYR] @ level.as_matrix().T)[:, 2], n)
        body = _wheel_accel(imu.t_ns, wheels, radius_m, yaw_rate)
        if body is None:
            continue
        m = _smooth2(imu.values[:, _ACC] @ level.as_matrix().T, n)
        # both less their HIGH_PASS_S moving mean: what a slope adds to the levelled specific
        # force (gravity along it) changes slowly, a speed change or a turn does not
        nh = max(1, round(HIGH_PASS_S / period)) if period > 0 else 1
        m = m - _smooth2(m, nh)
        body = body - _smooth2(body, nh)
        use = np.isfinite(body).all(axis=1) & (np.linalg.norm(body, axis=1) > 0.1)
        meas.append(m[use])
        ref.append(body[use])
    m_all = np.concatenate(meas) if meas else np.empty((0, 2))
    r_all = np.concatenate(ref) if ref else np.empty((0, 2))
    yaw_rad, yaw_se, yaw_source = 0.0, float("nan"), "not estimated: no driving acceleration"
    agreement = float("nan")
    if m_all.shape[0] >= MIN_DRIVE_ROWS:
        cross = m_all[:, 0] * r_all[:, 1] - m_all[:, 1] * r_all[:, 0]
        dot = m_all[:, 0] * r_all[:, 0] + m_all[:, 1] * r_all[:, 1]
        yaw_rad = math.atan2(float(cross.sum()), float(dot.sum()))
        # 1: the turned specific force is the wheels' acceleration up to a scale; 0: unrelated
        agreement = math.hypot(float(cross.sum()), float(dot.sum())) / math.sqrt(
            float(np.sum(m_all**2)) * float(np.sum(r_all**2))
        )
        # the same fit on YAW_BLOCKS consecutive blocks of rows: their spread about the whole
        # fit, not the rows' (smoothed over 0.5 s, so far from independent), gives the error
        sums = np.array(
            [
                (float(c.sum()), float(d.sum()))
                for c, d in zip(
                    np.array_split(cross, YAW_BLOCKS), np.array_split(dot, YAW_BLOCKS), strict=True
                )
            ]
        )
        dev = (np.arctan2(sums[:, 0], sums[:, 1]) - yaw_rad + np.pi) % (2 * np.pi) - np.pi
        spread = float(np.degrees(np.sqrt(np.mean(dev**2))))
        yaw_se = spread / math.sqrt(YAW_BLOCKS)
        yaw_source = "driving: levelled specific force against the wheels' acceleration"
        if not agreement >= MIN_YAW_AGREEMENT:
            yaw_source = (
                "not estimated: the IMU's horizontal specific force does not follow the "
                f"wheels' acceleration at any yaw (agreement {agreement:.2f} < "
                f"{MIN_YAW_AGREEMENT:g})"
            )
            yaw_rad = 0.0
        elif not abs(math.degrees(yaw_rad)) > YAW_SIGNIFICANCE * yaw_se:
            yaw_source = (
                f"driving: {math.degrees(yaw_rad):.1f} +- {yaw_se:.1f} deg, within "
                f"{YAW_SIGNIFICANCE:g} standard errors of 0: kept at 0"
            )
            yaw_rad = 0.0
    total = Rotation.from_euler("z", yaw_rad) * level
    roll, pitch, yaw = (float(a) for a in total.as_euler("xyz", degrees=True))
    tilt_deg = math.degrees(math.acos(max(-1.0, min(1.0, float(up[2])))))
    return {
        "apply": bool(tilt_deg > APPLY_DEG or abs(math.degrees(yaw_rad)) > APPLY_DEG),
        "roll_deg": roll,
        "roll_deg_unit": "deg",
        "roll_deg_stderr": tilt_se,
        "pitch_deg": pitch,
        "pitch_deg_unit": "deg",
        "pitch_deg_stderr": tilt_se,
        "yaw_deg": yaw,
        "yaw_deg_unit": "deg",
        "yaw_deg_stderr": yaw_se,
        "gravity_at_rest_m_s2": [float(x) for x in mean],
        "tilt_at_rest_deg": tilt_deg,
        "n_rest": int(acc.shape[0]),
        "n_drive": int(m_all.shape[0]),
        "yaw_fit_agreement": agreement,
        "rotation": "extrinsic x-y-z Euler angles of R: body vector = R imu vector",
        "yaw_source": yaw_source,
    }


def mount_logs(
    logs: Sequence[Mapping[Group, GroupChunk]], mount: Mount
) -> list[dict[Group, GroupChunk]]:
    """Copies of ``logs`` with their IMU rows rotated into the body frame."""
    out: list[dict[Group, GroupChunk]] = []
    for log in logs:
        new = dict(log)
        imu = log.get(Group.IMU)
        if imu is not None:
            vals = imu.values.copy()
            mount.apply(vals)
            new[Group.IMU] = GroupChunk(Group.IMU, imu.t_ns, vals)
        out.append(new)
    return out


def apply_config_mount(source: object, config: Mapping[str, Any] | None) -> bool:
    """Give ``source`` (one with ``set_mount``, e.g. a log file) the ``[imu_mount]`` of a
    ``mower.toml`` mapping when that table says ``apply`` (as calibration fitted the
    detectors on rotated rows); return whether it did. Every use that replays a log with a
    config (replay, evaluate, scan) calls this, so they all see the same IMU rows."""
    table = (config or {}).get(MOUNT_TABLE)
    set_mount = getattr(source, "set_mount", None)
    if not isinstance(table, Mapping) or not table.get("apply") or not callable(set_mount):
        return False
    set_mount(Mount.from_table(table))
    return True
