"""The mower's geometry from fault-free driving: wheel radius, track, IMU lever arm.

``mowerwatch calibrate`` fits, by linear least squares on fault-free logs (IMU already in
body axes, see :mod:`mowerwatch.sources.mounting`), a differential-drive rigid body whose
IMU sits at ``p = (x, y, z)`` m from the middle of the rear (drive) axle (REP-103 body axes):

1. **Yaw rate against the wheels** (Norin 2017 eq. 2.5)::

       gyro_z = k (w_R - w_L) + c_g,      k = r / b

   with the wheel angular speeds ``w_L``, ``w_R`` (rad/s) and a gyro bias ``c_g`` per log.
2. **Accelerations against the wheels** (rigid-body kinematics, rotating-frame terms; the
   axle's own velocity is ``[r w, 0, 0]`` with ``w = (w_L + w_R) / 2``)::

       a_x = r dw/dt         - x wz^2 - y dwz/dt + c_x
       a_y = r w wz          + x dwz/dt - y wz^2 + c_y

   ``a`` is the gravity-free acceleration (specific force minus gravity from the IMU's own
   orientation, :func:`mowerwatch.geometry.gravity_free_accel`), ``wz`` the gyro yaw rate
   less ``c_g``, ``c_x``, ``c_y`` constants per log. ``b = r / k`` then.

   An IMU's attitude filter takes part of a sustained acceleration for tilt and so removes
   it from ``a``. It is modelled as a first-order complementary filter of time constant
   ``tau`` (``a`` seen = the true one less its first-order low-pass), applied alike to every
   regressor. ``tau`` is identified first, from the orientation itself, by least squares on
   the filter's equation for roll and pitch (:func:`attitude_filter_tau`)::

       d(tilt_q)/dt - tilt rate from the gyro = (tilt from the accelerometer - tilt_q) / tau

   (``inf`` when the orientation does not follow the accelerometer: an exact one).

Every column (target and regressors) is brought to a uniform grid at the IMU period,
smoothed by the same zero-phase low-pass (:data:`LOWPASS_HZ`, 0.5 Hz, so products and derivatives
stay exact linear functions of the smoothed data) and decimated to twice that frequency,
to keep the system small. The residuals stay correlated in time (terrain, grass), so the
standard errors are not the ordinary least-squares ones but a delete-one-block jackknife
over :data:`JACKKNIFE_BLOCKS` contiguous time blocks; the stderr of ``b`` is by the delta
method (``tau`` is taken as known: it is identified to about 2 % on the simulator).

**Observable** means a small enough standard error: the radius is kept when its stderr is
below :data:`MAX_REL_STDERR` (2 %) of the value, the track below :data:`MAX_TRACK_REL_STDERR`
(3 %), the lever arm x or y
when its stderr is below :data:`MAX_LEVER_STDERR_M` (2 cm) and the logs turned for at least
:data:`MIN_TURN_S` s and the acceleration fit's residual is below
:data:`MAX_LEVER_RESIDUAL_M_S2`. The height ``z`` is not observable from planar driving. A
quantity not kept is reported ``not estimated: <why>`` and the profile/default value stays
in force. When the radius is not observable but the ratio ``k`` is, the track is ``r0 / k``
with the radius ``r0`` in force (the yaw rate the detectors compute from the wheels is then
right).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.signal import butter, lfilter, sosfiltfilt

from mowerwatch.config import MOWER_FIT_TABLE
from mowerwatch.detectors.common import MowerGeometry
from mowerwatch.geometry import QUAT_FIELDS, gravity_free_accel, pitch_roll_rad
from mowerwatch.signals import BoolArray, F64Array, Group, GroupChunk, I64Array

FIT_TABLE = MOWER_FIT_TABLE
"""Sibling table of ``[mower]`` in ``mower.toml`` that holds how the geometry was fitted:
each estimate's ``<key>_stderr`` and ``<key>_source`` (``fitted ...`` or ``not estimated:
<why>``), the attitude-filter ``tau_s`` and the fit quality. ``[mower]`` itself keeps only
the fields :class:`~mowerwatch.detectors.common.MowerGeometry` reads."""

LOWPASS_HZ = 0.5
"""Corner of the zero-phase low-pass applied to every column before the fit, Hz. Wheel
speeds are averages over their period (tick counts), which attenuates them against the
accelerometer near the corner: at 1 Hz the radius came out 0.2-0.4 % high on flat simulated
ground, at 0.5 Hz within 0.1 %; over the simulated cases of docs/detectors.md the largest
radius error fell from 2.9 % to 1.5 % (the lever arm's rose from 1.8 to 4.8 mm)."""
YAW_LOWPASS_HZ = 1.0
"""The same for the yaw-rate fit (no derivatives there, so more rows), Hz."""
MAX_TAU_S = 60.0
"""An attitude filter slower than this, s, is taken as exact (``tau = inf``)."""
MAX_REL_STDERR = 0.02
"""Largest relative standard error of a kept wheel radius or track."""
NO_SIGNAL_STDERRS = 2.0
"""A fitted wheel radius below this many standard errors (or <= 0) is not told apart from
zero: the accelerometer carries no usable signal of the wheels' speed changes."""
MAX_TRACK_REL_STDERR = 0.03
"""Largest relative standard error of a kept track."""
MAX_LEVER_STDERR_M = 0.02
"""Largest standard error of a kept lever-arm component, m."""
MAX_LEVER_RESIDUAL_M_S2 = 0.03
"""Largest residual RMS of the acceleration fit at which a lever arm is kept, m/s^2: about
what a 10 cm arm gives at 0.5 rad/s. Above it the accelerations hold more than the model
explains (an attitude that does not behave as the modelled filter: measured with VQF's on
the simulator, residual 0.06-0.08 m/s^2 and the arm 4 cm off at a 1.3 cm stderr)."""
MIN_TURN_S = 20.0
"""Time turning (``|wz| > 0.2 rad/s``) needed before a lever arm is considered, s."""
TURN_RAD_S = 0.2
"""Yaw rate above which a row counts as turning, rad/s."""
MIN_ROWS = 30
"""Decimated rows needed for any fit."""

_IMU_ACC = ("accel_x_m_s2", "accel_y_m_s2", "accel_z_m_s2")


@dataclass
class Estimate:
    """One fitted quantity: value (SI unit of its key), standard error, and whether it is
    kept (observable) with the reason when not."""

    value: float
    stderr: float
    kept: bool
    source: str


@dataclass
class GeometryFit:
    """Result of :func:`fit_geometry`: the geometry in force after the fit, each
    estimate, and fit quality."""

    geometry: MowerGeometry
    estimates: dict[str, Estimate]
    tau_s: float = math.inf
    filter_frame: str = ""
    n_rows: int = 0
    turning_s: float = 0.0
    residual_sigma_m_s2: float = math.nan
    notes: list[str] = field(default_factory=list)

    def mower_table(self) -> dict[str, float]:
        """The ``[mower]`` table: every kept estimate (m)."""
        return {k: e.value for k, e in self.estimates.items() if e.kept}

    def fit_table(self) -> dict[str, Any]:
        """The ``[mower_fit]`` table (see :data:`FIT_TABLE`)."""
        out: dict[str, Any] = {}
        for key, e in self.estimates.items():
            if math.isfinite(e.stderr):  # only what was computed (and TOML's nan != nan)
                out[f"{key}_fitted"] = e.value
                out[f"{key}_stderr"] = e.stderr
            out[f"{key}_unit"] = "m"
            out[f"{key}_source"] = e.source
        out["attitude_filter_tau_s"] = self.tau_s if math.isfinite(self.tau_s) else -1.0
        out["attitude_filter_tau_s_note"] = "-1: none (orientation taken as exact)"
        if self.filter_frame and math.isfinite(self.tau_s):
            out["attitude_filter_frame"] = self.filter_frame
        out["n_rows"] = self.n_rows
        out["turning_s"] = self.turning_s
        if math.isfinite(self.residual_sigma_m_s2):
            out["residual_sigma_m_s2"] = self.residual_sigma_m_s2
        return out


def _wheel_columns(wheels: GroupChunk) -> tuple[F64Array, F64Array, F64Array] | None:
    """(t s, w_L, w_R) of the finite wheel rows, one per instant (the last)."""
    t = wheels.t_ns
    if t.shape[0] < 2:
        return None
    last = np.append(t[1:] != t[:-1], True)
    wl = wheels.col("speed_left_rad_s")
    wr = wheels.col("speed_right_rad_s")
    ok = last & np.isfinite(wl) & np.isfinite(wr)
    if ok.sum() < 10:
        return None
    return t[ok].astype(np.float64), wl[ok], wr[ok]


def _grid_log(log: Mapping[Group, GroupChunk]) -> dict[str, F64Array] | None:
    """A log on a uniform grid at the IMU period: raw columns, and a validity mask."""
    imu, wheels = log.get(Group.IMU), log.get(Group.WHEELS)
    if imu is None or wheels is None or len(imu) < 10:
        return None
    w = _wheel_columns(wheels)
    if w is None:
        return None
    tw, wl, wr = w
    ti = imu.t_ns.astype(np.float64)
    gz = imu.col("gyro_z_rad_s")
    quat = imu.cols(*QUAT_FIELDS)
    unit = np.isfinite(quat).all(axis=1) & (np.linalg.norm(np.nan_to_num(quat), axis=1) > 0.5)
    acc = np.full((len(imu), 3), np.nan)
    acc[unit] = gravity_free_accel(imu.cols(*_IMU_ACC)[unit], quat[unit])
    okg = np.isfinite(gz)
    oka = np.isfinite(acc[:, :2]).all(axis=1)
    if okg.sum() < 10:
        return None
    period_ns = float(np.median(np.diff(ti)))
    if not period_ns > 0:
        return None
    start, end = max(ti[0], tw[0]), min(ti[-1], tw[-1])
    if end - start < 20 * period_ns:
        return None
    grid = np.arange(start, end, period_ns)
    wheel_period = float(np.median(np.diff(tw)))

    def near(t_src: F64Array, limit_ns: float) -> F64Array:
        """1 where the grid is within ``limit_ns`` of a source sample on both sides."""
        i = np.searchsorted(t_src, grid)
        i = np.clip(i, 1, t_src.shape[0] - 1)
        gap = t_src[i] - t_src[i - 1]
        return np.asarray(gap <= limit_ns, dtype=np.float64)

    valid = near(tw, 3.0 * wheel_period) * near(ti[okg], 3.0 * period_ns)
    out = {
        "wl": np.interp(grid, tw, wl),
        "wr": np.interp(grid, tw, wr),
        "gz": np.interp(grid, ti[okg], gz[okg]),
        "valid": valid,
        "period_s": np.array([period_ns * 1e-9]),
    }
    if oka.sum() >= 10:
        out["ax"] = np.interp(grid, ti[oka], acc[oka, 0])
        out["ay"] = np.interp(grid, ti[oka], acc[oka, 1])
        out["valid_acc"] = valid * near(ti[oka], 3.0 * period_ns)
    return out


def _lowpass(x: F64Array, fs_hz: float, corner_hz: float = LOWPASS_HZ) -> F64Array:
    """``x`` (n,) or (n, k) through a 2nd-order zero-phase Butterworth low-pass."""
    sos = butter(2, corner_hz, fs=fs_hz, output="sos")
    if x.shape[0] < 30:
        return x
    return np.asarray(sosfiltfilt(sos, x, axis=0), dtype=np.float64)


def _hp_tau(x: F64Array, tau_s: float, dt_s: float) -> F64Array:
    """What a first-order complementary attitude filter of time constant ``tau_s`` leaves
    of an acceleration ``x`` (n, k): ``x - lowpass(x)``; ``x`` itself for ``inf``."""
    if not math.isfinite(tau_s):
        return x
    alpha = tau_s / (tau_s + dt_s)
    zi = alpha * x[:1]
    low, _ = lfilter([1.0 - alpha], [1.0, -alpha], x, axis=0, zi=zi)
    return np.asarray(x - low, dtype=np.float64)


JACKKNIFE_BLOCKS = 10
"""Contiguous time blocks of the delete-one-block jackknife that gives the standard errors."""


@dataclass
class _System:
    """A stacked least-squares system ``a p = y`` with the time block of every row."""

    a: F64Array
    y: F64Array
    block: I64Array

    def fit(self, keep: BoolArray | None = None) -> tuple[F64Array, float]:
        """Parameters and residual RMS over the rows ``keep`` (all when None)."""
        a, y = (self.a, self.y) if keep is None else (self.a[keep], self.y[keep])
        used = np.flatnonzero(np.any(a != 0.0, axis=0))  # a log's offsets without rows
        p = np.zeros(a.shape[1])
        sol, _, rank, _ = np.linalg.lstsq(a[:, used], y, rcond=None)
        if rank < used.shape[0]:
            return np.full(a.shape[1], np.nan), math.inf
        p[used] = sol
        res = y - a @ p
        return p, float(np.sqrt(np.mean(res * res)))


def _blocks(n: int) -> I64Array:
    """Block id (0 .. JACKKNIFE_BLOCKS - 1) of each of ``n`` time-ordered rows."""
    return np.asarray((np.arange(n) * JACKKNIFE_BLOCKS) // max(n, 1), dtype=np.int64)


def _offsets(n: int, j: int, n_cols: int) -> F64Array:
    """Indicator columns: a constant for log ``j`` of ``n_cols``."""
    out = np.zeros((n, n_cols))
    out[:, j] = 1.0
    return out


def _gridded_parts(
    logs: Sequence[Mapping[Group, GroupChunk]],
) -> list[dict[str, F64Array]]:
    """Each usable log on its grid, its columns low-passed, with its decimated row indices
    (``rows``) and those with a gravity-free acceleration (``rows_acc``)."""
    parts = []
    for log in logs:
        g = _grid_log(log)
        if g is None:
            continue
        dt = float(g["period_s"][0])
        fs = 1.0 / dt
        if fs < 4.0 * LOWPASS_HZ:  # an IMU slower than 4 Hz cannot show the motion
            continue
        step = max(1, round(fs / (2.0 * LOWPASS_HZ)))
        step_yaw = max(1, round(fs / (2.0 * YAW_LOWPASS_HZ)))
        w = 0.5 * (g["wl"] + g["wr"])
        part = {
            "dt": g["period_s"],
            "dlr": _lowpass(g["wr"] - g["wl"], fs, YAW_LOWPASS_HZ),
            "gz": _lowpass(g["gz"], fs, YAW_LOWPASS_HZ),
            "gz_raw": g["gz"],
            "w": w,
        }
        idx_yaw = np.arange(0, w.shape[0], step_yaw)
        valid_yaw = _lowpass(g["valid"], fs, YAW_LOWPASS_HZ) > 0.999
        part["rows"] = idx_yaw[valid_yaw[idx_yaw]].astype(np.float64)
        idx = np.arange(0, w.shape[0], step)
        if "ax" in g:
            part["gz_fine"] = g["gz"]
            part["ax"] = g["ax"]
            part["ay"] = g["ay"]
            part["rows_acc"] = idx[(_lowpass(g["valid_acc"], fs) > 0.999)[idx]].astype(np.float64)
        parts.append(part)
    return parts


def _yaw_system(parts: Sequence[Mapping[str, F64Array]]) -> _System:
    """``gyro_z = k (w_R - w_L) + c_g`` (one bias per log) on the decimated rows."""
    a_rows, y_rows, blocks = [], [], []
    for j, part in enumerate(parts):
        idx = part["rows"].astype(np.int64)
        a_rows.append(np.column_stack([part["dlr"][idx], _offsets(idx.shape[0], j, len(parts))]))
        y_rows.append(part["gz"][idx])
        blocks.append(_blocks(idx.shape[0]))
    return _System(np.concatenate(a_rows), np.concatenate(y_rows), np.concatenate(blocks))


def _leak_world(
    reg_x: F64Array, reg_y: F64Array, tau_s: float, dt_s: float, yaw_rad: F64Array
) -> tuple[F64Array, F64Array]:
    """Like :func:`_hp_tau` for (n, k) pairs of along-track / lateral columns, but with the
    filter's tilt error held in a world-aligned frame: the low-pass runs on the columns
    turned by the integrated yaw ``yaw_rad`` (n,), and its result is turned back (the error
    of a filter that propagates its own attitude with the gyro stays put in the world while
    the body turns under it)."""
    if not math.isfinite(tau_s):
        return reg_x, reg_y
    turn = np.exp(1j * yaw_rad)[:, None]
    z = (reg_x + 1j * reg_y) * turn
    alpha = tau_s / (tau_s + dt_s)
    low, _ = lfilter([1.0 - alpha], [1.0, -alpha], z, axis=0, zi=alpha * z[:1])
    seen = (reg_x + 1j * reg_y) - low / turn
    return np.asarray(seen.real, dtype=np.float64), np.asarray(seen.imag, dtype=np.float64)


FILTER_FRAMES: tuple[str, ...] = ("body", "world")
"""Frames the attitude filter's tilt error may be held in (both are tried, the one with the
smaller residual is kept): ``body`` per body axis (a filter that converts the gyro with an
outside attitude, as the simulator's), ``world`` turned with the yaw (one that propagates
its own attitude, as most AHRS)."""


def _acc_system(
    parts: Sequence[Mapping[str, F64Array]],
    gyro_bias: F64Array,
    tau_s: float,
    frame: str = "body",
) -> _System:
    """The along-track and lateral equations for ``(r, x, y, c_x, c_y per log)`` with the
    regressors as an attitude filter of time constant ``tau_s`` leaves them, its tilt error
    held in ``frame`` (see :data:`FILTER_FRAMES`)."""
    acc_parts = [(j, p) for j, p in enumerate(parts) if "ax" in p]
    n_off = 2 * len(acc_parts)
    a_rows, y_rows, blocks = [], [], []
    for i, (j, part) in enumerate(acc_parts):
        dt = float(part["dt"][0])
        fs = 1.0 / dt
        w = part["w"]
        wz = part["gz_fine"] - gyro_bias[j]
        cols = _lowpass(np.column_stack([w, w * wz, wz, wz * wz, part["ax"], part["ay"]]), fs)
        w_s, wwz, wz_s, wz2, ax, ay = (cols[:, c] for c in range(6))
        dw = np.gradient(w_s, dt)
        dwz = np.gradient(wz_s, dt)
        raw_x = np.column_stack([dw, -wz2, -dwz])
        raw_y = np.column_stack([wwz, dwz, -wz2])
        if frame == "world":
            reg_x, reg_y = _leak_world(raw_x, raw_y, tau_s, dt, np.cumsum(wz_s) * dt)
        else:
            reg_x, reg_y = _hp_tau(raw_x, tau_s, dt), _hp_tau(raw_y, tau_s, dt)
        idx = part["rows_acc"].astype(np.int64)
        m = idx.shape[0]
        blk = _blocks(m)
        a_rows += [
            np.column_stack([reg_x[idx], _offsets(m, 2 * i, n_off)]),
            np.column_stack([reg_y[idx], _offsets(m, 2 * i + 1, n_off)]),
        ]
        y_rows += [ax[idx], ay[idx]]
        blocks += [blk, blk]
    if not a_rows:
        return _System(np.empty((0, 3)), np.empty(0), np.empty(0, dtype=np.int64))
    return _System(np.concatenate(a_rows), np.concatenate(y_rows), np.concatenate(blocks))


def attitude_filter_tau(logs: Sequence[Mapping[Group, GroupChunk]]) -> float:
    """Time constant, s, of the IMU's own attitude filter (see the module docstring): the
    least-squares ``1 / beta`` of ``d(tilt_q)/dt - rate = beta (tilt_acc - tilt_q) + c``
    over roll and pitch of every log (columns low-passed alike, decimated); ``inf`` when
    ``beta`` is not clearly positive or ``1 / beta`` exceeds :data:`MAX_TAU_S`."""
    ys: list[F64Array] = []
    xs: list[F64Array] = []
    for log in logs:
        imu = log.get(Group.IMU)
        if imu is None or len(imu) < 100:
            continue
        acc = imu.cols(*_IMU_ACC)
        gyr = imu.cols("gyro_x_rad_s", "gyro_y_rad_s", "gyro_z_rad_s")
        quat = imu.cols(*QUAT_FIELDS)
        ok = np.isfinite(acc).all(axis=1) & np.isfinite(gyr).all(axis=1)
        ok &= np.isfinite(quat).all(axis=1) & (np.linalg.norm(quat, axis=1) > 0.5)
        if ok.sum() < 100 or not ok.all():
            acc, gyr, quat = acc[ok], gyr[ok], quat[ok]
        if acc.shape[0] < 100:
            continue
        dt = float(np.median(np.diff(imu.t_ns))) * 1e-9
        if not dt > 0:
            continue
        pitch, roll = pitch_roll_rad(quat)
        norm = np.maximum(np.linalg.norm(acc, axis=1), 1e-6)
        pitch_acc = np.arcsin(np.clip(-acc[:, 0] / norm, -1.0, 1.0))
        roll_acc = np.arctan2(acc[:, 1], acc[:, 2])
        sr, cr = np.sin(roll), np.cos(roll)
        roll_rate = gyr[:, 0] + (gyr[:, 1] * sr + gyr[:, 2] * cr) * np.tan(pitch)
        pitch_rate = gyr[:, 1] * cr - gyr[:, 2] * sr
        step = max(1, round(1.0 / (dt * 2.0 * LOWPASS_HZ)))
        for est, meas, rate in ((roll, roll_acc, roll_rate), (pitch, pitch_acc, pitch_rate)):
            cols = _lowpass(np.column_stack([np.unwrap(est), meas, rate]), 1.0 / dt)
            idx = np.arange(0, cols.shape[0], step)
            ys.append((np.gradient(cols[:, 0], dt) - cols[:, 2])[idx])
            xs.append((cols[:, 1] - cols[:, 0])[idx])
    if not ys:
        return math.inf
    x, y = np.concatenate(xs), np.concatenate(ys)
    sol, _, rank, _ = np.linalg.lstsq(np.column_stack([x, np.ones_like(x)]), y, rcond=None)
    beta = float(sol[0]) if rank == 2 else 0.0
    return 1.0 / beta if beta > 1.0 / MAX_TAU_S else math.inf


def _jackknife(estimates: Sequence[F64Array]) -> F64Array:
    """Delete-one-block jackknife standard errors from the per-block estimates."""
    e = np.asarray(estimates, dtype=np.float64)
    k = e.shape[0]
    return np.asarray(np.sqrt((k - 1) / k * np.sum((e - e.mean(axis=0)) ** 2, axis=0)))


def fit_geometry(
    logs: Sequence[Mapping[Group, GroupChunk]], base: MowerGeometry | None = None
) -> GeometryFit:
    """Fit the geometry (see the module docstring) on fault-free logs whose IMU rows are in
    body axes. ``base``: the geometry in force before (profile or defaults), kept for what is
    not observable."""
    base = base if base is not None else MowerGeometry()
    parts = _gridded_parts(logs)
    notes: list[str] = []
    turning_s = float(
        sum(np.sum(np.abs(p["gz_raw"]) > TURN_RAD_S) * float(p["dt"][0]) for p in parts)
    )
    k = k_se = math.nan
    gyro_bias = np.zeros(len(parts))
    yaw = _yaw_system(parts) if parts else None
    n_rows = 0 if yaw is None else int(yaw.y.shape[0])
    if yaw is None:
        notes.append("no log with both IMU gyro and wheel speeds")
    elif n_rows < MIN_ROWS or not np.ptp(yaw.a[:, 0]) > 0.05:
        notes.append("the wheels never turned at different speeds")
    else:
        p, _ = yaw.fit()
        k, gyro_bias = float(p[0]), p[1:]
        k_se = float(
            _jackknife([yaw.fit(yaw.block != b)[0][:1] for b in range(JACKKNIFE_BLOCKS)])[0]
        )
    acc: _AccFit | None = None
    tau = attitude_filter_tau(logs)
    if parts and any("ax" in p for p in parts):
        for frame in FILTER_FRAMES if math.isfinite(tau) else FILTER_FRAMES[:1]:
            sysm = _acc_system(parts, gyro_bias, tau, frame)
            if sysm.y.shape[0] < MIN_ROWS:
                break
            p, rms = sysm.fit()
            if acc is not None and not rms < acc.rms:
                continue
            se = _jackknife([sysm.fit(sysm.block != b)[0][:3] for b in range(JACKKNIFE_BLOCKS)])
            acc = _AccFit(tau, p[:3], se, rms, int(sysm.y.shape[0]), frame)
    return _decide(base, k, k_se, acc, turning_s, n_rows, notes)


@dataclass
class _AccFit:
    tau_s: float
    p: F64Array  # r, x, y
    se: F64Array  # their jackknife standard errors
    rms: float
    n: int
    frame: str = "body"


def _decide(
    base: MowerGeometry,
    k: float,
    k_se: float,
    acc: _AccFit | None,
    turning_s: float,
    n_rows: int,
    notes: list[str],
) -> GeometryFit:
    """Which estimates are kept (see the module docstring), and the geometry in force."""
    ests: dict[str, Estimate] = {}
    if acc is None:
        r = r_se = x = y = x_se = y_se = math.nan
        no_pair = "no log with both IMU gyro and wheel speeds"
        acc_why = "not estimated: " + (
            no_pair
            if no_pair in notes
            else "no gravity-free acceleration (IMU accel or orientation missing)"
        )
    else:
        r, x, y = (float(v) for v in acc.p)
        r_se, x_se, y_se = (float(v) for v in acc.se)
        acc_why = ""
    if acc_why:
        ests["wheel_radius_m"] = Estimate(base.wheel_radius_m, math.nan, False, acc_why)
    elif not r_se > 0:
        why = "not estimated: the wheels never changed speed while turning or accelerating"
        ests["wheel_radius_m"] = Estimate(base.wheel_radius_m, math.nan, False, why)
    elif r > 0 and r_se < MAX_REL_STDERR * r:
        ests["wheel_radius_m"] = Estimate(
            r, r_se, True, "fitted: accelerations against the wheel speeds"
        )
    elif not r > NO_SIGNAL_STDERRS * r_se:  # zero, negative, or not told apart from zero
        why = (
            "not estimated: the accelerometer carries no usable signal of the wheels' "
            "speed changes (the fitted radius is not distinguishable from zero)"
        )
        ests["wheel_radius_m"] = Estimate(r, r_se, False, why)
    else:
        why = f"not estimated: stderr {r_se:.3g} m is not below {MAX_REL_STDERR:.0%} of {r:.4g} m"
        ests["wheel_radius_m"] = Estimate(r, r_se, False, why)
    radius = ests["wheel_radius_m"]
    r_use = radius.value if radius.kept else base.wheel_radius_m
    r_use_se = radius.stderr if radius.kept else 0.0
    if not (k == k and k > 0):
        why = "not estimated: " + (notes[-1] if notes else "yaw rate not explained by the wheels")
        ests["track_width_m"] = Estimate(base.track_width_m, math.nan, False, why)
    else:
        b = r_use / k
        b_se = b * math.hypot(k_se / k, r_use_se / r_use)
        src = "fitted: yaw rate against the wheel-speed difference, b = r / k"
        if not radius.kept:
            src += " with the radius in force (profile or default)"
        kept = b_se < MAX_TRACK_REL_STDERR * b
        why = (
            src
            if kept
            else (
                f"not estimated: stderr {b_se:.3g} m is not below "
                f"{MAX_TRACK_REL_STDERR:.0%} of {b:.4g} m"
            )
        )
        ests["track_width_m"] = Estimate(b, b_se, kept, why)
    for key, v, se in (("imu_offset_x_m", x, x_se), ("imu_offset_y_m", y, y_se)):
        if acc_why:
            ests[key] = Estimate(getattr(base, key), math.nan, False, acc_why)
        elif turning_s < MIN_TURN_S:
            why = f"not estimated: the logs turn for {turning_s:.0f} s (needs {MIN_TURN_S:.0f} s)"
            ests[key] = Estimate(v, se, False, why)
        elif not se < MAX_LEVER_STDERR_M:
            why = f"not estimated: stderr {se:.3g} m is not below {MAX_LEVER_STDERR_M} m"
            ests[key] = Estimate(v, se, False, why)
        elif acc is not None and not acc.rms < MAX_LEVER_RESIDUAL_M_S2:
            why = (
                f"not estimated: the accelerations are not explained well enough (residual "
                f"{acc.rms:.3g} m/s^2, needs < {MAX_LEVER_RESIDUAL_M_S2})"
            )
            ests[key] = Estimate(v, se, False, why)
        else:
            ests[key] = Estimate(v, se, True, "fitted: rigid-body terms of the accelerations")
    ests["imu_offset_z_m"] = Estimate(
        base.imu_offset_z_m, math.nan, False, "not estimated: planar driving does not show it"
    )
    geometry = MowerGeometry.from_table({k2: e.value for k2, e in ests.items() if e.kept}, base)
    return GeometryFit(
        geometry=geometry,
        estimates=ests,
        tau_s=acc.tau_s if acc is not None else math.inf,
        filter_frame=acc.frame if acc is not None else "",
        n_rows=n_rows,
        turning_s=turning_s,
        residual_sigma_m_s2=acc.rms if acc is not None else math.nan,
        notes=notes,
    )
