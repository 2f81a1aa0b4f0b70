"""Odometry detectors: body velocities that should be zero (Norin 2017 §2.3, §4.1, §6.2).

Valid motion of a differential-drive mower is straight along body x plus a yaw rate from the
wheel-speed difference (eq. 2.5, 2.7); the IMU sits on the rear axle between the drive wheels,
so its body velocities across and up are zero (the nonholonomic constraints, eq. 2.9). A lift,
a collision or a slip breaks them.

Two registered detectors:

``odometry`` (the thesis method, §4.1)
    Removes gravity with the IMU orientation (eq. 4.5), removes the accelerometer bias measured
    at rest, and integrates to body velocities (eq. 4.6, zero-order hold). The residuals are the
    body velocities ``vy_m_s`` and ``vz_m_s`` at the IMU rate. The bias is the mean over the
    first ``bias_window_s`` of settled standing (summed over standstills), or over what a
    standstill gathered when it ends with at least ``bias_min_s``; the residuals are NaN until
    then. A pure integrator drifts without
    bound, as the thesis found (§5.1.1); ``leak_tau_s > 0`` turns it into a leaky integrator
    (a first-order high-pass on velocity, time constant ``leak_tau_s``). With
    ``zero_at_standstill`` (opt-in) the velocity restarts at zero as each settled standstill
    begins (a zero-velocity update) and the bias is the running mean of this log's own
    settled-standing samples (the calibrated one, from another power-up, only until then).
    It ends the one endless alarm, but the drift between two stops still alarms: measured
    over 15 tuning quiet hours, 1818 false alarms instead of 15 (docs/detectors.md).

``odometry_kf`` (the improvement proposed in §6.2, default odometry)
    A Kalman filter on body velocity and accelerometer bias, ``[vx, vy, vz, bx, by, bz]``,
    driven by the gravity-compensated accelerometer (with the rotating-frame term
    ``-omega x v``, ``vx`` held over each wheel period), and updated at every wheel sample
    (18 Hz) with the velocity that valid motion implies: ``[r (w_l + w_r) / 2, 0, 0]``
    (not in a wheel period of partial free fall, mean vertical acceleration below
    ``-unloaded_accel_m_s2``: the wheels are off the ground, launched by a bump). The
    updates bound the integration drift and learn the accelerometer bias online (in the
    first seconds; ``bias_learn_s`` of no alarms). The vertical axis carries two more terms,
    ``c = [cx, cy]`` (m/s^2), for a constant tilt error of the orientation (an attitude
    filter's offset from a gyro bias, an IMU frame mounted askew): it adds ``cx up_x + cy
    up_y`` (``up``: world up in body axes) to the vertical gravity-free acceleration, nothing
    on flat ground and a sign that flips with the heading on a slope, so mowing up and down
    a slope teaches it (``tilt_sigma0_m_s2``, ``tilt_walk_m_s2_sqrt_s``; only from vertical
    innovations within ``tilt_gate_sigma`` of their sigma, not from bumps and lifts). Opt-in
    (off by default): on 12 tuning hours on steep rough slopes they removed the 5 false
    alarms of ``dz`` (16 -> 11), but on the 30 held-out hours the count stayed 14 and the
    thesis suite lost 4 of 134 driving faults (docs/detectors.md). With the wheels trusted
    (small measurement noise) each innovation is the velocity change the IMU saw during one
    wheel period and the wheels did not, so the test channels accumulate them with time
    constant ``accumulate_tau_s`` (leaky sums, exact across batches):

    * ``vx_m_s`` / ``vy_m_s``: along-track / lateral velocity the IMU saw and the wheels did
      not (a collision, a slip, a held mower; a side push),
    * ``dz_m``: the leaky double sum of the vertical innovations, an unexplained height
      change: a lift (bumps go up and down again, a lift stays up),
    * ``yaw_rate_rad_s``: ``gyro_z - r (w_r - w_l) / d`` (eq. 2.5).

    Each channel is standardised with its fault-free mean and spread for the current motion
    mode (standing / driving, from :mod:`mowerwatch.detectors.segments`), then evaluated. The
    residuals are autocorrelated and heavy-tailed (terrain), so when the threshold comes from
    ``false_alarms_per_hour`` the spread is raised until the threshold clears the largest
    fault-free residual of the calibration by ``tail_margin`` times the channel's
    ``<channel>_tail_factor`` (1.25 for ``vx``, 1.5 for the others); with ``shared_scale`` the
    larger of the two modes' spreads is used in both (standing spreads are tiny and would
    turn every put-down after a lift into an alarm). Opt-in climb gate
    (``climb_gate_current_factor`` > 0): no test on a steady climb with a wheel at the
    calibration's highest driving currents (``drive_current_p999_a``), where wheels slip at
    their traction limit (docs/detectors.md).

Specific force convention (REP-145): the accelerometer reads ``f = a - g_world`` in body axes,
``+9.82`` on z at rest, so the kinematic acceleration is ``a_body = f - g * up_body`` where
``up_body = R^T [0, 0, 1]`` is world up seen in body axes (R: body to world, from the IMU's
quaternion; see :func:`mowerwatch.geometry.gravity_free_accel`). Pitch follows
:mod:`mowerwatch.signals`: positive pitch = nose down.

Fault labels (decided at alarm onset and held while the alarm lasts), from the attitude change
over the last ``label_window_s`` and the channels' statistic/threshold ratios. ``odometry_kf``:
roll change above ``label_tilt_deg`` and above the pitch change -> ``lift_side``; ``dz`` the
largest ratio, or a pitch change above twice ``label_tilt_deg`` -> by the pitch change: nose
down (back raised) ``lift_back``, nose up ``lift_front``, else ``lift_whole``; otherwise a
horizontal gravity-free acceleration above ``impact_accel_m_s2`` within ``label_window_s``
-> ``collision`` (an impact or a push accelerates the body hard; a slide does not), else a
yaw-rate mismatch beyond its threshold with the body turning more than the wheels say (or the
other way round) -> ``collision`` (something else turns the mower), else, the wheels having
lost their grip (they turn more than the body, or ``vx``/``vy`` only): roll change above
half ``label_tilt_deg`` (and above the pitch change) -> ``lift_side``, nose down by more than
half ``label_tilt_deg`` -> ``lift_back``, ``dz`` above half its threshold -> ``lift_whole``,
else ``wheel_slip`` (a lifted back or mower in a turn spins its wheels without turning the
body; measured on the ``mowing`` suite, docs/results.md). ``odometry``: the same tilt rules,
then ``vz`` up -> ``lift_whole``, ``vy`` -> ``lift_side``, else ``external_force``. Measured
on the simulator (see docs/detectors.md): collisions peak at 8-44 m/s^2, slips at
0.5-1.5 m/s^2.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from mowerwatch.detectors.base import (
    CalibrationData,
    Detector,
    DetectorOutput,
    SettingValue,
    register,
)
from mowerwatch.detectors.common import (
    EVALUATIONS,
    Calibration,
    KeyedCalibration,
    Labels,
    MowerGeometry,
    ResidualTest,
    Settings,
    Settle,
    param,
    setting,
)
from mowerwatch.detectors.envelope import Envelope, EnvelopeTally
from mowerwatch.detectors.evaluation import (
    Debounce,
    Evaluator,
    make_evaluator,
)
from mowerwatch.detectors.running import WindowRange
from mowerwatch.detectors.segments import (
    NO_RUN_NS,
    NS_PER_S,
    MotionState,
    SegmentRules,
    motion_flags,
    speed_turn,
)
from mowerwatch.errors import CalibrationError, ConfigError
from mowerwatch.geometry import (
    QUAT_FIELDS,
    LeverArm,
    gravity_free_accel,
    pitch_roll_rad,
    up_in_body,
)
from mowerwatch.signals import (
    Batch,
    BoolArray,
    F64Array,
    Fault,
    Group,
    GroupChunk,
    I8Array,
    I64Array,
    fault_code,
)

ACCEL_COLS = ("accel_x_m_s2", "accel_y_m_s2", "accel_z_m_s2")
GYRO_COLS = ("gyro_x_rad_s", "gyro_y_rad_s", "gyro_z_rad_s")


# --------------------------------------------------------------------------- time helpers


def dt_seconds(t_ns: I64Array, last_t_ns: int | None) -> F64Array:
    """Sample intervals in s ending at each sample (0 for the first sample of a stream)."""
    prev = np.empty_like(t_ns)
    if t_ns.shape[0]:
        prev[0] = t_ns[0] if last_t_ns is None else last_t_ns
        prev[1:] = t_ns[:-1]
    return (t_ns - prev).astype(np.float64) / NS_PER_S


# --------------------------------------------------------------------------- labelling


class AttitudeHistory:
    """Pitch and roll at the last ``n`` evaluation instants, for attitude-change labels."""

    def __init__(self, n: int) -> None:
        self.n = max(int(n), 1)
        self.reset()

    def reset(self) -> None:
        """Forget the history."""
        self._pitch = np.full(self.n, np.nan)
        self._roll = np.full(self.n, np.nan)

    def change(self, pitch_rad: F64Array, roll_rad: F64Array) -> tuple[F64Array, F64Array]:
        """Change of pitch and roll at each new instant relative to ``n`` instants earlier."""
        p = np.concatenate((self._pitch, pitch_rad))
        r = np.concatenate((self._roll, roll_rad))
        self._pitch = p[-self.n :].copy()
        self._roll = r[-self.n :].copy()
        m = pitch_rad.shape[0]
        return p[self.n :] - p[:m], r[self.n :] - r[:m]


def tilt_label(d_pitch_rad: float, d_roll_rad: float, tilt_rad: float) -> Fault | None:
    """Lift label from an attitude change, or None when the attitude hardly changed."""
    if not (np.isfinite(d_pitch_rad) and np.isfinite(d_roll_rad)):
        return None
    if abs(d_roll_rad) > tilt_rad and abs(d_roll_rad) > abs(d_pitch_rad):
        return Fault.LIFT_SIDE
    if d_pitch_rad > tilt_rad:
        return Fault.LIFT_BACK
    if d_pitch_rad < -tilt_rad:
        return Fault.LIFT_FRONT
    return None


@dataclass
class FaultLatch:
    """Holds the fault code decided at alarm onset while the alarm lasts."""

    code: int = 0

    def apply(self, alarm: BoolArray, onset_code: Callable[[int], int]) -> I8Array:
        """Fault codes per instant; ``onset_code(i)`` decides the code at an onset index."""
        n = alarm.shape[0]
        if n == 0:
            return np.empty(0, dtype=np.int8)
        prev = np.concatenate(([self.code > 0], alarm[:-1]))
        onsets = np.flatnonzero(alarm & ~prev)
        run_codes = np.array([self.code] + [int(onset_code(int(i))) for i in onsets])
        run_id = np.cumsum(alarm & ~prev)  # 0 = the run carried over from the last batch
        out = np.where(alarm, run_codes[run_id], 0).astype(np.int8)
        self.code = int(out[-1])
        return out


def channel_evaluators(
    kind: str,
    means: dict[str, float],
    sigmas: dict[str, float],
    alpha: float | None,
    false_alarms_per_hour: float,
    rate_hz: float,
    threshold_scale: float = 1.0,
) -> dict[str, Evaluator]:
    """One evaluator per residual channel; ``alpha`` None derives it from the target rate
    ``false_alarms_per_hour`` at ``rate_hz``; every threshold times ``threshold_scale``."""
    return {
        k: make_evaluator(
            kind,
            sigma=sigmas[k],
            sample_rate_hz=rate_hz,
            mean=means[k],
            alpha=alpha,
            false_alarms_per_hour=false_alarms_per_hour,
            threshold_scale=threshold_scale,
        )
        for k in sigmas
    }


# --------------------------------------------------------------------------- settings


@dataclass(frozen=True, kw_only=True)
class OdometrySettings(ResidualTest, Settle, Labels):
    """Settings of :class:`OdometryDetector` (see the module docstring)."""

    detector: ClassVar[str] = "odometry"
    evaluation: str = setting("cusum", choices=EVALUATIONS)
    settle_s: float = setting(0.5, "s", ge=0.0)
    leak_tau_s: float = setting(0.0, "s", ge=0.0, doc="0: the thesis's pure integrator")
    imu_rate_hz: float = setting(180.0, "Hz", gt=0.0)
    bias_window_s: float = setting(2.0, "s", gt=0.0)
    bias_min_s: float = setting(0.5, "s", gt=0.0)
    zero_at_standstill: bool = setting(
        False,
        doc="velocity back to zero as each settled standstill begins, bias from the log's "
        "own standing samples (False: the thesis's one integration over the whole log)",
    )

    def check(self) -> None:
        if not self.bias_min_s <= self.bias_window_s:
            raise self.error(
                f"bias_min_s = {self.bias_min_s!r} must be <= "
                f"bias_window_s = {self.bias_window_s!r}"
            )


@dataclass(frozen=True, kw_only=True)
class OdometryKalmanSettings(ResidualTest, Labels):
    """Settings of :class:`OdometryKalmanDetector` (see the module docstring)."""

    detector: ClassVar[str] = "odometry_kf"
    accel_noise_m_s2: float = setting(1.0, "m/s^2", gt=0.0)
    bias_walk_m_s2_sqrt_s: float = setting(0.01, "m/s^2/sqrt(s)", ge=0.0)
    bias_sigma0_m_s2: float = setting(0.2, "m/s^2", ge=0.0)
    tilt_sigma0_m_s2: float = setting(
        0.0,
        "m/s^2",
        ge=0.0,
        doc="start spread of the tilt terms (g times the orientation's tilt error, per unit "
        "of world up along body x and y) in the vertical acceleration; 0 (with "
        "tilt_walk_m_s2_sqrt_s = 0): no tilt terms. Opt-in: 0.03 for a few mrad, 0.1 for "
        "an IMU a degree or two askew",
    )
    tilt_walk_m_s2_sqrt_s: float = setting(0.0, "m/s^2/sqrt(s)", ge=0.0)
    tilt_gate_sigma: float = setting(
        3.0,
        "1",
        gt=0.0,
        doc="the tilt terms learn only from vertical innovations within this many of their "
        "predicted sigmas (not from bumps and lifts)",
    )
    wheel_speed_sigma_m_s: float = setting(0.01, "m/s", gt=0.0)
    lateral_sigma_m_s: float = setting(0.005, "m/s", gt=0.0)
    imu_rate_hz: float = setting(180.0, "Hz", gt=0.0)
    wheel_rate_hz: float = setting(18.0, "Hz", gt=0.0)
    min_alarm_s: float = setting(0.0, "s", ge=0.0)
    accumulate_tau_s: float = setting(0.5, "s", gt=0.0)
    tail_margin: float = setting(1.25, "1", ge=0.0)
    vx_tail_factor: float = setting(
        1.0,
        "1",
        gt=0.0,
        doc="the vx channel's margin is tail_margin times this (1: vx finds the slips)",
    )
    vy_tail_factor: float = setting(
        1.2,
        "1",
        gt=0.0,
        doc="the same for vy; 1.2 (a margin of 1.5) was chosen on tuning data "
        "(benchmarks/bench_threshold_rules.py, docs/results_history.md stop 22)",
    )
    dz_tail_factor: float = setting(1.2, "1", gt=0.0, doc="the same for dz")
    yaw_rate_tail_factor: float = setting(1.2, "1", gt=0.0, doc="the same for the yaw rate")
    bias_learn_s: float = setting(5.0, "s", ge=0.0, doc="no alarms while the bias is learnt")
    shared_scale: bool = setting(True)
    impact_accel_m_s2: float = setting(4.0, "m/s^2", gt=0.0)
    yaw_while_starting: bool = setting(
        False, doc="test the yaw rate in the first second of a straight run too"
    )
    unloaded_accel_m_s2: float = setting(
        2.5,
        "m/s^2",
        gt=0.0,
        doc="a wheel period whose mean vertical acceleration is below minus this has no "
        "ground contact: no wheel update",
    )
    climb_gate_grade: float = setting(
        0.05,
        "1",
        ge=0.0,
        doc="the climb gate holds the test while the mower climbs steeper than this (world "
        "up along body x: the sine of the climb; 0.05 = 2.9 deg) with a wheel at "
        "climb_gate_current_factor x drive_current_p999_a or more",
    )
    climb_gate_pitch_rad: float = setting(
        0.06,
        "rad",
        ge=0.0,
        doc="the climb gate holds only where the body pitched (turned about its own y axis: "
        "gyro, integrated) by less than this within climb_gate_window_s: a lift turns the "
        "nose against the ground (a 5 deg front lift by 0.087 rad), a turn on a plane slope "
        "does not, however much it changes the climb",
    )
    climb_gate_window_s: float = setting(1.5, "s", gt=0.0)
    climb_gate_current_factor: float = setting(
        0.0,
        "1",
        ge=0.0,
        doc="the climb gate's current, in units of the calibration's drive_current_p999_a "
        "(a drive wheel at its traction limit on a climb slips); 0: no gate (the default: "
        "opt-in, 1 to use it; docs/detectors.md, odometry_kf)",
    )


@dataclass(frozen=True, kw_only=True)
class OdometryCalibration(Calibration):
    """Calibration of :class:`OdometryDetector` (what its ``fit`` writes). Without an
    ``accel_bias_m_s2`` the bias is measured at rest in the log."""

    detector: ClassVar[str] = "odometry"
    accel_bias_m_s2: tuple[float, ...] | None = param(None, "m/s^2", kind=tuple)
    vy_sigma_m_s: float = param(0.05, "m/s")
    vz_sigma_m_s: float = param(0.05, "m/s")
    vy_mean_m_s: float = param(0.0, "m/s")
    vz_mean_m_s: float = param(0.0, "m/s")
    imu_filter_tau_s: float = param(-1.0, "s")
    """The IMU's attitude-filter time constant for the lever-arm compensation (-1: none)."""


# --------------------------------------------------------------------------- plain integrator


@register
class OdometryDetector(Detector):
    """Integrated body velocities Vy, Vz as residuals (Norin 2017 §4.1, eq. 4.5-4.6)."""

    name: ClassVar[str] = "odometry"
    calibration_keys: ClassVar[str] = (
        r"accel_bias_m_s2|accel_noise_m_s2|(?:vy|vz)_(?:mean|sigma)_m_s|imu_filter_tau_s"
    )
    in_combined = False  # drifts (thesis §5.1.1): kept for comparison only
    title: ClassVar[str] = "Integrated accelerometer body velocities Vy, Vz (thesis §4.1)"
    requires: ClassVar[dict[Group, tuple[str, ...]]] = {
        Group.IMU: (*ACCEL_COLS, *QUAT_FIELDS),
        Group.CMD: ("linear_m_s", "angular_rad_s"),
    }
    thesis_ref: ClassVar[str] = "Norin 2017 §4.1, eq. 4.5-4.6"

    DEFAULT_SIGMA_M_S: ClassVar[float] = 0.05

    settings_type: ClassVar[type[Settings]] = OdometrySettings
    calibration_type: ClassVar[type[Calibration]] = OdometryCalibration
    config: OdometrySettings
    warmup_s: ClassVar[float] = 3.0
    """3.0 s measured by scripts/clip_warmup.py (2.5 s by the formula below): ``settle_s +
    bias_window_s`` of standing before the bias is known; residuals are NaN until then."""

    def __init__(
        self,
        *,
        calibration: Mapping[str, Any] | Calibration | None = None,
        geometry: MowerGeometry | None = None,
        **settings: Any,
    ) -> None:
        super().__init__(calibration=calibration, geometry=geometry, **settings)
        cfg = self.config
        cal = OdometryCalibration.from_table(self.calibration)
        self.cal = cal
        bias = cal.accel_bias_m_s2
        self._cal_bias = None if bias is None else np.asarray(bias, dtype=np.float64)
        self.sigma_m_s = {"vy": cal.vy_sigma_m_s, "vz": cal.vz_sigma_m_s}
        self.mean_m_s = {"vy": cal.vy_mean_m_s, "vz": cal.vz_mean_m_s}
        self._lambda = (
            1.0 if cfg.leak_tau_s == 0 else float(np.exp(-1.0 / (cfg.imu_rate_hz * cfg.leak_tau_s)))
        )
        self._motion = MotionState(
            SegmentRules(
                settle_s=cfg.settle_s,
                wheel_radius_m=self.geometry.wheel_radius_m,
                track_width_m=self.geometry.track_width_m,
            )
        )
        self._hist = AttitudeHistory(round(cfg.label_window_s * cfg.imu_rate_hz))
        self._lever = lever_arm(self.geometry, cal.imu_filter_tau_s)
        self.reset()

    @property
    def residual_names(self) -> tuple[str, ...]:
        return ("vy_m_s", "vz_m_s")

    @property
    def statistic_names(self) -> tuple[str, ...]:
        return ("vy", "vz")

    def derived(self) -> dict[str, SettingValue]:
        s: dict[str, SettingValue] = {
            "vy_sigma_m_s": self.sigma_m_s["vy"],
            "vz_sigma_m_s": self.sigma_m_s["vz"],
        }
        if self._cal_bias is not None:
            for ax, b in zip("xyz", self._cal_bias, strict=True):
                s[f"accel_bias_{ax}_m_s2"] = float(b)
        return s

    def reset(self) -> None:
        self._motion.reset()
        self._hist.reset()
        self._lever.reset()
        self._last_t_ns: int | None = None
        self._v_m_s = np.zeros(3)
        self._bias = np.zeros(3) if self._cal_bias is None else self._cal_bias.copy()
        self._bias_known = self._cal_bias is not None
        self._bias_rows: list[F64Array] = []
        self._bias_time_ns = 0
        self._was_standing = False
        self._rest_sum = np.zeros(3)  # sum of the log's settled-standing accelerations
        self._rest_n = 0  # their count
        self._rest_ns = 0  # and their time, ns
        self._rest_known = False  # the log's own bias in use (zero_at_standstill)
        cfg = self.config
        self._tests = channel_evaluators(
            cfg.evaluation,
            self.mean_m_s,
            self.sigma_m_s,
            cfg.alpha,
            cfg.false_alarms_per_hour,
            cfg.imu_rate_hz,
            cfg.threshold_scale,
        )
        self._latch = FaultLatch()
        self._alarm = False

    @property
    def alarm(self) -> bool:
        return self._alarm

    def _integrate(self, a_dt: F64Array) -> F64Array:
        """Run eq. 4.6 (leaky when lambda < 1) on increments, carrying the state exactly."""
        if a_dt.shape[0] == 0:
            return np.empty((0, 3))
        if self._lambda == 1.0:  # plain sum: the same additions as the filter, in order
            v = np.cumsum(np.concatenate((self._v_m_s[None, :], a_dt)), axis=0)[1:]
        else:
            from scipy.signal import lfilter  # only the leaky integrator needs it

            zi = (self._lambda * self._v_m_s)[None, :]
            v, _ = lfilter([1.0], [1.0, -self._lambda], a_dt, axis=0, zi=zi)
        self._v_m_s = v[-1].copy()
        return np.asarray(v, dtype=np.float64)

    def update(self, batch: Batch) -> DetectorOutput:
        imu = batch[Group.IMU]
        n = len(imu)
        if n == 0:
            return DetectorOutput.empty()
        t = imu.t_ns
        dt = dt_seconds(t, self._last_t_ns)
        self._last_t_ns = int(t[-1])
        quat = imu.cols(*QUAT_FIELDS)
        acc = gravity_free_accel(imu.cols(*ACCEL_COLS), quat)
        acc = self._lever.to_axle(acc, imu.cols(*GYRO_COLS), dt)
        bad = ~np.all(np.isfinite(acc), axis=1)
        acc = np.where(bad[:, None], 0.0, acc)  # a missing sample adds nothing
        standing = self._motion.update(batch, t).standing
        prev_standing = np.concatenate(([self._was_standing], standing[:-1]))
        ends = ~standing & prev_standing
        self._was_standing = bool(standing[-1])
        if self.config.zero_at_standstill:
            v = self._zupt_velocity(acc, dt, standing, standing & ~prev_standing, ends, bad)
            return self._evaluate(t, quat, v)
        split = n
        known_from = self._bias_known
        if not self._bias_known:
            elig = standing & ~bad
            # integer ns so that the window closes at the same sample however the log is cut
            dt_ns = np.round(dt * NS_PER_S).astype(np.int64)
            cum_ns = self._bias_time_ns + np.cumsum(np.where(elig, dt_ns, 0))
            # the window is full, or a standstill ended with at least bias_min_s gathered
            # (cum_ns at a non-standing sample is the time gathered before it)
            full = elig & (cum_ns >= round(self.config.bias_window_s * NS_PER_S))
            short = ends & (cum_ns >= round(self.config.bias_min_s * NS_PER_S))
            done = np.flatnonzero(full | short)
            last = int(done[0]) if done.size else n - 1
            self._bias_rows.append(acc[: last + 1][elig[: last + 1]])
            self._bias_time_ns = int(cum_ns[last])
            if done.size:
                self._bias = np.concatenate(self._bias_rows).mean(axis=0)
                self._bias_known = True
                self._bias_rows = []
                split = last + 1
        v = self._integrate((acc[:split] - self._bias) * dt[:split, None])
        if self._bias_known and not known_from:
            # the bias became known at sample split-1: integrate afresh from there, also
            # when that was the batch's last sample (the next batch starts from zero)
            self._v_m_s = np.zeros(3)
            if split < n:
                rest = self._integrate((acc[split:] - self._bias) * dt[split:, None])
                v = np.concatenate((v, rest))
        if not known_from:
            v[:split] = np.nan  # the thesis removes the bias measured at rest first
        v[bad] = np.nan
        return self._evaluate(t, quat, v)

    def _zupt_velocity(
        self,
        acc: F64Array,
        dt: F64Array,
        standing: BoolArray,
        starts: BoolArray,
        ends: BoolArray,
        bad: BoolArray,
    ) -> F64Array:
        """Body velocities, m/s (n, 3), integrated from zero at the start of each settled
        standstill (the mower is at rest there, so the velocity is known: a zero-velocity
        update), with the bias the running mean of this log's settled-standing
        accelerations once ``bias_window_s`` of them (or a standstill of ``bias_min_s``)
        are in (before: the calibration's bias if any, else NaN velocities). The bias of an
        accelerometer changes from one power-up to the next, so a calibrated one leaves a
        residual that a pure integrator turns into a drift without bound: one alarm that
        never ends (measured: 1.0 per hour, alarming 92-97 % of every fault-free hour)."""
        n = acc.shape[0]
        elig = standing & ~bad
        dt_ns = np.round(dt * NS_PER_S).astype(np.int64)
        cum_ns = self._rest_ns + np.cumsum(np.where(elig, dt_ns, 0))
        cnt = self._rest_n + np.cumsum(elig)
        # summed in sample order from the carried sum: the same additions however it is cut
        rows = np.where(elig[:, None], acc, 0.0)
        sums = np.cumsum(np.concatenate((self._rest_sum[None, :], rows)), axis=0)[1:]
        full = elig & (cum_ns >= round(self.config.bias_window_s * NS_PER_S))
        short = ends & (cum_ns >= round(self.config.bias_min_s * NS_PER_S))
        known = self._rest_known | np.logical_or.accumulate(full | short)
        own = sums / np.maximum(cnt, 1)[:, None]
        fallback = np.full(3, np.nan) if self._cal_bias is None else self._cal_bias
        bias = np.where(known[:, None], own, fallback)
        # integrate afresh where a standstill starts and where the log's bias takes over
        first_own = known & ~np.concatenate(([self._rest_known], known[:-1]))
        reset = starts | first_own
        inc = np.where(bad[:, None], 0.0, (acc - bias) * dt[:, None])
        inc[reset] = 0.0
        v = np.empty((n, 3))
        cuts = np.flatnonzero(reset)
        for a, b in itertools.pairwise([0, *cuts[cuts > 0].tolist(), n]):
            if reset[a]:
                self._v_m_s = np.zeros(3)
            v[a:b] = self._integrate(inc[a:b])
        self._rest_sum = sums[-1].copy()
        self._rest_n = int(cnt[-1])
        self._rest_ns = int(cum_ns[-1])
        self._rest_known = bool(known[-1])
        v[bad | ~np.isfinite(bias[:, 0])] = np.nan
        return v

    def _evaluate(self, t: I64Array, quat: F64Array, v: F64Array) -> DetectorOutput:
        """Tests, labels and the output for the body velocities ``v`` m/s (n, 3)."""
        n = t.shape[0]
        residuals = {"vy_m_s": v[:, 1], "vz_m_s": v[:, 2]}
        stats: dict[str, F64Array] = {}
        thr: dict[str, F64Array] = {}
        alarm = np.zeros(n, dtype=bool)
        for key in ("vy", "vz"):
            ev = self._tests[key].update(residuals[f"{key}_m_s"])
            stats[key], thr[key] = ev.statistic, ev.threshold
            alarm |= ev.alarm
        d_pitch, d_roll = self._hist.change(*pitch_roll_rad(quat))
        tilt = np.deg2rad(self.config.label_tilt_deg)

        def onset(i: int) -> int:
            lab = tilt_label(float(d_pitch[i]), float(d_roll[i]), tilt)
            if lab is None:
                ratio_y = stats["vy"][i] / thr["vy"][i]
                ratio_z = stats["vz"][i] / thr["vz"][i]
                if ratio_z >= ratio_y and v[i, 2] > 0:
                    lab = Fault.LIFT_WHOLE
                elif ratio_y > ratio_z:
                    lab = Fault.LIFT_SIDE
                else:
                    lab = Fault.EXTERNAL_FORCE
            return fault_code(lab)

        codes = self._latch.apply(alarm, onset)
        self._alarm = bool(codes[-1] > 0)
        return DetectorOutput(
            t_ns=t.copy(), residuals=residuals, statistics=stats, thresholds=thr, fault_code=codes
        )

    @classmethod
    def fit(
        cls, data: CalibrationData, *, settings: dict[str, SettingValue] | None = None
    ) -> dict[str, Any]:
        """Accelerometer bias at rest and the fault-free spread of the integrated Vy, Vz.

        Needs in at least one log a standing-still stretch (zero command) longer than
        ``settle_s + bias_window_s`` of the defaults.
        """
        det = cls(geometry=data.geometry, **data.rate_settings(cls))
        cfg = det.config
        rules = SegmentRules(
            settle_s=cfg.settle_s,
            wheel_radius_m=det.geometry.wheel_radius_m,
            track_width_m=det.geometry.track_width_m,
        )
        rows = []
        for log in data.logs:
            imu = log.get(Group.IMU)
            if imu is None or not len(imu):
                continue
            flags = motion_flags(log, imu.t_ns, rules)
            acc = gravity_free_accel(imu.cols(*ACCEL_COLS), imu.cols(*QUAT_FIELDS))
            keep = flags.standing.copy()
            keep &= np.all(np.isfinite(acc), axis=1)
            rows.append(acc[keep])
        stand = np.concatenate(rows) if rows else np.empty((0, 3))
        if stand.shape[0] < cfg.bias_window_s * cfg.imu_rate_hz / 4:
            raise CalibrationError(
                f"{cls.name}: no standing-still segment (zero command for more than "
                f"{cfg.settle_s + cfg.bias_window_s:.1f} s with IMU accel and quaternion)"
            )
        bias = stand.mean(axis=0)
        out: dict[str, Any] = {
            "accel_bias_m_s2": [float(b) for b in bias],
            "accel_bias_m_s2_unit": "m/s^2",
            "accel_bias_m_s2_stderr": [float(s) for s in stand.std(axis=0) / np.sqrt(len(stand))],
            "accel_noise_m_s2": [float(s) for s in stand.std(axis=0)],
            "accel_noise_m_s2_unit": "m/s^2",
            "imu_filter_tau_s": imu_filter_tau_s(data.logs),
            "imu_filter_tau_s_unit": "s",
            "n_samples": int(stand.shape[0]),
        }
        vel: list[F64Array] = []
        for log in data.logs:
            d = cls(
                calibration=out,
                geometry=data.geometry,
                **{**data.rate_settings(cls), **(settings or {})},
            )
            o = d.update(whole_log_batch(log))
            if len(o):
                vel.append(np.column_stack((o.residuals["vy_m_s"], o.residuals["vz_m_s"])))
        allv = np.concatenate(vel) if vel else np.zeros((0, 2))
        allv = allv[np.all(np.isfinite(allv), axis=1)]
        for j, key in enumerate(("vy", "vz")):
            out[f"{key}_mean_m_s"] = float(np.mean(allv[:, j])) if len(allv) else 0.0
            out[f"{key}_mean_m_s_unit"] = "m/s"
            out[f"{key}_sigma_m_s"] = float(np.std(allv[:, j])) if len(allv) else 0.05
            out[f"{key}_sigma_m_s_unit"] = "m/s"
        out["residual_sigma"] = max(out["vy_sigma_m_s"], out["vz_sigma_m_s"])
        return out


def lever_arm(geometry: MowerGeometry, filter_tau_s: float | None = None) -> LeverArm:
    """The IMU's lever arm from the rear-axle midpoint (``[mower]`` ``imu_offset_*_m``), by
    which both detectors move the IMU's accelerations to the axle before comparing them
    with the wheels (:class:`~mowerwatch.geometry.LeverArm`), with the IMU's attitude-filter
    time constant ``filter_tau_s`` (s; None or a negative value: none, the whole terms)."""
    tau = math.inf if filter_tau_s is None or filter_tau_s < 0 else filter_tau_s
    return LeverArm(
        (geometry.imu_offset_x_m, geometry.imu_offset_y_m, geometry.imu_offset_z_m), tau
    )


def imu_filter_tau_s(logs: list[dict[Group, Any]]) -> float:
    """The IMU's attitude-filter time constant, s, from calibration logs (-1: none), as
    :func:`mowerwatch.geometry_fit.attitude_filter_tau` finds it; written by both fits as
    ``imu_filter_tau_s``."""
    from mowerwatch.geometry_fit import attitude_filter_tau

    tau = attitude_filter_tau(logs)
    return tau if math.isfinite(tau) else -1.0


WHEEL_DELAY_MAX_S = 0.5
"""Largest wheel-behind-IMU delay :func:`wheel_delay_s` searches, s."""

WHEEL_DELAY_MIN_GAIN = 0.1
"""A fitted wheel delay is kept only if it lowers the yaw-rate mismatch's RMS by this
fraction against no delay; else 0 (on the simulator's logs the best delay is within one IMU
sample of 0 and gains nothing)."""


def wheel_delay_s(logs: list[dict[Group, Any]], geometry: MowerGeometry) -> tuple[float, float]:
    """How far the wheel samples lag the IMU, s, and the RMS gain it gives (fraction).

    A log's wheel and IMU messages may be stamped at different points of the pipeline (a
    robot's odometry published from its controller lags its IMU by a few hundred
    milliseconds on some robots). For each candidate delay ``d`` (steps of one IMU period,
    at least 5 ms, from 0 up to :data:`WHEEL_DELAY_MAX_S`; an IMU behind the wheels is not
    searched: waiting for its rows would hold every wheel sample back) the gyro's mean yaw
    rate over each wheel period, shifted back by ``d``, is compared with the wheels' yaw rate
    ``r (w_r - w_l) / track`` where either is moving; the ``d`` with the least RMS
    difference is returned if it beats ``d = 0`` by :data:`WHEEL_DELAY_MIN_GAIN`, else 0.
    """
    parts: list[tuple[F64Array, F64Array, F64Array, F64Array, BoolArray]] = []
    rate = 0.0
    for log in logs:
        imu, wheels = log.get(Group.IMU), log.get(Group.WHEELS)
        if imu is None or wheels is None or len(imu) < 3 or len(wheels) < 3:
            continue
        gz = imu.col("gyro_z_rad_s")
        ok = np.isfinite(gz)
        if ok.sum() < 3:
            continue
        t0 = int(imu.t_ns[ok][0])
        ti = (imu.t_ns[ok] - t0) * 1e-9
        # integral of the gyro's yaw rate, each row covering the interval ending at it
        g = np.concatenate(([0.0], np.cumsum(gz[ok][1:] * np.diff(ti))))
        tw = (wheels.t_ns - t0) * 1e-9
        w_l, w_r = wheels.col("speed_left_rad_s"), wheels.col("speed_right_rad_s")
        yw = geometry.wheel_radius_m * (w_r - w_l) / geometry.track_width_m
        moving = (np.abs(yw) > 0.05) | (np.abs(geometry.wheel_radius_m * (w_l + w_r) / 2) > 0.05)
        inside = (tw - WHEEL_DELAY_MAX_S > ti[0]) & (tw + WHEEL_DELAY_MAX_S < ti[-1])
        per = np.diff(tw)
        use = inside[1:] & inside[:-1] & moving[1:] & np.isfinite(yw[1:]) & (per > 0)
        parts.append((ti, g, tw, yw, use))
        rate = max(rate, 1.0 / float(np.median(np.diff(ti))))
    if not parts or rate <= 0:
        return 0.0, 0.0
    step = max(1.0 / rate, 0.005)
    n = int(WHEEL_DELAY_MAX_S / step)
    cands = np.arange(0, n + 1) * step
    sq = np.zeros(cands.shape[0])
    count = 0
    for ti, g, tw, yw, use in parts:
        per = np.diff(tw)[use]
        count += int(use.sum())
        for j, d in enumerate(cands.tolist()):
            gq = np.interp(tw - d, ti, g)
            diff = np.diff(gq)[use] / per - yw[1:][use]
            sq[j] += float(np.sum(diff**2))
    if count < 20:
        return 0.0, 0.0
    best = int(np.argmin(sq))  # candidate 0 is no delay
    if sq[0] <= 0:
        return 0.0, 0.0
    gain = 1.0 - float(np.sqrt(sq[best] / sq[0]))
    return (float(cands[best]), gain) if gain >= WHEEL_DELAY_MIN_GAIN else (0.0, gain)


def _envelope(
    batches: Sequence[Batch],
    mode: I64Array,
    warm: BoolArray,
    rules: SegmentRules,
    rate_hz: float,
) -> dict[str, float | str]:
    """The ``envelope_*`` keys of :class:`~mowerwatch.detectors.envelope.Envelope` from the
    calibration batches' wheel speeds (``mode`` and ``warm``: per wheel sample of all
    batches in order; ``rate_hz``: the wheel rate)."""
    motion = [speed_turn(b[Group.WHEELS], rules) for b in batches]
    speed = np.concatenate([v for v, _ in motion]) if motion else np.empty(0)
    yaw = np.concatenate([w for _, w in motion]) if motion else np.empty(0)
    env = Envelope.fit(speed[warm], yaw[warm], mode[warm], MODES, MODES.index("driving"), rate_hz)
    return env.to_table()


def whole_log_batch(log: dict[Group, Any]) -> Batch:
    """One batch holding a whole calibration log."""
    chunks = {g: log.get(g) or GroupChunk.empty(g) for g in Group}
    ts = [int(c.t_ns[0]) for c in chunks.values() if len(c)]
    te = [int(c.t_ns[-1]) for c in chunks.values() if len(c)]
    if not ts:
        return Batch(0, 0, chunks)
    return Batch(min(ts) - 1, max(te), chunks)


def drive_current_p999_a(batches: Sequence[Batch], driving: Sequence[BoolArray]) -> float:
    """The 99.9th percentile of the larger wheel current (A) over the wheel samples marked
    ``driving`` (one mask per batch), -1.0 where no such sample has a current."""
    vals = [
        np.fmax(b[Group.WHEELS].col("current_left_a"), b[Group.WHEELS].col("current_right_a"))[d]
        for b, d in zip(batches, driving, strict=True)
        if len(b[Group.WHEELS])
    ]
    cur = np.concatenate(vals) if vals else np.empty(0)
    cur = cur[np.isfinite(cur)]
    return float(np.quantile(cur, 0.999)) if cur.size else -1.0


# --------------------------------------------------------------------------- Kalman filter

MODES: tuple[str, ...] = ("standing", "driving", "starting")
"""Motion modes with their own residual statistics (index 0, 1 and 2). ``starting``: the
first ``settle_s`` of a straight run while driving (setting off after a stop, a turn on the
spot or an arc), where the wheels may briefly slide on a slope while the body's yaw and
speed catch up with them (measured: every yaw-rate false alarm of 15 fault-free tuning hours
fell 0.4-0.6 s into a straight run; docs/detectors.md)."""

DEFAULT_KF_SIGMA: dict[str, tuple[float, float, float]] = {
    "vx": (0.025, 0.026, 0.026),
    "vy": (0.0015, 0.008, 0.008),
    "dz": (0.0011, 0.0018, 0.0018),
    "yaw_rate": (0.0104, 0.0106, 0.0106),
}
"""Uncalibrated spread of each channel (m/s, m/s, m, rad/s) while standing, driving and
starting, rounded from a calibration on 20 min of the simulator's fault-free logs (mixed,
slopes, rough) with the default filter settings (starting: the driving figure)."""

DEFAULT_KF_PEAK: dict[str, tuple[float, float, float]] = {
    "vx": (0.10, 0.16, 0.16),
    "vy": (0.004, 0.06, 0.06),
    "dz": (0.0054, 0.019, 0.019),
    "yaw_rate": (0.033, 0.055, 0.055),
}
"""Uncalibrated largest fault-free ``|residual - mean|`` per channel and mode (same source)."""

CHANNEL_UNITS: dict[str, str] = {"vx": "m/s", "vy": "m/s", "dz": "m", "yaw_rate": "rad/s"}

ENVELOPE_KEYS = (
    r"envelope_(?:standing_s|driving_s|starting_s|speed_min_m_s|speed_max_m_s|"
    r"yaw_rate_max_rad_s)"
)
"""The calibration keys of the motion the calibration covered (:mod:`.envelope`)."""

GRIP_LOST_DZ_RATIO = 0.5
"""``dz`` statistic/threshold ratio above which an onset without impact whose wheels lost
their grip is a whole lift rather than a slip (a slip does not raise the body)."""


@dataclass(frozen=True, kw_only=True)
class OdometryKalmanCalibration(KeyedCalibration):
    """Calibration of :class:`OdometryKalmanDetector` (what its ``fit`` writes): the
    accelerometer bias the filter starts from (else zero) and each channel's fault-free
    ``<channel>_<mode>_mean`` / ``_sigma`` / ``_peak`` (else :data:`DEFAULT_KF_SIGMA` and
    :data:`DEFAULT_KF_PEAK`)."""

    detector: ClassVar[str] = "odometry_kf"
    keyed_pattern: ClassVar[str] = (
        r"(?:vx|vy|dz|yaw_rate)_(?:standing|driving|starting)_(?:mean|sigma|peak)|" + ENVELOPE_KEYS
    )
    accel_bias_m_s2: tuple[float, ...] | None = param(None, "m/s^2", kind=tuple)
    imu_filter_tau_s: float = param(-1.0, "s")
    """The IMU's attitude-filter time constant for the lever-arm compensation (-1: none)."""
    wheel_delay_s: float = param(0.0, "s")
    """How far the wheel samples lag the IMU, >= 0: a wheel sample stamped t describes the
    motion up to ``t - wheel_delay_s`` (:func:`wheel_delay_s`)."""
    drive_current_p999_a: float = param(-1.0, "A")
    """The calibration's 99.9th percentile of the larger wheel current while driving, A
    (:func:`drive_current_p999_a`); <= 0: the logs had no currents, no climb gate."""


def kf_label(
    ratios: dict[str, float],
    d_pitch_rad: float,
    d_roll_rad: float,
    tilt_rad: float,
    *,
    impact: bool = False,
    wheels_turn_more: bool = False,
) -> Fault:
    """Fault label of an ``odometry_kf`` alarm onset from the channels' statistic/threshold
    ratios and the attitude change (see the module docstring for the rules).

    ``wheels_turn_more``: the wheels' yaw rate exceeds the body's (gyro) in magnitude, in the
    same direction: the wheels lost their grip on the ground (a lift of the driven wheels, a
    slip), rather than something turning the body (a hit, a push, a side lift's pivot)."""
    if (
        np.isfinite(d_roll_rad)
        and abs(d_roll_rad) > tilt_rad
        and abs(d_roll_rad) > abs(d_pitch_rad)
    ):
        return Fault.LIFT_SIDE
    top = max(ratios, key=lambda c: ratios[c])
    if top == "dz" or (np.isfinite(d_pitch_rad) and abs(d_pitch_rad) > 2.0 * tilt_rad):
        return tilt_label(d_pitch_rad, 0.0, tilt_rad) or Fault.LIFT_WHOLE
    if impact:
        return Fault.COLLISION  # a sharp acceleration spike: a push or a hit, not a slide
    if ratios.get("yaw_rate", 0.0) >= 1.0 and not wheels_turn_more:
        return Fault.COLLISION  # something other than the wheels turns the mower
    # the wheels lost their grip: a smaller tilt than above already tells which lift it is
    half = 0.5 * tilt_rad
    if np.isfinite(d_roll_rad) and abs(d_roll_rad) > half and abs(d_roll_rad) > abs(d_pitch_rad):
        return Fault.LIFT_SIDE  # one driven wheel spins free while that side rises
    if np.isfinite(d_pitch_rad) and d_pitch_rad > half:
        return Fault.LIFT_BACK  # the driven wheels spin free while the nose goes down
    if ratios.get("dz", 0.0) >= GRIP_LOST_DZ_RATIO:
        return Fault.LIFT_WHOLE  # rising while the wheels lose their grip
    return Fault.WHEEL_SLIP  # the wheels and the body disagree without a lift


LONE_PEAK_TEXT = "one excursion"
"""How a ``*_source`` text of :func:`lone_peak_source` starts (``calibrate`` warns on it)."""
LONE_PEAK_RATIO = 3.0
"""A calibration peak this many times the largest excursion elsewhere is reported as lone."""
LONE_PEAK_GAP_S = 5.0
"""How far (s, same log) "elsewhere" starts from the peak."""


def lone_peak(dev: F64Array, t_s: F64Array, log_k: I64Array) -> tuple[int, float, float] | None:
    """Where a calibration residual's largest deviation stands alone: ``(log index, s after
    the log's first message, ratio)`` when it is at least :data:`LONE_PEAK_RATIO` times the
    largest deviation outside :data:`LONE_PEAK_GAP_S` of it (or in other logs), else None.
    ``dev``: absolute deviations from the mean, one per sample, with their times and logs."""
    if dev.shape[0] == 0:
        return None
    j = int(np.argmax(dev))
    away = (log_k != log_k[j]) | (np.abs(t_s - t_s[j]) > LONE_PEAK_GAP_S)
    if not away.any():
        return None
    rest = float(np.max(dev[away]))
    ratio = float(dev[j]) / rest if rest > 0 else math.inf
    if not ratio >= LONE_PEAK_RATIO:
        return None
    return int(log_k[j]), float(t_s[j]), ratio


def sample_places(t_ns: Sequence[I64Array], batches: Sequence[Batch]) -> tuple[F64Array, I64Array]:
    """Where each sample of several calibration logs lies, for :func:`lone_peak`: seconds
    after its log's first message and the log's index, concatenated in log order. ``t_ns[k]``:
    the sample times of log ``k``; ``batches[k]``: its :func:`whole_log_batch`."""
    if not t_ns:
        return np.empty(0), np.empty(0, dtype=np.int64)
    t_s = [(t - (b.t_start_ns + 1)) / NS_PER_S for t, b in zip(t_ns, batches, strict=True)]
    log_k = [np.full(t.shape[0], k, dtype=np.int64) for k, t in enumerate(t_ns)]
    return np.concatenate(t_s), np.concatenate(log_k)


def lone_peak_source(dev: F64Array, t_s: F64Array, log_k: I64Array, n_logs: int) -> str | None:
    """The ``*_peak_source`` text of :func:`lone_peak` (None when the peak is not alone):
    where to look, and why it matters. ``n_logs``: how many calibration logs there were."""
    lone = lone_peak(dev, t_s, log_k)
    if lone is None:
        return None
    k, at_s, ratio = lone
    return (
        f"{LONE_PEAK_TEXT}, {ratio:.1f}x the largest elsewhere: log {k + 1} of {n_logs} at "
        f"{at_s:.1f} s (a knock or a fault there sets this threshold: check it; leave that "
        "log out, or calibrate on a part without it)"
    )


@register
class OdometryKalmanDetector(Detector):
    """Kalman filter on body velocity with the wheels as velocity measurement (§6.2)."""

    name: ClassVar[str] = "odometry_kf"
    calibration_keys: ClassVar[str] = (
        r"accel_bias_m_s2|accel_vibration_driving_m_s2|(?:vx|vy|dz|"
        r"yaw_rate)_(?:standing|driving|starting)_(?:mean|sigma|peak)|imu_filter_tau_s|"
        r"wheel_delay_(?:s|gain)|drive_current_p999_a|" + ENVELOPE_KEYS
    )
    title: ClassVar[str] = "Velocity Kalman filter, IMU vs wheel odometry innovations (§6.2)"
    requires: ClassVar[dict[Group, tuple[str, ...]]] = {
        Group.IMU: (*ACCEL_COLS, *GYRO_COLS, *QUAT_FIELDS),
        Group.WHEELS: ("speed_left_rad_s", "speed_right_rad_s"),
    }
    thesis_ref: ClassVar[str] = "Norin 2017 §6.2 (with §2.3 eq. 2.5, 2.9 and §4.1 eq. 4.5)"

    CHANNELS: ClassVar[tuple[str, ...]] = ("vx", "vy", "dz", "yaw_rate")

    settings_type: ClassVar[type[Settings]] = OdometryKalmanSettings
    calibration_type: ClassVar[type[Calibration]] = OdometryKalmanCalibration
    config: OdometryKalmanSettings
    warmup_s: ClassVar[float] = 5.0
    """``bias_learn_s``: the filter learns the accelerometer bias in the first seconds and
    evaluates nothing before."""

    def __init__(
        self,
        *,
        calibration: Mapping[str, Any] | Calibration | None = None,
        geometry: MowerGeometry | None = None,
        **settings: Any,
    ) -> None:
        super().__init__(calibration=calibration, geometry=geometry, **settings)
        cfg = self.config
        cal = OdometryKalmanCalibration.from_table(self.calibration)
        self.cal = cal
        self.wheel_rate_hz = cfg.wheel_rate_hz
        self.wheel_radius_m = self.geometry.wheel_radius_m
        self.track_width_m = self.geometry.track_width_m
        self._lambda = float(np.exp(-1.0 / (self.wheel_rate_hz * cfg.accumulate_tau_s)))
        bias = cal.accel_bias_m_s2
        self._bias0 = np.zeros(3) if bias is None else np.asarray(bias, dtype=np.float64)
        # mean and sigma of each channel's residual per mode: [standing, driving]
        self.means = {
            c: np.array([cal.value(f"{c}_{m}_mean", 0.0) for m in MODES]) for c in self.CHANNELS
        }
        self.sigmas = {
            c: np.array(
                [cal.value(f"{c}_{m}_sigma", DEFAULT_KF_SIGMA[c][i]) for i, m in enumerate(MODES)]
            )
            for c in self.CHANNELS
        }
        self.peaks = {
            c: np.array(
                [cal.value(f"{c}_{m}_peak", DEFAULT_KF_PEAK[c][i]) for i, m in enumerate(MODES)]
            )
            for c in self.CHANNELS
        }
        self._motion = MotionState(
            SegmentRules(
                wheel_radius_m=self.geometry.wheel_radius_m,
                track_width_m=self.geometry.track_width_m,
            )
        )
        self._debounce = Debounce(round(cfg.min_alarm_s * NS_PER_S))
        probe = make_evaluator(
            cfg.evaluation,
            sigma=1.0,
            sample_rate_hz=self.wheel_rate_hz,
            alpha=cfg.alpha,
            false_alarms_per_hour=cfg.false_alarms_per_hour,
        )
        # effective sigma: the calibrated spread, raised so that the threshold clears the
        # largest fault-free residual by ``tail_margin`` times the channel's factor when the
        # threshold comes from a rate
        use_tail = cfg.alpha is None and cfg.tail_margin > 0 and probe.threshold > 0
        margin = {
            c: cfg.tail_margin * float(getattr(cfg, f"{c}_tail_factor")) for c in self.CHANNELS
        }
        self.scale = {
            c: np.maximum(self.sigmas[c], margin[c] * self.peaks[c] / probe.threshold)
            if use_tail
            else self.sigmas[c].copy()
            for c in self.CHANNELS
        }
        if cfg.shared_scale:
            # standing and driving share the larger; starting never goes below it
            self.scale = {
                c: np.maximum(np.full(len(MODES), float(v[:2].max())), v)
                for c, v in self.scale.items()
            }
        self._q_a = cfg.accel_noise_m_s2**2 / cfg.imu_rate_hz
        self._q_b = cfg.bias_walk_m_s2_sqrt_s**2
        self._q_c = cfg.tilt_walk_m_s2_sqrt_s**2
        self._tilt = cfg.tilt_sigma0_m_s2 > 0.0 or cfg.tilt_walk_m_s2_sqrt_s > 0.0
        self._r = np.diag(
            [cfg.wheel_speed_sigma_m_s**2, cfg.lateral_sigma_m_s**2, cfg.lateral_sigma_m_s**2]
        )
        self._hist = AttitudeHistory(round(cfg.label_window_s * cfg.wheel_rate_hz))
        self._lever = lever_arm(self.geometry, cal.imu_filter_tau_s)
        if not cal.wheel_delay_s >= 0.0:
            # a negative delay (the IMU behind the wheels) would need IMU rows not yet received
            raise ConfigError(
                f"[{self.name}] wheel_delay_s = {cal.wheel_delay_s!r}: must be >= 0 s "
                "(the wheels' delay behind the IMU)"
            )
        self._delay_ns = round(cal.wheel_delay_s * NS_PER_S)
        envelope = Envelope.from_table(cal.keyed, MODES)
        self._tally = None if envelope is None else EnvelopeTally(envelope, self.wheel_rate_hz)
        gate_a = cfg.climb_gate_current_factor * cal.drive_current_p999_a
        self._gate_a = gate_a if cfg.climb_gate_current_factor > 0 and gate_a > 0 else math.inf
        self.reset()

    @property
    def residual_names(self) -> tuple[str, ...]:
        return (
            "innov_vx_m_s",
            "innov_vy_m_s",
            "innov_vz_m_s",
            "vx_m_s",
            "vy_m_s",
            "dz_m",
            "yaw_rate_rad_s",
        )

    @property
    def statistic_names(self) -> tuple[str, ...]:
        return self.CHANNELS

    def derived(self) -> dict[str, SettingValue]:
        s: dict[str, SettingValue] = {}
        for c in self.CHANNELS:
            for i, m in enumerate(MODES):
                s[f"{c}_{m}_mean"] = float(self.means[c][i])
                s[f"{c}_{m}_sigma"] = float(self.sigmas[c][i])
                s[f"{c}_{m}_peak"] = float(self.peaks[c][i])
                s[f"{c}_{m}_scale"] = float(self.scale[c][i])
        for ax, b in zip("xyz", self._bias0, strict=True):
            s[f"accel_bias_{ax}_m_s2"] = float(b)
        return s

    def reset(self) -> None:
        self._hist.reset()
        self._lever.reset()
        self._last_t_ns: int | None = None
        self._x = np.concatenate((np.zeros(3), self._bias0))
        self._p = np.diag([0.1**2] * 3 + [self.config.bias_sigma0_m_s2**2] * 3)
        # the vertical axis' tilt terms c (m/s^2) and the covariance of [vz, bz, cx, cy]
        self._c = np.zeros(2)
        self._pz = np.diag(
            [0.1**2, self.config.bias_sigma0_m_s2**2] + [self.config.tilt_sigma0_m_s2**2] * 2
        )
        self._pending = np.empty((0, 10))
        self._pending_t = np.empty(0, dtype=np.int64)  # their times, ns
        self._pending_q = np.empty((0, 4))  # their quaternions
        self._last_quat = np.array([[1.0, 0.0, 0.0, 0.0]])
        self._peaks_m_s2 = np.zeros(max(self._hist.n - 1, 0))  # last wheel periods' peaks
        self.seg_peak_m_s2 = np.empty(0)
        self._motion.reset()
        self._debounce.reset()
        self._first_t_ns: int | None = None
        # the body's rotation about its y axis since the start (rad, integrated gyro) and
        # its running range over the climb gate's window
        self._pitch_rad = 0.0
        self._pitch_range = WindowRange()
        self.seg_pitch_rad = np.empty(0)
        self._acc_v = np.zeros(3)  # leaky sums of the innovations, m/s
        self._acc_dz_m = 0.0  # leaky sum of the vertical one times the wheel period, m
        self._tests = channel_evaluators(
            self.config.evaluation,
            dict.fromkeys(self.CHANNELS, 0.0),
            dict.fromkeys(self.CHANNELS, 1.0),
            self.config.alpha,
            self.config.false_alarms_per_hour,
            self.wheel_rate_hz,
            self.config.threshold_scale,
        )
        self._latch = FaultLatch()
        self._alarm = False
        if self._tally is not None:
            self._tally.reset()

    def run_warnings(self) -> list[str]:
        """The share of the replay outside the motion the calibration covered, and the
        alarms that began there (:mod:`mowerwatch.detectors.envelope`), as one line."""
        return [] if self._tally is None else self._tally.warnings(self.name)

    @property
    def alarm(self) -> bool:
        return self._alarm

    @staticmethod
    def _segments(rows: F64Array, ends: I64Array) -> tuple[F64Array, F64Array]:
        """Per wheel sample k, the column sums of its IMU segment ``rows[ends[k-1]:ends[k]]``
        (from row 0 for k = 0) and the segment's largest ``|a|`` along the ground (column 7),
        m/s^2; zeros for an empty segment. Sums run row by row, like ``seg.sum(axis=0)``."""
        m = ends.shape[0]
        starts = np.concatenate(([0], ends[:-1]))
        full = ends > starts
        sums = np.zeros((m, rows.shape[1]))
        peak = np.zeros(m)
        if full.any():
            head = rows[: int(ends[-1])]
            sums[full] = np.add.reduceat(head, starts[full], axis=0)
            peak[full] = np.maximum.reduceat(head[:, 7], starts[full])
        return sums, peak

    @staticmethod
    def _predict(
        blk: tuple[float, float, float, float], t: float, q: tuple[float, float, float]
    ) -> tuple[float, float, float, float]:
        """One axis' covariance block ``(vv, vb, bv, bb)`` after ``F P F^T + Qd`` over ``t`` s
        (``F = [[1, -t], [0, 1]]``, ``q = (Qd_vv, Qd_vb, Qd_bb)``)."""
        a, b, c, d = blk
        fp_vv = a + -t * c
        fp_vb = b + -t * d
        return (fp_vv + fp_vb * -t + q[0], fp_vb + q[1], c + d * -t + q[1], d + q[2])

    @staticmethod
    def _update(
        blk: tuple[float, float, float, float], r: float
    ) -> tuple[tuple[float, float, float, float], float, float]:
        """One axis' covariance block after the velocity update with noise ``r`` (m/s)^2
        (Joseph form), and the gains ``(k_v, k_b)``."""
        a, b, c, d = blk
        s = a + r
        kv, kb = a / s, b / s
        g = 1.0 - kv
        ap_vv, ap_vb, ap_bv, ap_bb = g * a, g * b, -kb * a + c, -kb * b + d
        kvr, kbr = kv * r, kb * r
        return (
            (
                ap_vv * g + kvr * kv,
                (ap_vv * -kb + ap_vb) + kvr * kb,
                ap_bv * g + kbr * kv,
                (ap_bv * -kb + ap_bb) + kbr * kb,
            ),
            kv,
            kb,
        )

    def _filter(self, sums: F64Array, v_wheel: F64Array) -> tuple[F64Array, F64Array]:
        """Run the filter over the wheel samples of a batch: predict over each IMU segment
        (``sums``: rows of summed a*dt m/s, w*dt rad, dt s) and update with the wheel velocity
        ``v_wheel`` m/s where it is finite and the segment is not empty.

        Returns the innovations and their sigmas, m/s, (m, 3) each (NaN where not updated).

        The covariance keeps the structure it starts with: each axis' velocity and bias form
        a 2x2 block (transition, noises and measurement are per axis), so it is carried as
        three blocks of plain floats, with the products and sums of the 6x6 matrix form
        minus its zero terms. The y and z blocks evolve alike (same noises, same start), so
        when they are equal one sequence serves both.
        """
        m = sums.shape[0]
        innov = np.full((m, 3), np.nan)
        sig = np.full((m, 3), np.nan)
        q_a, q_b = self._q_a, self._q_b
        rs = (float(self._r[0, 0]), float(self._r[1, 1]), float(self._r[2, 2]))
        p = self._p
        bx, by, bz = (
            (float(p[i, i]), float(p[i, i + 3]), float(p[i + 3, i]), float(p[i + 3, i + 3]))
            for i in range(3)
        )
        tilt = self._tilt
        shared = not tilt and by == bz and rs[1] == rs[2]
        x0, x1, x2, b0, b1, b2 = self._x.tolist()
        c0, c1 = self._c.tolist()
        # the vertical block [vz, bz, cx, cy]'s covariance, symmetric: its upper triangle
        z00, z01, z02, z03, z11, z12, z13, z22, z23, z33 = self._pz[np.triu_indices(4)].tolist()
        q_c = self._q_c
        gate2 = self.config.tilt_gate_sigma**2
        predict, update = self._predict, self._update
        ok = np.isfinite(v_wheel) & (sums[:, 6] > 0)
        cols = (sums[:, 0], sums[:, 1], sums[:, 2], sums[:, 4], sums[:, 5], sums[:, 6])
        ups = sums[:, 8:10].tolist()
        for k, (sa0, sa1, sa2, sw1, sw2, t, z0, upd) in enumerate(
            zip(*(c.tolist() for c in cols), v_wheel.tolist(), ok.tolist(), strict=True)
        ):
            # v += int(a) - int(w) x (vx e_x) - b T   (rotating frame, vx held over the segment)
            vx = x0
            x0 = x0 + (sa0 - b0 * t)
            x1 = x1 + ((sa1 - sw2 * vx) - b1 * t)
            q = (q_a * t + q_b * t**3 / 3.0, -q_b * t**2 / 2.0, q_b * t)
            bx = predict(bx, t, q)
            by = predict(by, t, q)
            if tilt:
                # vz += int(a_z) - bz T - cx int(up_x) - cy int(up_y); F = I + e0 f^T
                ux, uy = ups[k]
                x2 = x2 + ((sa2 + sw1 * vx) - b2 * t - c0 * ux - c1 * uy)
                w0 = -t * z01 - ux * z02 - uy * z03  # w = P f, f = (0, -t, -ux, -uy)
                w1 = -t * z11 - ux * z12 - uy * z13
                w2 = -t * z12 - ux * z22 - uy * z23
                w3 = -t * z13 - ux * z23 - uy * z33
                z00 = z00 + 2.0 * w0 + (-t * w1 - ux * w2 - uy * w3) + q[0]
                z01, z02, z03 = z01 + w1 + q[1], z02 + w2, z03 + w3
                z11 += q[2]
                z22 += q_c * t
                z33 += q_c * t
            else:
                x2 = x2 + ((sa2 + sw1 * vx) - b2 * t)
                bz = by if shared else predict(bz, t, q)
            if not upd:
                continue
            e0, e1, e2 = z0 - x0, 0.0 - x1, 0.0 - x2
            innov[k] = (e0, e1, e2)
            var_z = z00 if tilt else bz[0]
            sig[k] = (bx[0] + rs[0], by[0] + rs[1], var_z + rs[2])  # variances until below
            bx, kv0, kb0 = update(bx, rs[0])
            by, kv1, kb1 = update(by, rs[1])
            if tilt:
                # update with H = e0: P -= g c^T, c = P e0, g = c / s. For an outlier (a bump,
                # a lift) the tilt terms learn nothing: a Schmidt update (their gains zero,
                # Joseph form), which leaves their own block unreduced and is otherwise alike
                s_z = z00 + rs[2]
                g0, g1, g2, g3 = z00 / s_z, z01 / s_z, z02 / s_z, z03 / s_z
                if e2 * e2 <= gate2 * s_z:
                    z22, z23, z33 = z22 - g2 * z02, z23 - g2 * z03, z33 - g3 * z03
                else:
                    g2 = g3 = 0.0
                z11, z12, z13 = z11 - g1 * z01, z12 - g1 * z02, z13 - g1 * z03
                z00, z01, z02, z03 = z00 - g0 * z00, z01 - g0 * z01, z02 - g0 * z02, z03 - g0 * z03
                kv2, kb2 = g0, g1
                c0, c1 = c0 + g2 * e2, c1 + g3 * e2
            elif shared:
                bz, kv2, kb2 = by, kv1, kb1
            else:
                bz, kv2, kb2 = update(bz, rs[2])
            x0, x1, x2 = x0 + kv0 * e0, x1 + kv1 * e1, x2 + kv2 * e2
            b0, b1, b2 = b0 + kb0 * e0, b1 + kb1 * e1, b2 + kb2 * e2
        self._x = np.array([x0, x1, x2, b0, b1, b2])
        self._c = np.array([c0, c1])
        if tilt:
            pz = np.empty((4, 4))
            pz[np.triu_indices(4)] = (z00, z01, z02, z03, z11, z12, z13, z22, z23, z33)
            pz[np.tril_indices(4, -1)] = pz.T[np.tril_indices(4, -1)]
            self._pz = pz
            bz = (z00, z01, z01, z11)
        p = np.zeros((6, 6))
        for i, blk in enumerate((bx, by, bz)):
            p[i, i], p[i, i + 3], p[i + 3, i], p[i + 3, i + 3] = blk
        self._p = p
        return innov, np.sqrt(sig)

    def _run(
        self, batch: Batch
    ) -> tuple[I64Array, F64Array, F64Array, F64Array, F64Array, I64Array]:
        """Filter one batch: (wheel t_ns, innovation m/s (m, 3), its sigma m/s (m, 3),
        yaw-rate residual rad/s (m,), quaternion at each wheel sample (m, 4), motion mode
        (m,): index into :data:`MODES`, 0 settled standing, 2 the first ``settle_s`` of a
        straight run while driving, else 1, from
        :class:`~mowerwatch.detectors.segments.MotionState`)."""
        imu = batch[Group.IMU]
        wheels = batch[Group.WHEELS]
        flags = self._motion.update(batch, wheels.t_ns)
        driving = ~flags.standing
        starting = driving & ~flags.straight & (flags.straight_since_ns != NO_RUN_NS)
        mode = driving.astype(np.int64) + starting.astype(np.int64)
        t_imu = imu.t_ns
        dt = dt_seconds(t_imu, self._last_t_ns)
        if len(imu):
            self._last_t_ns = int(t_imu[-1])
        quat = imu.cols(*QUAT_FIELDS)
        gyro = imu.cols(*GYRO_COLS)
        acc = self._lever.to_axle(gravity_free_accel(imu.cols(*ACCEL_COLS), quat), gyro, dt)
        # world up in body x, y for the tilt terms (gravity_free_accel computed it too; off,
        # nothing reads the columns)
        up = up_in_body(quat)[:, :2] if self._tilt else np.zeros((len(imu), 2))
        ok = np.all(np.isfinite(acc), axis=1) & np.all(np.isfinite(gyro), axis=1)
        rows = np.column_stack(
            (
                np.where(ok[:, None], acc, 0.0) * dt[:, None],
                np.where(ok[:, None], gyro, 0.0) * dt[:, None],
                np.where(ok, dt, 0.0),
                np.where(ok, np.hypot(acc[:, 0], acc[:, 1]), 0.0),  # |a| along the ground
                np.where(ok[:, None], up, 0.0) * dt[:, None],  # world up in body x, y
            )
        )
        m = len(wheels)
        n_pending = self._pending.shape[0]
        all_rows = np.concatenate((self._pending, rows)) if n_pending else rows
        all_t = np.concatenate((self._pending_t, t_imu)) if n_pending else t_imu
        all_q = np.concatenate((self._pending_q, quat)) if n_pending else quat
        if m == 0:
            self.seg_peak_m_s2 = np.zeros(0)
            self.seg_pitch_rad = np.empty(0)
            self._pending, self._pending_t, self._pending_q = all_rows, all_t, all_q
            e = np.empty((0, 3))
            return wheels.t_ns, e, e, np.empty(0), np.empty((0, 4)), mode
        # IMU rows (the carried ones first) up to, excluding, each wheel sample's time less
        # the wheels' delay behind the IMU (wheel_delay_s)
        bounds = np.searchsorted(all_t, wheels.t_ns - self._delay_ns, side="left")
        sums, self.seg_peak_m_s2 = self._segments(all_rows, bounds)
        self.seg_pitch_rad = sums[:, 4].copy()  # about body y in each wheel period, rad
        w_l = wheels.col("speed_left_rad_s")
        w_r = wheels.col("speed_right_rad_s")
        t_s = sums[:, 6]
        # a wheel period in (partial) free fall: the wheels are off the ground (launched by
        # a bump), so their speeds say nothing of the body's motion until it lands
        a_up = np.zeros(m)
        np.divide(sums[:, 2], t_s, out=a_up, where=t_s > 0)
        unloaded = a_up < -self.config.unloaded_accel_m_s2
        v_wheel = np.where(unloaded, np.nan, self.wheel_radius_m * (w_l + w_r) / 2.0)
        yaw_wheel = self.wheel_radius_m * (w_r - w_l) / self.track_width_m
        innov, sig = self._filter(sums, v_wheel)
        gyro_z = np.full(m, np.nan)
        np.divide(sums[:, 5], t_s, out=gyro_z, where=t_s > 0)
        # quaternion of the last IMU row before each wheel sample (else the carried one)
        last_row = bounds - 1
        q_at = np.repeat(self._last_quat, m, axis=0)
        has = last_row >= 0
        q_at[has] = all_q[last_row[has]]
        end = int(bounds[-1])
        if end > 0:
            self._last_quat = all_q[end - 1 : end].copy()
        self._pending = np.ascontiguousarray(all_rows[end:])
        self._pending_t = all_t[end:].copy()
        self._pending_q = all_q[end:].copy()
        return wheels.t_ns.copy(), innov, sig, gyro_z - yaw_wheel, q_at, mode

    def _channels(self, innov: F64Array, yaw_res: F64Array) -> dict[str, F64Array]:
        """Test channels from the innovations (state carried exactly): leaky sums of the
        along-track and lateral innovations (m/s: velocity the IMU saw and the wheels did
        not), the leaky double sum of the vertical one (m: unexplained height change), and
        the yaw-rate residual (rad/s)."""
        lam = self._lambda
        x = np.where(np.isfinite(innov), innov, 0.0)
        t_s = 1.0 / self.wheel_rate_hz
        # y_n = lam * y_(n-1) + g * x_n, as scipy.signal.lfilter([g], [1, -lam]) computes it
        # (y = z + g*x, z = lam*y), in plain floats: m is the wheel rate, ~18 per second
        u = np.empty_like(x)
        carried: list[float] = (lam * self._acc_v).tolist()
        zx, zy, zz = carried
        zd = lam * self._acc_dz_m
        dz = np.empty(x.shape[0])
        for k, (ex, ey, ez) in enumerate(x.tolist()):
            vx, vy, vz = zx + ex, zy + ey, zz + ez
            d = zd + t_s * vz
            u[k] = (vx, vy, vz)
            dz[k] = d
            zx, zy, zz, zd = lam * vx, lam * vy, lam * vz, lam * d
        if u.shape[0]:
            self._acc_v = u[-1].copy()
        if dz.shape[0]:
            self._acc_dz_m = float(dz[-1])
        missing = ~np.isfinite(innov[:, 2])
        return {
            "vx": np.where(missing, np.nan, u[:, 0]),
            "vy": np.where(missing, np.nan, u[:, 1]),
            "dz": np.where(missing, np.nan, dz),
            "yaw_rate": yaw_res,
        }

    def _window_peak(self, seg_peak_m_s2: F64Array) -> F64Array:
        """Largest horizontal gravity-free acceleration (m/s^2) over the last
        ``label_window_s`` of wheel periods at each wheel sample (state carried)."""
        k = self._peaks_m_s2.shape[0]
        x = np.concatenate((self._peaks_m_s2, seg_peak_m_s2))
        if k:
            self._peaks_m_s2 = x[-k:].copy()
        win = np.lib.stride_tricks.sliding_window_view(x, k + 1)
        return np.asarray(win.max(axis=1), dtype=np.float64)

    def _climb_gated(self, q_at: F64Array, d_pitch_rad: F64Array, wheels: GroupChunk) -> BoolArray:
        """Per wheel sample: True where the climb gate holds the test: the mower climbs at
        ``climb_gate_grade`` or steeper, the body pitched (turned about its own y axis) by less
        than ``climb_gate_pitch_rad`` within the last ``climb_gate_window_s`` (``d_pitch_rad``:
        that rotation in each wheel period, rad, :attr:`seg_pitch_rad`; state carried: the
        angle and its window range), both wheels turn forward, and a wheel draws at least
        the gate's current."""
        m = len(wheels)
        if not math.isfinite(self._gate_a) or not m:
            return np.zeros(m, dtype=bool)
        cfg = self.config
        up_x = up_in_body(q_at)[:, 0]
        cur = np.fmax(wheels.col("current_left_a"), wheels.col("current_right_a"))
        # both wheels turning forward: climbing, not turning on the spot (where a wheel
        # pushing against an obstacle meets no slope to explain it)
        ahead = np.fmin(wheels.col("speed_left_rad_s"), wheels.col("speed_right_rad_s")) > 0.0
        window_ns = round(cfg.climb_gate_window_s * NS_PER_S)
        grade, steady, gate_a = cfg.climb_gate_grade, cfg.climb_gate_pitch_rad, self._gate_a
        out = np.zeros(m, dtype=bool)
        climbing = (up_x >= grade) & (cur >= gate_a) & ahead
        pitch, pitched = self._pitch_rad, self._pitch_range
        # plain floats, one step per wheel sample, ~18 per second
        rows = zip(wheels.t_ns.tolist(), climbing.tolist(), d_pitch_rad.tolist(), strict=True)
        for i, (t, climb, d) in enumerate(rows):
            pitch += d
            out[i] = pitched.push(t, pitch, window_ns) < steady and climb
        self._pitch_rad = pitch
        return out

    def _warm(self, t_ns: I64Array) -> BoolArray:
        """True once ``bias_learn_s`` has passed since the first wheel sample (bias learnt)."""
        if self._first_t_ns is None and t_ns.shape[0]:
            self._first_t_ns = int(t_ns[0])
        first = self._first_t_ns if self._first_t_ns is not None else 0
        learn_ns = round(self.config.bias_learn_s * NS_PER_S)
        return np.asarray(t_ns - first >= learn_ns, dtype=np.bool_)

    def update(self, batch: Batch) -> DetectorOutput:
        t_w, innov, _, yaw_res, q_at, mode = self._run(batch)
        m = t_w.shape[0]
        if m == 0:
            return DetectorOutput.empty()
        warm = self._warm(t_w)
        gated = self._climb_gated(q_at, self.seg_pitch_rad, batch[Group.WHEELS])
        ch = self._channels(innov, yaw_res)
        residuals = {
            "innov_vx_m_s": innov[:, 0],
            "innov_vy_m_s": innov[:, 1],
            "innov_vz_m_s": innov[:, 2],
            "vx_m_s": ch["vx"],
            "vy_m_s": ch["vy"],
            "dz_m": ch["dz"],
            "yaw_rate_rad_s": yaw_res,
        }
        stats: dict[str, F64Array] = {}
        thr: dict[str, F64Array] = {}
        alarm = np.zeros(m, dtype=bool)
        for c in self.CHANNELS:
            z = (ch[c] - self.means[c][mode]) / self.scale[c][mode]
            if c == "yaw_rate" and not self.config.yaw_while_starting:
                z = np.where(mode == MODES.index("starting"), np.nan, z)
            ev = self._tests[c].update(np.where(warm & ~gated, z, np.nan))
            stats[c], thr[c] = ev.statistic, ev.threshold
            alarm |= ev.alarm
        alarm = self._debounce.update(t_w, alarm)
        d_pitch, d_roll = self._hist.change(*pitch_roll_rad(q_at))
        tilt = np.deg2rad(self.config.label_tilt_deg)
        peak = self._window_peak(self.seg_peak_m_s2)
        speed, yaw_wheel = speed_turn(batch[Group.WHEELS], self._motion.rules)
        # gyro = yaw_wheel + yaw_res: the body turns less than the wheels, same way round
        turn_more = (yaw_res * yaw_wheel < 0.0) & (np.abs(yaw_res) < 2.0 * np.abs(yaw_wheel))

        def onset(i: int) -> int:
            ratios = {c: float(stats[c][i] / thr[c][i]) for c in self.CHANNELS}
            ratios = {c: r if np.isfinite(r) else 0.0 for c, r in ratios.items()}
            impact = bool(peak[i] >= self.config.impact_accel_m_s2)
            label = kf_label(
                ratios,
                float(d_pitch[i]),
                float(d_roll[i]),
                tilt,
                impact=impact,
                wheels_turn_more=bool(turn_more[i]),
            )
            return fault_code(label)

        was_alarm = self._alarm
        codes = self._latch.apply(alarm, onset)
        self._alarm = bool(codes[-1] > 0)
        if self._tally is not None:
            on = codes > 0
            onsets = on & ~np.concatenate(([was_alarm], on[:-1]))
            # time counts while judged and not alarming (an alarm's own wheel spin is the
            # fault's doing, not the calibration's); onsets by the motion before them
            judged = warm & ~on & np.any([np.isfinite(v) for v in stats.values()], axis=0)
            reasons = self._tally.envelope.reasons(
                speed, yaw_wheel, mode, MODES.index("driving"), self.wheel_rate_hz
            )
            self._tally.update(reasons, judged, onsets)
        return DetectorOutput(
            t_ns=t_w, residuals=residuals, statistics=stats, thresholds=thr, fault_code=codes
        )

    @classmethod
    def fit(
        cls, data: CalibrationData, *, settings: dict[str, SettingValue] | None = None
    ) -> dict[str, Any]:
        """Bias at rest, driving vibration, and the fault-free spread of the innovations.

        Bias: mean gravity-free acceleration while standing (zero command). Driving vibration:
        standard deviation of the gravity-free acceleration while driving (sets the process
        noise). Innovation mean/sigma per channel: from running the filter on the logs.
        """
        try:
            base = OdometryDetector.fit(data, settings={"evaluation": "gaussian"})
        except CalibrationError:
            # no standing stretch: the filter learns the bias online from zero
            # (bias_learn_s), as it does without a calibration
            base = {
                "accel_bias_m_s2": [0.0, 0.0, 0.0],
                "accel_bias_m_s2_stderr": [math.nan] * 3,
                "imu_filter_tau_s": imu_filter_tau_s(data.logs),
            }
        geo = data.geometry if data.geometry is not None else MowerGeometry()
        rules = SegmentRules(wheel_radius_m=geo.wheel_radius_m, track_width_m=geo.track_width_m)
        drive_rows = []
        for log in data.logs:
            imu = log.get(Group.IMU)
            if imu is None or not len(imu):
                continue
            flags = motion_flags(log, imu.t_ns, rules)
            acc = gravity_free_accel(imu.cols(*ACCEL_COLS), imu.cols(*QUAT_FIELDS))
            lever = lever_arm(geo, base["imu_filter_tau_s"])
            acc = lever.to_axle(acc, imu.cols(*GYRO_COLS), dt_seconds(imu.t_ns, None))
            keep = flags.drive_active & ~flags.standing
            keep &= np.all(np.isfinite(acc), axis=1)
            drive_rows.append(acc[keep] - np.asarray(base["accel_bias_m_s2"]))
        drive = np.concatenate(drive_rows) if drive_rows else np.empty((0, 3))
        if drive.shape[0] < round(1.0 * data.rate_hz(Group.IMU)):  # 1 s of IMU samples
            raise CalibrationError(
                f"{cls.name}: no driving segment (non-zero command for more than 1.5 s with "
                "IMU accel and quaternion)"
            )
        noise = float(np.sqrt(np.mean(np.var(drive, axis=0))))
        out: dict[str, Any] = {
            "accel_bias_m_s2": base["accel_bias_m_s2"],
            "accel_bias_m_s2_unit": "m/s^2",
            "accel_bias_m_s2_stderr": base["accel_bias_m_s2_stderr"],
            "accel_vibration_driving_m_s2": noise,
            "accel_vibration_driving_m_s2_unit": "m/s^2",
            "imu_filter_tau_s": base["imu_filter_tau_s"],
            "imu_filter_tau_s_unit": "s",
        }
        delay, gain = wheel_delay_s(data.logs, geo)
        out["wheel_delay_s"] = delay
        out["wheel_delay_s_unit"] = "s"
        out["wheel_delay_gain"] = gain
        parts: dict[str, list[F64Array]] = {c: [] for c in cls.CHANNELS}
        modes: list[I64Array] = []
        warms: list[BoolArray] = []
        stamps: list[I64Array] = []
        quats: list[F64Array] = []
        pitches: list[F64Array] = []
        batches = [whole_log_batch(log) for log in data.logs]
        kwargs = {**data.rate_settings(cls), **(settings or {})}
        for batch in batches:
            det = cls(calibration=out, geometry=data.geometry, **kwargs)
            t_w, innov, _, yaw_res, q_at, mode = det._run(batch)
            warm = det._warm(t_w)
            for c, v in det._channels(innov, yaw_res).items():
                parts[c].append(np.where(warm, v, np.nan))
            modes.append(mode)
            warms.append(warm)
            stamps.append(t_w)
            quats.append(q_at)
            pitches.append(det.seg_pitch_rad)
        out["drive_current_p999_a"] = drive_current_p999_a(batches, [m != 0 for m in modes])
        out["drive_current_p999_a_unit"] = "A"
        # the statistics leave out what the climb gate will not test
        gate = cls(calibration=out, geometry=data.geometry, **kwargs)
        for k, (batch, q_at, d_pitch) in enumerate(zip(batches, quats, pitches, strict=True)):
            gate.reset()
            held = gate._climb_gated(q_at, d_pitch, batch[Group.WHEELS])
            for c in cls.CHANNELS:
                parts[c][k] = np.where(held, np.nan, parts[c][k])
        mode_of = np.concatenate(modes) if modes else np.empty(0, dtype=np.int64)
        t_of, log_of = sample_places(stamps, batches)
        warm_of = np.concatenate(warms) if warms else np.empty(0, dtype=bool)
        out.update(_envelope(batches, mode_of, warm_of, rules, data.rate_hz(Group.WHEELS)))
        n_samples = 0
        for c in cls.CHANNELS:
            vals = np.concatenate(parts[c]) if parts[c] else np.empty(0)
            unit = CHANNEL_UNITS[c]
            for i, mname in enumerate(MODES):
                sel = (mode_of == i) & np.isfinite(vals)
                v = vals[sel]
                n_samples += int(v.size) if c == "vx" else 0
                ok = v.size > 10
                mean = float(np.mean(v)) if ok else 0.0
                sd = float(np.std(v)) if ok else DEFAULT_KF_SIGMA[c][i]
                peak = float(np.max(np.abs(v - mean))) if ok else DEFAULT_KF_PEAK[c][i]
                out[f"{c}_{mname}_mean"] = mean
                out[f"{c}_{mname}_mean_unit"] = unit
                out[f"{c}_{mname}_sigma"] = max(sd, 1e-6)
                out[f"{c}_{mname}_sigma_unit"] = unit
                out[f"{c}_{mname}_peak"] = peak
                out[f"{c}_{mname}_peak_unit"] = unit
                if ok:
                    src = lone_peak_source(np.abs(v - mean), t_of[sel], log_of[sel], len(batches))
                    if src is not None:
                        out[f"{c}_{mname}_peak_source"] = src
        out["n_samples"] = n_samples
        out["residual_sigma"] = out["vx_driving_sigma"]
        return out
