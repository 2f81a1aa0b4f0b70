"""Static pitch-current residual (Norin 2017 §4.2.1, §5.1.2).

While driving straight at constant speed, the mean motor current follows the along-track
gravity load (eq. 4.8)::

    i = a * A + F + e,    A = -m * g * sin(pitch)   [N]

``i = (i_left + i_right) / 2`` in A, ``a`` in A/N, ``F`` in A. Sign: positive pitch is nose
down (REP-103), so uphill (pitch < 0) gives ``A > 0`` and needs more current. The residual
``r = i - (a*A + F)`` (A) is formed at every wheel sample (18 Hz) with the pitch of the
latest IMU sample before it (at equal stamps the IMU counts as later, per the Batch
contract; an IMU sample older than ``max_imu_age_s`` gives NaN), and only while driving
straight (see :mod:`mowerwatch.detectors.segments`); elsewhere it is NaN. Each straight
segment starts the evaluation afresh.

Two additions to the thesis's constant-speed model: the load includes the inertial force
``inertia_kg * dv/dt`` (N; ``dv/dt`` from the wheel speeds, m/s^2; default the model mass),
so the controller's current while the mower recovers its speed after a bump is explained;
and a straight segment is evaluated only from the first instant where the wheel speed has
stayed within ``speed_tol`` (fraction) of the commanded speed for ``settle_s`` (the
start-up overshoot is not evaluated) to the end of the run (a fault that changes the speed
later does not end it).

Fault label, decided once at the alarm's first sample and held while it lasts, from the
change of pitch and roll over the last ``label_window_s`` (``tilt_deg`` = the least change
that counts) and the residual's side:

* roll changed more than pitch -> ``lift_side``;
* pitch fell (nose up) -> ``lift_front``; pitch rose (nose down) -> ``lift_back``
  (a bump under the casters also pitches the nose up: it is labelled a front lift);
* no tilt, current below the model (wheels unloaded) -> ``lift_whole`` (a slipping wheel
  also lowers the current and lands here);
* no tilt, current above the model -> ``collision`` (pushing against an obstacle).

The pitch in the model is low-passed (first order, ``pitch_filter_s``, default 1 s, about
the wheelbase over the cruise speed): the gravity load follows the slope under the drive
wheels, not the body's quick pitching when the casters roll over a bump. ``pitch_filter_s
= 0`` is the thesis's unfiltered model.

Defaults without calibration: the thesis fit (eq. 5.1) a = 13.1 mA/N, F = 282.7 mA, mass
11 kg, and residual sigma 0.062 A: the thesis's "N(0, 62)" read as a standard deviation in
mA (read as a variance it would be 7.9 mA, far below the spread its Fig. 5.6 shows).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from scipy.signal import lfilter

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
    Labels,
    MowerGeometry,
    ResidualTest,
    Settings,
    Settle,
    param,
    setting,
)
from mowerwatch.detectors.evaluation import (
    Debounce,
    Evaluator,
    Hold,
    evaluate_segments,
    long_run_sigma,
    make_evaluator,
)
from mowerwatch.detectors.segments import (
    NS_PER_S,
    MotionState,
    SegmentRules,
    mask_segments,
    motion_flags,
    run_starts,
    speed_turn,
)
from mowerwatch.errors import CalibrationError, ConfigError
from mowerwatch.geometry import (
    ACCEL_FIELDS,
    QUAT_FIELDS,
    gravity_load_n,
    pitch_rad,
    roll_rad,
    up_in_body,
)
from mowerwatch.signals import (
    G_M_S2,
    Batch,
    BoolArray,
    F64Array,
    Fault,
    Group,
    GroupChunk,
    I64Array,
)
from mowerwatch.signals import fault_code as code_of

_NO_TIME = np.iinfo(np.int64).min
"""Sentinel for "no such time" in int64 time arrays."""

DEFAULT_A_A_PER_N = 0.0131
"""Thesis eq. 5.1: 13.1 mA per newton of gravity load, in A/N."""
DEFAULT_F_A = 0.2827
"""Thesis eq. 5.1: 282.7 mA, in A."""
DEFAULT_MASS_KG = 11.0
"""Mower mass used when neither calibration nor the user gives one, kg."""
DEFAULT_PITCH_FILTER_S = 1.0
"""Time constant of the pitch low-pass, s (about wheelbase / speed, see the module doc)."""
DEFAULT_SIGMA_A = 0.062
"""Residual standard deviation without calibration, A (thesis eq. 5.3 read as sigma)."""

RISE_MAX_GAP_S = 0.5
"""An IMU gap longer than this (s) restarts the rear-rise filter."""

HAC_LAG_S = 2.0
"""Autocovariance lags used for the fit's standard errors and the residual's long-run sigma,
s (36 samples at 18 Hz; the fit turns it into samples at the logs' wheel rate)."""


@dataclass(frozen=True, kw_only=True)
class PitchCurrentStaticSettings(ResidualTest, Settle, Labels):
    """Settings of :class:`PitchCurrentStatic` (see the module docstring). ``mass_kg``,
    ``inertia_kg`` and ``pitch_filter_s`` left out: from the calibration, else the model
    mass (11 kg), the mass, and 1 s."""

    detector: ClassVar[str] = "pitch_current_static"
    evaluation: str = setting("cusum", choices=EVALUATIONS)
    drift_sigma: float = setting(0.5, "1", gt=0.0)
    wheel_rate_hz: float = setting(18.0, "Hz", gt=0.0)
    cmd_timeout_s: float = setting(1.0, "s", ge=0.0)
    min_speed_m_s: float = setting(0.1, "m/s", gt=0.0)
    max_turn_rad_s: float = setting(0.05, "rad/s", ge=0.0)
    speed_tol: float = setting(0.25, "1", gt=0.0)
    max_imu_age_s: float = setting(0.1, "s", gt=0.0)
    min_alarm_s: float = setting(0.0, "s", ge=0.0)
    hold_s: float = setting(0.5, "s", ge=0.0)
    label_window_s: float = setting(3.0, "s", gt=0.0)
    mass_kg: float | None = setting(None, "kg", kind=float, gt=0.0)
    inertia_kg: float | None = setting(None, "kg", kind=float, ge=0.0)
    pitch_filter_s: float | None = setting(None, "s", kind=float, ge=0.0)
    imu_rate_hz: float = setting(180.0, "Hz", gt=0.0, doc="IMU rate (rise filter)")
    rise_highpass_s: float = setting(5.0, "s", gt=0.0, doc="gravity removal, rear rise")
    rise_filter_s: float = setting(1.0, "s", gt=0.0, doc="leak of the rear-rise integral")


@dataclass(frozen=True, kw_only=True)
class PitchCurrentStaticCalibration(Calibration):
    """Calibration of :class:`PitchCurrentStatic` (what :meth:`PitchCurrentStatic.fit`
    writes); defaults: the thesis fit (module docstring). ``residual_sigma_long_run`` left
    out: ``residual_sigma``; ``mass_kg`` left out: 11 kg."""

    detector: ClassVar[str] = "pitch_current_static"
    a: float = param(DEFAULT_A_A_PER_N, "A/N", required=True)
    f: float = param(DEFAULT_F_A, "A", required=True)
    b: float = param(0.0, "A/N")
    residual_mean: float = param(0.0, "A")
    residual_sigma: float = param(DEFAULT_SIGMA_A, "A")
    residual_sigma_long_run: float | None = param(None, "A")
    mass_kg: float | None = param(None, "kg")
    pitch_filter_s: float = param(DEFAULT_PITCH_FILTER_S, "s")


class PitchFilter:
    """Causal first-order low-pass of the pitch at wheel instants (time constant ``tau_s``).

    ``y_n = y_{n-1} + (1 - exp(-dt / tau)) (x_n - y_{n-1})`` with ``dt`` the time since the
    previous sample; NaN samples pass through as NaN and leave the state alone; the first
    finite sample (and any after a gap of more than ``5 tau``) starts the filter at its own
    value. ``tau_s = 0`` passes the pitch through. Runs at 18 Hz: a plain loop.
    """

    def __init__(self, tau_s: float) -> None:
        if tau_s < 0:
            raise ValueError(f"pitch_filter_s={tau_s!r} must be >= 0")
        self.tau_ns = tau_s * NS_PER_S
        self.reset()

    def reset(self) -> None:
        self._y = math.nan
        self._t_ns = 0

    def update(self, t_ns: I64Array, pitch: F64Array) -> F64Array:
        if self.tau_ns == 0:
            return pitch
        out = np.full(pitch.shape, np.nan)
        y, t_prev = self._y, self._t_ns
        for i in range(pitch.shape[0]):
            x = float(pitch[i])
            if not math.isfinite(x):
                continue
            t = int(t_ns[i])
            dt = t - t_prev
            if not math.isfinite(y) or dt > 5 * self.tau_ns:
                y = x
            else:
                y += (1.0 - math.exp(-dt / self.tau_ns)) * (x - y)
            t_prev = t
            out[i] = y
        self._y, self._t_ns = y, t_prev
        return out


class RiseFilter:
    """Causal vertical velocity of the IMU, m/s (up positive), without its slow part.

    The world-vertical specific force ``f_z = up_body . f`` (m/s^2, :func:`up_in_body` of the
    IMU quaternion) loses its mean (gravity, bias) through a first-order high-pass of time
    constant ``highpass_s`` and is integrated with a leak of time constant ``leak_s``::

        m_n = m_{n-1} + a1 (f_n - m_{n-1}),   a1 = 1 - exp(-dt / highpass_s)
        v_n = exp(-dt / leak_s) v_{n-1} + dt (f_n - m_n)

    with ``dt = 1 / rate_hz`` (the IMU rate in force: one fixed coefficient, so that
    :func:`scipy.signal.lfilter` runs it with its state carried, bit-identical however the
    stream is cut). What is left is the rise and fall of the IMU over a root or tussock
    (tenths of a second); a constant slope gives no acceleration and no output (the low-passed
    pitch carries it). A NaN sample gives NaN and feeds the last finite ``f_z`` on; the first
    sample, and any after a gap longer than :data:`RISE_MAX_GAP_S`, restarts the filter
    (``m`` at that sample, ``v = 0``).
    """

    def __init__(self, rate_hz: float, highpass_s: float, leak_s: float) -> None:
        if not (rate_hz > 0 and highpass_s > 0 and leak_s > 0):
            raise ValueError("rate_hz, highpass_s and leak_s must be > 0")
        self.dt_s = 1.0 / rate_hz
        self.a1 = 1.0 - math.exp(-self.dt_s / highpass_s)
        self.decay = math.exp(-self.dt_s / leak_s)
        self.max_gap_ns = round(RISE_MAX_GAP_S * NS_PER_S)
        self.reset()

    def reset(self) -> None:
        self._t_ns = _NO_TIME  # last sample's time (_NO_TIME: none yet)
        self._f = math.nan  # last finite f_z
        self._zi_mean = np.zeros(1)
        self._zi_rise = np.zeros(1)

    def update(self, t_ns: I64Array, accel_m_s2: F64Array, quat_wxyz: F64Array) -> F64Array:
        """Rise velocity (m/s) at each of the (n,) IMU samples of (n, 3) specific forces
        (m/s^2) and (n, 4) quaternions w, x, y, z."""
        n = t_ns.shape[0]
        if n == 0:
            return np.empty(0)
        with np.errstate(invalid="ignore", divide="ignore"):
            f_z = np.sum(up_in_body(quat_wxyz) * accel_m_s2, axis=1)
        finite = np.isfinite(f_z)
        prev_t = np.concatenate(([self._t_ns], t_ns[:-1]))
        restart = (prev_t == _NO_TIME) | (t_ns - prev_t > self.max_gap_ns)
        out = np.empty(n)
        bounds = [0, *[int(i) for i in np.flatnonzero(restart) if i > 0], n]
        for lo, hi in itertools.pairwise(bounds):
            if restart[lo]:
                self._f = math.nan
            # forward-fill NaN samples with the last finite f_z (carried over)
            seg_f = f_z[lo:hi]
            idx = np.maximum.accumulate(np.where(finite[lo:hi], np.arange(hi - lo), -1))
            filled = np.where(idx >= 0, seg_f[np.maximum(idx, 0)], self._f)
            have = np.isfinite(filled)
            if not have.any():
                out[lo:hi] = np.nan
                continue
            first = int(np.argmax(have))
            if restart[lo] or not math.isfinite(self._f):
                # start the mean at the first finite value, the rise at 0
                self._zi_mean = np.array([(1.0 - self.a1) * float(filled[first])])
                self._zi_rise = np.zeros(1)
            x = filled[first:]
            mean, self._zi_mean = lfilter([self.a1], [1.0, -(1.0 - self.a1)], x, zi=self._zi_mean)
            rise, self._zi_rise = lfilter(
                [self.dt_s], [1.0, -self.decay], x - mean, zi=self._zi_rise
            )
            seg_out = np.full(hi - lo, np.nan)
            seg_out[first:] = rise
            out[lo:hi] = np.where(finite[lo:hi], seg_out, np.nan)
            self._f = float(filled[-1])
        self._t_ns = int(t_ns[-1])
        return out


def rise_load_n(
    rise_m_s: F64Array, speed_m_s: F64Array, mass_kg: float, min_speed_m_s: float
) -> F64Array:
    """Load of the rear axle climbing (N): ``m g v_z / v`` with the rise velocity ``v_z``
    (m/s, :class:`RiseFilter`) over the forward speed ``v`` (m/s, at least
    ``min_speed_m_s``), i.e. ``m g`` times the slope of the ground the drive wheels roll over
    at that instant; positive climbing (like the gravity load ``A``). NaN rise gives 0."""
    v = np.maximum(np.abs(speed_m_s), min_speed_m_s)
    out = mass_kg * G_M_S2 * rise_m_s / v
    return np.where(np.isfinite(out), out, 0.0)


def mean_current_a(wheels: GroupChunk) -> F64Array:
    """Mean of the left and right motor currents, A."""
    return (wheels.col("current_left_a") + wheels.col("current_right_a")) / 2.0


def align_latest_before(
    t_query_ns: I64Array, t_ns: I64Array, values: F64Array, max_age_ns: int
) -> F64Array:
    """Rows of ``values`` (n, k) of the latest ``t_ns`` strictly before each query time;
    NaN where there is none or it is older than ``max_age_ns``."""
    j = np.searchsorted(t_ns, t_query_ns, side="left") - 1
    out = np.full((t_query_ns.shape[0], values.shape[1]), np.nan)
    ok = j >= 0
    if t_ns.shape[0]:
        jj = np.maximum(j, 0)
        ok &= t_query_ns - t_ns[jj] <= max_age_ns
        out[ok] = values[jj[ok]]
    return out


@register
class PitchCurrentStatic(Detector):
    """Mean motor current against the gravity load while driving straight (eq. 4.8)."""

    name: ClassVar[str] = "pitch_current_static"
    in_combined = False
    """Not in the combined decision by default (``[pitch_current_static] in_combined = true``
    puts it back): over fault-free mowing on rough ground its alarms are current bursts of
    the drive wheels climbing roots, while every fault it finds on the mowing suite another
    detector finds as early (docs/detectors.md, "The pitch-current family and the
    combined decision")."""
    calibration_keys: ClassVar[str] = (
        r"a|b|f|mass|residual_mean|residual_sigma|residual_sigma_long_run|"
        r"pitch_span_deg|pitch_filter_s|mass_kg"
    )
    title: ClassVar[str] = "Static pitch-current residual (mean current vs m*g*sin(pitch))"
    requires: ClassVar[dict[Group, tuple[str, ...]]] = {
        Group.IMU: QUAT_FIELDS,
        Group.WHEELS: ("current_left_a", "current_right_a"),
    }
    thesis_ref: ClassVar[str] = "Norin 2017 §4.2.1, §5.1.2"

    settings_type: ClassVar[type[Settings]] = PitchCurrentStaticSettings
    calibration_type: ClassVar[type[Calibration]] = PitchCurrentStaticCalibration
    config: PitchCurrentStaticSettings
    warmup_s: ClassVar[float] = 4.0
    """4.0 s measured by scripts/clip_warmup.py on the shipped samples (1.0 s by the formula below):
    ``settle_s``: a straight run is evaluated once the wheel speed has followed the command for
    ``settle_s`` (the residual needs no history)."""

    def __init__(
        self,
        *,
        calibration: Mapping[str, Any] | Calibration | None = None,
        geometry: MowerGeometry | None = None,
        **settings: Any,
    ) -> None:
        super().__init__(calibration=calibration, geometry=geometry, **settings)
        c = self.config
        self.rules = SegmentRules(
            settle_s=c.settle_s,
            cmd_timeout_s=c.cmd_timeout_s,
            straight_min_m_s=c.min_speed_m_s,
            straight_max_turn_rad_s=c.max_turn_rad_s,
            wheel_radius_m=self.geometry.wheel_radius_m,
            track_width_m=self.geometry.track_width_m,
        )
        cal = PitchCurrentStaticCalibration.from_table(self.calibration)
        self.cal = cal
        self.a_a_per_n = cal.a
        self.b_a_per_n = cal.b
        self.f_a = cal.f
        self.residual_mean_a = cal.residual_mean
        self.residual_sigma_a = cal.residual_sigma
        self.residual_sigma_long_run_a = (
            cal.residual_sigma
            if cal.residual_sigma_long_run is None
            else cal.residual_sigma_long_run
        )
        self.mass_kg = float(
            c.mass_kg
            if c.mass_kg is not None
            else cal.mass_kg
            if cal.mass_kg is not None
            else DEFAULT_MASS_KG
        )
        if not (self.mass_kg > 0 and self.residual_sigma_a > 0):
            raise ConfigError(f"[{self.name}] mass_kg and residual_sigma must be > 0")
        self.inertia_kg = float(self.mass_kg if c.inertia_kg is None else c.inertia_kg)
        # The CUSUM sums samples: it needs the long-run sigma of an autocorrelated residual.
        sigma = (
            self.residual_sigma_a if c.evaluation == "gaussian" else self.residual_sigma_long_run_a
        )
        self._evaluator: Evaluator = make_evaluator(
            c.evaluation,
            sigma=sigma,
            mean=self.residual_mean_a,
            sample_rate_hz=c.wheel_rate_hz,
            alpha=c.alpha if c.evaluation == "gaussian" else None,
            false_alarms_per_hour=c.false_alarms_per_hour,
            drift_sigma=c.drift_sigma,
            threshold_scale=c.threshold_scale,
        )
        self.pitch_filter_s = float(
            c.pitch_filter_s if c.pitch_filter_s is not None else cal.pitch_filter_s
        )
        self._pitch_filter = PitchFilter(self.pitch_filter_s)
        self._rise_filter = RiseFilter(c.imu_rate_hz, c.rise_highpass_s, c.rise_filter_s)
        self._debounce = Debounce(round(c.min_alarm_s * NS_PER_S))
        self._hold = Hold(round(c.hold_s * NS_PER_S))
        self.reset()

    @property
    def residual_names(self) -> tuple[str, ...]:
        return ("current_a",)

    @property
    def statistic_names(self) -> tuple[str, ...]:
        return ("current",)

    def derived(self) -> dict[str, SettingValue]:
        out: dict[str, SettingValue] = {
            "a_a_per_n": self.a_a_per_n,
            "b_a_per_n": self.b_a_per_n,
            "f_a": self.f_a,
            "mass_kg": self.mass_kg,
            "inertia_kg": self.inertia_kg,
            "pitch_filter_s": self.pitch_filter_s,
            "residual_sigma_a": self.residual_sigma_a,
            "residual_sigma_long_run_a": self.residual_sigma_long_run_a,
        }
        for key, value in self._evaluator.settings().items():
            if key in ("evaluation", "threshold_scale"):
                continue  # settings, reported as such
            out["alpha_in_force" if key == "alpha" else key] = value
        return out

    def reset(self) -> None:
        self._motion = MotionState(self.rules)
        self._evaluator.reset()
        self._debounce.reset()
        self._hold.reset()
        self._imu_t_ns = np.empty(0, dtype=np.int64)  # last IMU sample (0 or 1 rows)
        self._imu_angles = np.empty((0, 3))  # (pitch rad, roll rad, rise m/s)
        self._pitch_filter.reset()
        self._rise_filter.reset()
        self._hist_t_ns = np.empty(0, dtype=np.int64)  # wheel instants for labelling
        self._hist_angles = np.empty((0, 2))
        self._was_valid = False
        self._cmd_v_m_s = np.nan  # latest commanded speed (NaN: no command seen)
        self._track_since_ns = _NO_TIME  # start of the current speed-tracking run
        self._was_straight = False
        self._started = False  # the current straight run has reached a steady speed
        self._prev_v_m_s = np.nan  # wheel speed and time of the last wheel sample
        self._prev_t_ns = 0
        self._alarm = False
        self._code = 0

    def _accel_m_s2(self, wheels: GroupChunk) -> F64Array:
        """Along-track acceleration from the wheel speeds, m/s^2 (backward difference over
        one wheel period, state carried; 0 where it cannot be formed)."""
        v, _ = speed_turn(wheels, self.rules)
        t = wheels.t_ns
        pv = np.concatenate(([self._prev_v_m_s], v))
        pt = np.concatenate(([self._prev_t_ns], t))
        dt_s = np.diff(pt).astype(np.float64) / NS_PER_S
        with np.errstate(divide="ignore", invalid="ignore"):
            acc = np.diff(pv) / dt_s
        if t.shape[0]:
            self._prev_v_m_s, self._prev_t_ns = float(v[-1]), int(t[-1])
        return np.where(np.isfinite(acc) & (dt_s > 0), acc, 0.0)

    def _started_runs(self, straight: BoolArray, tracking: BoolArray) -> BoolArray:
        """Straight samples from the first one where the speed has settled to the command
        (``tracking``) to the end of the straight run: a run starts once the start-up
        transient is over, and a fault that changes the speed later does not end it."""
        rid = np.cumsum(run_starts(straight, self._was_straight))  # 0: run carried over
        hit = np.where(straight & tracking, rid, -1)
        last_hit = np.maximum.accumulate(np.concatenate(([0 if self._started else -1], hit)))
        started = straight & (last_hit[1:] == rid)
        if straight.shape[0]:
            self._was_straight = bool(straight[-1])
            self._started = bool(started[-1])
        return np.asarray(started, dtype=np.bool_)

    def _tracking(self, batch: Batch, t_ns: I64Array) -> BoolArray:
        """True at wheel instants where the wheel speed has followed the commanded speed
        (within ``speed_tol`` of it) for at least ``settle_s`` (always True without a
        command): the static model holds at constant speed only."""
        cmd = batch[Group.CMD]
        j = np.searchsorted(cmd.t_ns, t_ns, side="right") - 1
        v_cmd = np.where(
            j >= 0, cmd.col("linear_m_s")[np.maximum(j, 0)] if len(cmd) else 0.0, self._cmd_v_m_s
        )
        if len(cmd):
            self._cmd_v_m_s = float(cmd.col("linear_m_s")[-1])
        v_wheel, _ = speed_turn(batch[Group.WHEELS], self.rules)
        tol = self.config.speed_tol
        ok = ~np.isfinite(v_cmd) | (np.abs(v_wheel - v_cmd) <= tol * np.abs(v_cmd))
        starts = run_starts(ok, self._track_since_ns != _NO_TIME)
        idx = np.maximum.accumulate(np.where(starts, np.arange(t_ns.shape[0]), -1))
        since = np.where(idx >= 0, t_ns[np.maximum(idx, 0)], self._track_since_ns)
        since = np.where(ok, since, t_ns)
        if t_ns.shape[0]:
            self._track_since_ns = int(since[-1]) if ok[-1] else _NO_TIME
        settled = ok & (t_ns - since >= self.rules.settle_ns)
        return np.asarray(settled, dtype=np.bool_)

    @property
    def alarm(self) -> bool:
        return self._alarm

    def _angles(self, imu: GroupChunk) -> F64Array:
        """(n, 3): pitch (rad), roll (rad) and rise velocity (m/s, :class:`RiseFilter`;
        computed only when the calibration gives a rise gain ``b``)."""
        q = imu.cols(*QUAT_FIELDS)
        if self.b_a_per_n != 0.0:
            rise = self._rise_filter.update(imu.t_ns, imu.cols(*ACCEL_FIELDS), q)
        else:
            rise = np.zeros(imu.t_ns.shape[0])
        return np.column_stack((pitch_rad(q), roll_rad(q), rise))

    def update(self, batch: Batch) -> DetectorOutput:
        wheels = batch[Group.WHEELS]
        imu = batch[Group.IMU]
        t = wheels.t_ns
        flags = self._motion.update(batch, t)
        imu_t = np.concatenate((self._imu_t_ns, imu.t_ns))
        imu_ang = np.concatenate((self._imu_angles, self._angles(imu)))
        if imu.t_ns.shape[0]:
            self._imu_t_ns = imu_t[-1:].copy()
            self._imu_angles = imu_ang[-1:].copy()
        n = t.shape[0]
        if n == 0:
            return self._empty()
        max_age = round(self.config.max_imu_age_s * NS_PER_S)
        angles = align_latest_before(t, imu_t, imu_ang, max_age)
        load = gravity_load_n(self._pitch_filter.update(t, angles[:, 0]), self.mass_kg)
        load += self.inertia_kg * self._accel_m_s2(wheels)
        model = self.a_a_per_n * load + self.f_a
        if self.b_a_per_n != 0.0:
            v, _ = speed_turn(wheels, self.rules)
            rise = rise_load_n(angles[:, 2], v, self.mass_kg, self.config.min_speed_m_s)
            model = model + self.b_a_per_n * rise
        angles = angles[:, :2]
        valid = self._started_runs(flags.straight, self._tracking(batch, t))
        valid &= np.isfinite(model)
        current = mean_current_a(wheels)
        resid = np.where(valid, current - model, np.nan)
        starts = run_starts(valid, self._was_valid)
        self._was_valid = bool(valid[-1])
        ev = evaluate_segments(self._evaluator, resid, starts)
        alarm = self._hold.update(t, self._debounce.update(t, ev.alarm))

        # angle history for labels: keep one row at or before (last - window)
        hist_t = np.concatenate((self._hist_t_ns, t))
        hist_a = np.concatenate((self._hist_angles, angles))
        window_ns = round(self.config.label_window_s * NS_PER_S)
        codes = np.zeros(n, dtype=np.int8)
        prev = self._alarm
        code = self._code
        for i in range(n):  # 18 Hz: a plain loop over alarm transitions is fine
            if alarm[i] and not prev:
                code = self._label(t[i], angles[i], int(ev.side[i]), hist_t, hist_a, window_ns)
            if not alarm[i]:
                code = 0
            codes[i] = code
            prev = bool(alarm[i])
        keep_from = int(np.searchsorted(hist_t, hist_t[-1] - window_ns, side="right")) - 1
        keep_from = max(keep_from, 0)
        self._hist_t_ns = hist_t[keep_from:].copy()
        self._hist_angles = hist_a[keep_from:].copy()
        self._alarm = bool(alarm[-1])
        self._code = code
        return DetectorOutput(
            t_ns=t.copy(),
            residuals={"current_a": resid},
            statistics={"current": ev.statistic},
            thresholds={"current": ev.threshold},
            fault_code=codes,
        )

    def _label(
        self,
        t_ns: int,
        angles_now: F64Array,
        side: int,
        hist_t: I64Array,
        hist_a: F64Array,
        window_ns: int,
    ) -> int:
        j = int(np.searchsorted(hist_t, t_ns - window_ns, side="right")) - 1
        base = hist_a[max(j, 0)]
        d_pitch, d_roll = np.degrees(angles_now - base)
        tilt = self.config.label_tilt_deg
        if abs(d_roll) >= tilt and abs(d_roll) > abs(d_pitch):
            return code_of(Fault.LIFT_SIDE)
        if d_pitch <= -tilt:
            return code_of(Fault.LIFT_FRONT)
        if d_pitch >= tilt:
            return code_of(Fault.LIFT_BACK)
        if side < 0:
            return code_of(Fault.LIFT_WHOLE)
        if side > 0:
            return code_of(Fault.COLLISION)
        return code_of(Fault.EXTERNAL_FORCE)

    def _empty(self) -> DetectorOutput:
        e = np.empty(0)
        return DetectorOutput(
            t_ns=np.empty(0, dtype=np.int64),
            residuals={"current_a": e},
            statistics={"current": e.copy()},
            thresholds={"current": e.copy()},
            fault_code=np.empty(0, dtype=np.int8),
        )

    @classmethod
    def fit(
        cls,
        data: CalibrationData,
        *,
        min_segment_s: float = 5.0,
        pitch_filter_s: float | None = None,
    ) -> dict[str, Any]:
        """Least-squares a and F (eq. 4.17) from the driving-straight segments
        (>= ``min_segment_s``) of fault-free logs, with standard errors from eq. 4.20,
        ``Cov = (H'H)^-1 H'RH (H'H)^-1``, where the noise covariance R is estimated from
        the residual's own autocovariance up to :data:`HAC_LAG_S` (Bartlett weights,
        Newey-West; never across segments): grass load makes the residual autocorrelated,
        and R = sigma^2 I would understate the errors several-fold."""
        mass = data.mass_kg if data.mass_kg is not None else DEFAULT_MASS_KG
        if pitch_filter_s is None:
            pitch_filter_s = DEFAULT_PITCH_FILTER_S
        loads: list[F64Array] = []
        rises: list[F64Array] = []
        currents: list[F64Array] = []
        pitches: list[F64Array] = []
        rules = SegmentRules()
        defaults = PitchCurrentStaticSettings()
        for log in data.logs:
            wheels = log.get(Group.WHEELS)
            imu = log.get(Group.IMU)
            if wheels is None or imu is None or not len(wheels) or not len(imu):
                continue
            flags = motion_flags(log, wheels.t_ns, rules)
            q = imu.cols(*QUAT_FIELDS)
            ang = align_latest_before(
                wheels.t_ns, imu.t_ns, pitch_rad(q)[:, None], int(0.1 * NS_PER_S)
            )[:, 0]
            ang = PitchFilter(pitch_filter_s).update(wheels.t_ns, ang)
            rise_imu = RiseFilter(
                data.rate_hz(Group.IMU), defaults.rise_highpass_s, defaults.rise_filter_s
            ).update(imu.t_ns, imu.cols(*ACCEL_FIELDS), q)
            rise_w = align_latest_before(
                wheels.t_ns, imu.t_ns, rise_imu[:, None], int(0.1 * NS_PER_S)
            )[:, 0]
            v, _ = speed_turn(wheels, rules)
            rise = rise_load_n(rise_w, v, mass, defaults.min_speed_m_s)
            cur = mean_current_a(wheels)
            ok = flags.straight & np.isfinite(ang) & np.isfinite(cur)
            for lo, hi in mask_segments(wheels.t_ns, ok, min_segment_s):
                seg_load = gravity_load_n(ang[lo:hi], mass)
                loads.append(seg_load)
                rises.append(rise[lo:hi])
                currents.append(cur[lo:hi])
                pitches.append(ang[lo:hi])
        if not loads:
            raise CalibrationError(
                f"no driving-straight segment of >= {min_segment_s:g} s found "
                "(needs commanded straight forward driving, or wheel speeds without commands, "
                "with IMU orientation and motor currents); pitch_current_static needs one"
            )
        load = np.concatenate(loads)
        rise = np.concatenate(rises)
        cur = np.concatenate(currents)
        fit_b = bool(np.std(rise) > 0)  # no accelerometer (or no bump): the thesis model
        pitch_span_deg = float(np.degrees(np.ptp(np.concatenate(pitches))))
        n = load.shape[0]
        if np.std(load) * DEFAULT_A_A_PER_N < 1e-3 or pitch_span_deg < 1.0:
            # flat lawn: the slope a is not identifiable; keep the default, fit F only
            a_source = "default"
            h = np.column_stack((np.ones(n), rise)) if fit_b else np.ones((n, 1))
            theta, *_ = np.linalg.lstsq(h, cur - DEFAULT_A_A_PER_N * load, rcond=None)
            resid = cur - DEFAULT_A_A_PER_N * load - h @ theta
        else:
            a_source = "fit"
            cols = (load, np.ones(n), rise) if fit_b else (load, np.ones(n))
            h = np.column_stack(cols)
            theta, *_ = np.linalg.lstsq(h, cur, rcond=None)
            resid = cur - h @ theta
        p = h.shape[1]
        sigma = float(np.sqrt(resid @ resid / (n - p)))
        hac_lag = max(1, round(HAC_LAG_S * data.rate_hz(Group.WHEELS)))
        cov = _sandwich_cov(h, resid, [seg.shape[0] for seg in loads], hac_lag)
        se = np.sqrt(np.maximum(np.diag(cov), 0.0))
        if a_source == "fit":
            a, f = float(theta[0]), float(theta[1])
            a_se, f_se = float(se[0]), float(se[1])
        else:
            a, f = DEFAULT_A_A_PER_N, float(theta[0])
            a_se, f_se = math.nan, float(se[0])
        b, b_se = (float(theta[-1]), float(se[-1])) if fit_b else (0.0, math.nan)
        bounds = np.cumsum([0, *[seg.shape[0] for seg in loads]])
        long_run = max(
            sigma,
            long_run_sigma(
                [resid[lo:hi] for lo, hi in itertools.pairwise(bounds)], lag_max=hac_lag
            ),
        )
        return {
            "a": a,
            "a_unit": "A/N",
            "a_stderr": a_se,
            "a_source": a_source,
            "f": f,
            "f_unit": "A",
            "f_stderr": f_se,
            "b": b,
            "b_unit": "A/N",
            "b_stderr": b_se,
            "mass_kg": float(mass),
            "mass_source": "given" if data.mass_kg is not None else "default",
            "residual_mean": 0.0,
            "residual_mean_unit": "A",
            "residual_sigma": sigma,
            "residual_sigma_unit": "A",
            "residual_sigma_long_run": long_run,
            "residual_sigma_long_run_unit": "A",
            "pitch_span_deg": pitch_span_deg,
            "pitch_filter_s": float(pitch_filter_s),
            "pitch_filter_s_unit": "s",
            "n_samples": int(n),
            "n_segments": len(loads),
        }


def _sandwich_cov(h: F64Array, resid: F64Array, run_lengths: list[int], lag: int) -> F64Array:
    """Newey-West covariance of least-squares parameters, autocovariances within runs."""
    hth_inv = np.linalg.inv(h.T @ h)
    u = h * resid[:, None]
    meat = np.zeros((h.shape[1], h.shape[1]))
    start = 0
    for m in run_lengths:
        seg = u[start : start + m]
        start += m
        meat += seg.T @ seg
        for k in range(1, min(lag, m - 1) + 1):
            w = 1.0 - k / (lag + 1.0)
            g = seg[k:].T @ seg[:-k]
            meat += w * (g + g.T)
    return np.asarray(hth_inv @ meat @ hth_inv, dtype=np.float64)
