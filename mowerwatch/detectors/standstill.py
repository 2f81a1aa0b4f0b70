"""Standstill detector (Norin 2017 §3.1, §5.2): at rest every signal must stay constant.

While no drive command is active (standing, after ``settle_s``; see
:mod:`mowerwatch.detectors.segments`), each channel is compared with its own reference:

=========================  ===========  ====================================================
channel                    unit         what moves it
=========================  ===========  ====================================================
gyro_x, gyro_y, gyro_z     rad/s        any rotation (tilt lifts, a push that turns it)
accel_x, accel_y, accel_z  m/s^2        impacts, tilt (gravity shifts between axes)
accel_norm                 m/s^2        a level lift of the whole mower (|f| pulses)
pitch, roll                rad          a lift that stays tilted (from the IMU quaternion)
wheel_left, wheel_right    rad/s        the mower pushed or sliding (wheels turn)
=========================  ===========  ====================================================

**Reference and noise.** The first ``learn_s`` of every standing period is the reference
window: each IMU channel's reference is its mean there (gyro bias and the resting slope
drop out); the wheel channels' reference is 0 (a standing wheel does not turn). The noise
sigma per channel comes from the calibration table (``<channel>_sigma``); without one it
is learned from the log's own reference windows: the median of the windows' standard
deviations so far, times :data:`LEARNED_SIGMA_MARGIN` (a short-window estimate). Either
way it is floored at :data:`SIGMA_FLOOR`. A window whose spread
exceeds ``reject_factor`` times the sigma in force (for the very first window without
calibration: times :data:`SIGMA_PRIOR`), or whose halves' means differ by more than
:data:`TREND_FACTOR` sigmas (a drift), holds a force, not rest: it is discarded and the
next ``learn_s`` is tried; a wheel window is also rejected while its mean speed exceeds
that limit (the mower still coasting after the stop).

**While learning.** A standing mower is not blind while its reference is learned (``settle_s
+ learn_s`` after each stop, longer while windows are rejected on rough ground): each gyro is
tested against the rate bias kept from the last accepted reference (it does not change with
the pose), ``|gyro - bias| > LEARN_GYRO_SIGMA`` sigmas for :data:`LEARN_GYRO_SAMPLES` samples
in a row alarms. A lift or a kick soon after a stop would otherwise fall into a rejected
window and never be evaluated.

**Re-arm.** After an IMU alarm, once the gyro channels have been quiet for ``rearm_s``
(the mower is still again: set down in a new pose, or held still in the air), the IMU
reference is learned anew from the next ``learn_s``, except the gyro references (the rate
bias does not change with the pose, and a window that still holds slow motion must not
become the new zero). Until the re-arm the disturbance alarms as one episode, also where
its slowly decaying tail dips below the threshold; a re-learning window counts as rest
only when the gyros also read their kept bias (:data:`REST_FACTOR`), since after a set-down
or a push the drive's speed loop creeps the wheels and turns the body for many seconds at
a few sigmas. The alarm clears during that learning; latching is the user's choice. Wheel
channels need no re-arm.

**Evaluation.** ``z = (x - reference) / sigma`` per channel, evaluated with the chosen
evaluation (CUSUM by default) at the channel's own rate; the false-alarm budget
``false_alarms_per_hour`` (or ``alpha`` for the Gaussian test) is split evenly over the
channels. Every channel has its own least CUSUM drift (:data:`MIN_DRIFT_SIGMA`, 3-5 sigmas:
a mower standing on rough ground creeps and tilts at 2-4 sigmas for seconds), and the IMU
channels enter the CUSUM clipped (:data:`CLIP_FRACTION`: a jolt of one or two samples does
not alarm). The
channel states restart with every standing period. Wheel channels hold their
last alarm level between wheel samples. The alarm is a level, raised after ``min_alarm_s``
and held ``hold_s`` after the last alarming sample (bridges chatter).

**Labels.** Per instant, the first rule that matches: a wheel channel alarms ->
``wheel_slip`` (pushed or sliding); pitch moved (more than roll) -> ``lift_front`` if the
nose rose (pitch fell: positive pitch is nose down) else ``lift_back``; roll moved ->
``lift_side``; gyro y alarms -> front / back by the sign of the pitch rate; gyro x ->
``lift_side``; accel x/y alarm more strongly (in threshold units) than accel z/norm ->
``collision``; accel z/norm -> ``lift_whole``; else ``external_force``. One label per
alarm episode: the first instant's, replaced once by the first label that rests on level
evidence (orientation or wheel channels).

Requires only the IMU; commands (or, without them, wheel speeds) tell standing from
driving. With the IMU alone no standing period can be established: residuals stay NaN and
the detector never alarms.
"""

from __future__ import annotations

import math
import warnings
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
    KeyedCalibration,
    MowerGeometry,
    ResidualTest,
    Settings,
    Settle,
    setting,
)
from mowerwatch.detectors.evaluation import (
    Cusum,
    Debounce,
    Evaluated,
    Hold,
    make_evaluator,
)
from mowerwatch.detectors.segments import (
    NS_PER_S,
    MotionState,
    SegmentRules,
    mask_segments,
    motion_flags,
)
from mowerwatch.errors import CalibrationError
from mowerwatch.geometry import pitch_rad, roll_rad
from mowerwatch.signals import (
    Batch,
    BoolArray,
    F64Array,
    Fault,
    Group,
    GroupChunk,
    I8Array,
    I64Array,
)
from mowerwatch.signals import fault_code as code_of

IMU_CHANNELS: tuple[str, ...] = (
    "gyro_x",
    "gyro_y",
    "gyro_z",
    "accel_x",
    "accel_y",
    "accel_z",
    "accel_norm",
    "pitch",
    "roll",
)
WHEEL_CHANNELS: tuple[str, ...] = ("wheel_left", "wheel_right")
CHANNELS: tuple[str, ...] = IMU_CHANNELS + WHEEL_CHANNELS
FOLLOW_CHANNELS: tuple[str, ...] = ("accel_x", "accel_y", "accel_z", "accel_norm", "pitch", "roll")
"""Channels whose reference follows slow change (``follow_s``): orientation and gravity."""
REARM_CHANNELS: tuple[str, ...] = ("gyro_x", "gyro_y", "gyro_z")
"""Channels whose quiet for ``rearm_s`` ends a disturbance (the mower is still again)."""

CHANNEL_UNITS: dict[str, str] = {
    "gyro_x": "rad_s",
    "gyro_y": "rad_s",
    "gyro_z": "rad_s",
    "accel_x": "m_s2",
    "accel_y": "m_s2",
    "accel_z": "m_s2",
    "accel_norm": "m_s2",
    "pitch": "rad",
    "roll": "rad",
    "wheel_left": "rad_s",
    "wheel_right": "rad_s",
}
"""Unit suffix of each channel's residual key (``<channel>_<unit>``)."""

SIGMA_FLOOR: dict[str, float] = {
    "gyro_x": 2e-4,
    "gyro_y": 2e-4,
    "gyro_z": 2e-4,
    "accel_x": 3e-3,
    "accel_y": 3e-3,
    "accel_z": 3e-3,
    "accel_norm": 3e-3,
    "pitch": 0.003,
    "roll": 0.003,
    "wheel_left": 0.05,
    "wheel_right": 0.05,
}
"""Smallest noise sigma ever used per channel (quantised signals at rest can have zero
spread; a zero sigma would alarm on the first LSB). Pitch/roll: 0.003 rad (0.17 deg), since
an IMU's fused attitude wanders slowly after motion while the gyro catches every real
lift's onset anyway. Wheels: about one hall tick per wheel
sample (2 pi / 2048 ticks * 18 Hz = 0.055 rad/s), so an isolated tick of dither at rest
stays far below the threshold."""

MIN_DRIFT_SIGMA: dict[str, float] = {
    "gyro_x": 5.0,
    "gyro_y": 5.0,
    "gyro_z": 5.0,
    "accel_x": 4.0,
    "accel_y": 4.0,
    "accel_z": 4.0,
    "accel_norm": 4.0,
    "pitch": 5.0,
    "roll": 5.0,
    "wheel_left": 8.0,
    "wheel_right": 8.0,
}
"""Least CUSUM drift (sigmas) per channel. A mower standing on rough or steep ground is not
still: its speed loop lets it creep by an encoder tick now and then, and as it creeps over the
rough surface it tilts and turns slowly, at 2-4 sigmas for many seconds (measured on the
tuning hours, ``bench_quiet_hours.py --seed-base 5000``; docs/detectors.md). Gyro: a lift
turns the body at hundreds of sigmas (5 deg/s = 40 sigmas), the creep at 3-4. Accel: x/y
follow the tilt (gravity shifts between the axes); all four share one drift, so that the
label's comparison of horizontal and vertical evidence stays fair under the clipped CUSUM.
Pitch/roll only need to show a tilt that persists (a lift is several degrees; 5 sigmas = 0.9
deg). Wheels (sigma floored at 0.05 rad/s): after a stop the mower coasts, creeps by one or
two encoder ticks per wheel sample (0.055-0.11 rad/s) and on bumpy ground rolls off a bump at
up to 0.3 rad/s (3 cm/s) seconds after the stop; a push or a slide turns them at 1-4 rad/s."""

TREND_FACTOR = 1.0
"""A reference window is rejected when the means of its two halves differ by more than this
many noise sigmas (a slow drift, e.g. an attitude filter still converging, is not rest)."""

REST_FACTOR = 1.0
"""After an alarm, a re-learning window is accepted only when every gyro's mean lies within
this many noise sigmas of the kept gyro bias: the body has stopped turning. Quiet gyros (no
alarm for ``rearm_s``) are not enough: after a set-down or a push, the drive's speed loop
unwinds its integrator and creeps the wheels for 10-20 s, turning the mower at a few gyro
sigmas that decay too slowly for the trend check; armed on that, it alarms seconds later."""

LEARNED_SIGMA_MARGIN = 1.15
"""Factor on a noise sigma learned from the log's own reference windows (no calibration).
Such a sigma is the median spread of a few 1 s windows: for white noise its 95 % upper bound
is already ~1.1 sigma, more for correlated noise; thresholds set from an underestimate alarm
on plain noise. A calibration table's sigma (fitted on minutes of rest) is used as it is."""

LEARN_GYRO_SIGMA = 25.0
"""While a standing period's reference is still being learned (or its windows are rejected
because they hold a force), each gyro is tested against the rate bias kept from the last
accepted reference: ``|gyro - bias| > LEARN_GYRO_SIGMA * sigma`` for
:data:`LEARN_GYRO_SAMPLES` samples in a row alarms. A lift or a kick turns the body at
hundreds of sigmas within a few samples; a mower rocking to rest after a stop, or creeping on
rough ground, stays below about 10 sigmas (docs/detectors.md, measured on the tuning hours).
Times ``threshold_scale``, as every other threshold."""

LEARN_GYRO_SAMPLES = 3
"""Consecutive gyro samples beyond :data:`LEARN_GYRO_SIGMA` for the learning-time test."""

CLIP_FRACTION = 0.45
"""IMU channels under the CUSUM: each standardised sample enters the statistic clipped to
``drift + CLIP_FRACTION * threshold`` sigmas, so that it takes at least three samples in a
row far beyond the drift to alarm (a clipped CUSUM). A mower creeping on rough ground drops
off a root edge now and then: a jolt of one or two IMU samples (20 sigmas of accel z at
1-2 samples, measured on the tuning hours), which an unclipped CUSUM alarms on; a lift
or a kick lasts tens of samples (a kick's contact 0.06-0.2 s, a lift's rise 0.3-1 s). The
residuals are shown unclipped."""

LEAN_FRACTION = 0.5
"""A CUSUM channel whose statistic has reached this fraction of its threshold without alarming
*leans* (side +-2, the sign of its residual). For the labels only: a tilt lift of a standing
mower pushes the IMU up (``accel_z`` / ``accel_norm`` alarm) two or three samples before the
gyro about the lifted axis alarms; that gyro already leans, and names the lift (side / front
/ back) where the vertical alarm alone said ``lift_whole`` (tuning logs: side lifts of 5-10
deg in pauses, standstill's first label lift_side 6 -> see docs/detectors.md)."""

REST_TIMEOUT_S = 15.0
"""Longest wait (s, from the re-arm) for a rotation-free window; after it, a window that is
otherwise still is accepted as before (the rate bias itself may have shifted)."""

SIGMA_PRIOR: dict[str, float] = {
    "gyro_x": 0.005,
    "gyro_y": 0.005,
    "gyro_z": 0.005,
    "accel_x": 0.05,
    "accel_y": 0.05,
    "accel_z": 0.05,
    "accel_norm": 0.05,
    "pitch": 0.005,
    "roll": 0.005,
    "wheel_left": 0.1,
    "wheel_right": 0.1,
}
"""Generous typical rest noise, used only to reject a first reference window that holds a
force (spread > reject_factor * prior) when no calibration is given."""


@dataclass(frozen=True, kw_only=True)
class StandstillSettings(ResidualTest, Settle):
    """Settings of :class:`Standstill` (see the module docstring)."""

    detector: ClassVar[str] = "standstill"
    evaluation: str = setting("cusum", choices=EVALUATIONS)
    drift_sigma: float = setting(0.5, "1", gt=0.0, doc="CUSUM drift k, sigmas")
    cmd_timeout_s: float = setting(1.0, "s", ge=0.0)
    learn_s: float = setting(1.0, "s", gt=0.0, doc="reference window")
    reject_factor: float = setting(4.0, "1", gt=0.0)
    rearm_s: float = setting(2.0, "s", gt=0.0)
    imu_rate_hz: float = setting(180.0, "Hz", gt=0.0)
    wheel_rate_hz: float = setting(18.0, "Hz", gt=0.0)
    min_alarm_s: float = setting(0.0, "s", ge=0.0)
    hold_s: float = setting(0.5, "s", ge=0.0)
    follow_s: float = setting(2.0, "s", ge=0.0, doc="reference follows slow tilt; 0: fixed")


@dataclass(frozen=True, kw_only=True)
class StandstillCalibration(KeyedCalibration):
    """Calibration of :class:`Standstill`: the rest noise sigma per channel
    (``<channel>_sigma`` in the channel's unit; a channel left out learns its sigma from the
    log's own reference windows)."""

    detector: ClassVar[str] = "standstill"
    keyed_pattern: ClassVar[str] = "(?:" + "|".join(CHANNELS) + ")_sigma"


def imu_channels(imu: GroupChunk) -> F64Array:
    """(n, 9) IMU channel values in :data:`IMU_CHANNELS` order."""
    acc = imu.cols("accel_x_m_s2", "accel_y_m_s2", "accel_z_m_s2")
    gyr = imu.cols("gyro_x_rad_s", "gyro_y_rad_s", "gyro_z_rad_s")
    q = imu.cols("quat_w", "quat_x", "quat_y", "quat_z")
    norm = np.sqrt(np.sum(acc * acc, axis=1))
    return np.column_stack((gyr, acc, norm, pitch_rad(q), roll_rad(q)))


def wheel_channels(wheels: GroupChunk) -> F64Array:
    """(n, 2) wheel channel values (rad/s)."""
    return wheels.cols("speed_left_rad_s", "speed_right_rad_s")


class _ChannelGroup:
    """Reference learning and evaluation of the channels of one signal group."""

    def __init__(
        self, owner: Standstill, names: tuple[str, ...], rate_hz: float, zero_reference: bool
    ) -> None:
        self.owner = owner
        self.zero_reference = zero_reference
        self.rearm_idx: list[int] | None = (
            None if zero_reference else [names.index(c) for c in REARM_CHANNELS if c in names]
        )
        self.rearm_ns = round(owner.config.rearm_s * NS_PER_S)
        self.names = names
        self.rate_hz = rate_hz
        per_channel_rate = owner.config.false_alarms_per_hour / len(CHANNELS)
        self.evaluators = [
            make_evaluator(
                owner.config.evaluation,
                sigma=1.0,
                sample_rate_hz=rate_hz,
                alpha=(
                    owner.config.alpha / len(CHANNELS)
                    if owner.config.evaluation == "gaussian" and owner.config.alpha is not None
                    else None
                ),
                false_alarms_per_hour=per_channel_rate,
                drift_sigma=max(owner.config.drift_sigma, MIN_DRIFT_SIGMA.get(c, 0.0)),
                threshold_scale=owner.config.threshold_scale,
            )
            for c in names
        ]
        # the clipped CUSUM on the IMU channels (CLIP_FRACTION); the wheels are not clipped
        self.clip = np.array(
            [
                ev.drift_sigma + CLIP_FRACTION * ev.threshold_sigma
                if isinstance(ev, Cusum) and not zero_reference
                else math.inf
                for ev in self.evaluators
            ]
        )
        self.cal_sigma = np.array(
            [owner.calibrated_sigma.get(c, math.nan) for c in names], dtype=np.float64
        )
        self.floor = np.array([SIGMA_FLOOR[c] for c in names])
        follow_s = owner.config.follow_s
        self.follow_idx = (
            [names.index(c) for c in FOLLOW_CHANNELS if c in names] if follow_s > 0 else []
        )
        self.follow_gain = 1.0 - math.exp(-1.0 / (rate_hz * follow_s)) if follow_s > 0 else 0.0
        self.prior = np.array([SIGMA_PRIOR[c] for c in names])
        self.reset()

    def reset(self) -> None:
        self.window_sigmas: list[F64Array] = []  # accepted windows (learned noise)
        # gyro rate bias of the last accepted reference (kept across standing periods) and
        # each gyro's run of samples beyond LEARN_GYRO_SIGMA while learning
        self.gyro_bias = np.full(len(self.rearm_idx or []), np.nan)
        self.learn_run = np.zeros(len(self.rearm_idx or []), dtype=np.int64)
        self.reset_period()
        for ev in self.evaluators:
            ev.reset()
        self.last_alarm = np.zeros(len(self.names), dtype=np.bool_)
        self.last_stat = np.zeros(len(self.names))
        self.last_side = np.zeros(len(self.names))
        self.piece_disturbed: BoolArray = np.zeros(0, dtype=np.bool_)
        self.disturbed_rows: BoolArray = np.zeros(0, dtype=np.bool_)  # last run(), per row
        self.last_disturbed = np.zeros(1, dtype=np.bool_)  # last row of the previous run()

    def reset_period(self) -> None:
        self.disturbed_since_ns: int | None = None  # first alarm of this period
        self.last_motion_ns = int(np.iinfo(np.int64).min)  # last alarm on a rearm channel
        self.learning = True
        self.kept_reference: F64Array | None = None
        self.rearmed_ns: int | None = None  # when the re-arm rule fired (re-learning)
        self.period_start_ns: int | None = None  # first standing sample of this period
        self.buf_t: list[I64Array] = []
        self.buf_x: list[F64Array] = []
        self.window_start_ns: int | None = None
        self.reference = np.full(len(self.names), np.nan)
        self.last_x = np.full(len(self.names), np.nan)  # last finite value (following channels)
        self.sigma = np.full(len(self.names), np.nan)
        self.learn_run = np.zeros(len(self.rearm_idx or []), dtype=np.int64)

    def sigma_in_force(self) -> F64Array:
        learned = (
            np.median(np.vstack(self.window_sigmas), axis=0)
            if self.window_sigmas
            else np.full(len(self.names), np.nan)
        )
        learned = learned * LEARNED_SIGMA_MARGIN
        s = np.where(np.isfinite(self.cal_sigma), self.cal_sigma, learned)
        return np.where(np.isfinite(s), np.maximum(s, self.floor), np.nan)

    def _finish_window(self) -> bool:
        x = np.concatenate(self.buf_x)
        with warnings.catch_warnings():  # all-NaN channels (field not in the log) stay NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            ref = np.nanmean(x, axis=0) if x.shape[0] else np.full(len(self.names), np.nan)
            spread = np.nanstd(x, axis=0) if x.shape[0] else ref
        known = self.sigma_in_force()
        limit = self.owner.config.reject_factor * np.where(np.isfinite(known), known, self.prior)
        bad = np.isfinite(spread) & (spread > limit)
        if self.zero_reference:
            # a standing wheel reads 0: a window still coasting (rolling off a bump after the
            # stop, at 0.1-0.3 rad/s for a few seconds) is not rest either
            bad |= np.isfinite(ref) & (np.abs(ref) > limit)
        if not self.zero_reference and x.shape[0] >= 4:
            # a still window has no trend: the halves' means agree to within ~2 sigma/sqrt(n)
            half = x.shape[0] // 2
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                trend = np.abs(np.nanmean(x[half:], axis=0) - np.nanmean(x[:half], axis=0))
            scale = np.maximum(np.where(np.isfinite(known), known, spread), self.floor)
            bad |= np.isfinite(trend) & (trend > TREND_FACTOR * scale)
            g = self.rearm_idx
            bias = (
                self.kept_reference[g]
                if self.kept_reference is not None and g
                else (self.gyro_bias if g else None)
            )
            since = self.rearmed_ns if self.rearmed_ns is not None else self.period_start_ns
            if bias is not None and g and since is not None:
                # rest means the body no longer turns: the gyros read the rate bias kept from
                # the last accepted reference (after an alarm: this period's), also after a
                # plain stop or a set-down during learning (the speed loop creeps for seconds)
                waited_ns = int(np.concatenate(self.buf_t)[-1]) - since
                if waited_ns < round(REST_TIMEOUT_S * NS_PER_S):
                    turn = np.abs(ref[g] - bias)
                    bad[g] |= np.isfinite(turn) & (turn > REST_FACTOR * scale[g])
        self.buf_t, self.buf_x = [], []
        self.window_start_ns = None
        if bad.any():
            return False
        self.window_sigmas.append(np.where(np.isfinite(spread), spread, np.nan))
        self.reference = np.zeros_like(ref) if self.zero_reference else ref
        if self.kept_reference is not None and self.rearm_idx:
            self.reference[self.rearm_idx] = self.kept_reference[self.rearm_idx]
        self.sigma = self.sigma_in_force()
        self.learning = False
        if self.rearm_idx:
            self.gyro_bias = self.reference[self.rearm_idx].copy()
        for ev in self.evaluators:
            ev.reset()
        return True

    def _learning_test(
        self, x: F64Array, stat: F64Array, thr: F64Array, alarm: BoolArray, side: I8Array
    ) -> None:
        """The gyro test while learning (:data:`LEARN_GYRO_SIGMA`) on rows ``x`` (m, k);
        fills the gyro columns of ``stat`` (|z|), ``thr``, ``alarm`` and ``side`` in place."""
        g = self.rearm_idx
        if not g or not np.isfinite(self.gyro_bias).any() or x.shape[0] == 0:
            return
        sigma = self.sigma_in_force()[g]
        z = (x[:, g] - self.gyro_bias) / sigma
        limit = LEARN_GYRO_SIGMA * self.owner.config.threshold_scale  # scaled like the rest
        over = np.abs(z) > limit
        run = np.zeros(over.shape, dtype=np.int64)
        for c in range(over.shape[1]):
            # length of the run of exceedances ending at each row, carried across pieces
            o = over[:, c]
            idx = np.arange(o.shape[0])
            last_off = np.maximum.accumulate(np.where(~o, idx, -1))
            carry = np.where(last_off < 0, self.learn_run[c], 0)
            run[:, c] = np.where(o, idx - last_off + carry, 0)
        self.learn_run = run[-1].copy()
        finite = np.isfinite(z)
        stat[:, g] = np.where(finite, np.abs(z), np.nan)
        thr[:, g] = np.where(finite, limit, np.nan)
        alarm[:, g] = run >= LEARN_GYRO_SAMPLES
        side[:, g] = np.where(alarm[:, g], np.sign(z), 0).astype(np.int8)

    def run(self, t_ns: I64Array, x: F64Array, standing: BoolArray) -> tuple[F64Array, Evaluated]:
        """Residuals (n, k) and stacked evaluation for one batch's rows of this group.

        Returns residuals in channel units, and an Evaluated whose arrays are (n, k)."""
        n, k = x.shape
        resid = np.full((n, k), np.nan)
        stat = np.full((n, k), np.nan)
        thr = np.full((n, k), np.nan)
        alarm = np.zeros((n, k), dtype=np.bool_)
        side = np.zeros((n, k), dtype=np.int8)
        disturbed = np.zeros(n, dtype=np.bool_)
        learn_ns = round(self.owner.config.learn_s * NS_PER_S)
        i = 0
        # walk the batch in pieces: non-standing runs, learning windows, evaluation runs
        while i < n:
            if not standing[i]:
                nxt = np.flatnonzero(standing[i:])
                j = n if nxt.size == 0 else i + int(nxt[0])
                self.reset_period()
                i = j
                continue
            end = np.flatnonzero(~standing[i:])
            j = n if end.size == 0 else i + int(end[0])  # standing on [i, j)
            if self.learning:
                if self.window_start_ns is None:
                    self.window_start_ns = int(t_ns[i])
                if self.period_start_ns is None:
                    self.period_start_ns = int(t_ns[i])
                done = np.flatnonzero(t_ns[i:j] - self.window_start_ns >= learn_ns)
                stop = j if done.size == 0 else i + int(done[0])
                self.buf_t.append(t_ns[i:stop])
                self.buf_x.append(x[i:stop])
                if self.rearm_idx:
                    self._learning_test(
                        x[i:stop], stat[i:stop], thr[i:stop], alarm[i:stop], side[i:stop]
                    )
                if done.size:
                    self._finish_window()
                i = stop
                continue
            ref, ref_after, last_x = self._reference_rows(x[i:j])
            z = np.clip((x[i:j] - ref) / self.sigma, -self.clip, self.clip)
            outs = [ev.update(z[:, c]) for c, ev in enumerate(self.evaluators)]
            piece_alarm = np.column_stack([o.alarm for o in outs])
            stop = j if self.rearm_idx is None else self._rearm_point(t_ns[i:j], piece_alarm, i)
            for c, o in enumerate(outs):
                stat[i:stop, c] = o.statistic[: stop - i]
                thr[i:stop, c] = o.threshold[: stop - i]
                alarm[i:stop, c] = o.alarm[: stop - i]
                # a channel building up (statistic at least LEAN_FRACTION of the threshold,
                # not yet alarming) leans to the side of its residual: side +-2
                lean = (~o.alarm) & (o.statistic >= LEAN_FRACTION * o.threshold)
                both = np.where(lean, 2 * np.sign(z[:, c]), o.side).astype(np.int8)
                side[i:stop, c] = both[: stop - i]
            resid[i:stop] = x[i:stop] - ref[: stop - i]
            if stop == j:  # (a re-arm relearns the reference from scratch)
                self.reference, self.last_x = ref_after, last_x
            if self.rearm_idx is not None:
                disturbed[i:stop] = self.piece_disturbed[: stop - i]
            if stop < j:
                # re-learn the reference from the next sample on, keeping the gyro bias
                kept = self.reference.copy()
                self.reset_period()
                self.kept_reference = kept
                self.rearmed_ns = int(t_ns[stop - 1])
            i = stop
        self.disturbed_rows = disturbed
        return resid, Evaluated(stat, thr, alarm, side)

    def _reference_rows(self, x: F64Array) -> tuple[F64Array, F64Array, F64Array]:
        """Reference in force at each of the (m, k) rows (m, k), and the reference and last
        finite values after the last row (k,) each.

        Fixed channels keep the learned reference. Following channels
        (:data:`FOLLOW_CHANNELS`, ``follow_s > 0``) compare each sample with the reference
        before it, which then moves by ``g (x - reference)``, ``g = 1 - exp(-1 / (rate
        follow_s))``: an exponential average of time constant ``follow_s``, started at the
        learned mean (a NaN sample counts as the last finite one). A slow tilt of the
        standing mower (it creeps over a root for seconds after the stop) is followed with a
        lag of ``rate * follow_s``, a few hundredths of a degree; a lift tilts it by degrees
        within a second and is seen before the reference moves much.
        (:func:`scipy.signal.lfilter` with its state carried: cut-invariant.)"""
        m, k = x.shape
        ref = np.broadcast_to(self.reference, (m, k)).copy()
        ref_after = self.reference.copy()
        last_x = self.last_x.copy()
        f = self.follow_idx
        if not f or m == 0:
            return ref, ref_after, last_x
        xf = x[:, f]
        finite = np.isfinite(xf)
        rows = np.arange(m)[:, None]
        idx = np.maximum.accumulate(np.where(finite, rows, -1), axis=0)
        filled = np.where(idx >= 0, np.take_along_axis(xf, np.maximum(idx, 0), axis=0), last_x[f])
        filled = np.where(np.isfinite(filled), filled, self.reference[f])  # nothing seen yet
        g = self.follow_gain
        start = self.reference[f]
        y, _ = lfilter([g], [1.0, -(1.0 - g)], filled, axis=0, zi=((1.0 - g) * start)[None, :])
        ref[:, f] = np.vstack((start[None, :], y[:-1]))
        ref_after[f] = y[-1]
        last_x[f] = filled[-1]
        return ref, ref_after, last_x

    def _rearm_point(self, t_ns: I64Array, piece_alarm: BoolArray, offset: int) -> int:
        """Absolute index just after the sample at which the re-arm rule fires (the end of
        the piece when it does not), updating the disturbed / last-motion state and
        ``piece_disturbed`` (per row of the piece: inside a disturbance not yet re-armed)."""
        n = int(t_ns.shape[0])
        self.piece_disturbed = np.zeros(n, dtype=np.bool_)
        any_alarm = piece_alarm.any(axis=1)
        motion = piece_alarm[:, self.rearm_idx or []].any(axis=1)
        first_dist = np.flatnonzero(any_alarm)
        if self.disturbed_since_ns is None and first_dist.size == 0:
            return offset + n
        disturbed = self.piece_disturbed = np.ones(n, dtype=np.bool_)
        if self.disturbed_since_ns is None:
            disturbed[: first_dist[0]] = False
            self.disturbed_since_ns = int(t_ns[first_dist[0]])
        # last time of motion (or of the disturbance's start, below), carried across batches;
        # not the first alarm of this piece of a disturbance already under way: where the
        # batch was cut would then count as motion
        act = np.where(motion, t_ns, np.iinfo(np.int64).min)
        last_act = np.maximum.accumulate(np.concatenate(([self.last_motion_ns], act)))[1:]
        last_act = np.maximum(last_act, self.disturbed_since_ns)
        fire = np.flatnonzero(disturbed & (t_ns - last_act >= self.rearm_ns))
        if fire.size:
            return offset + int(fire[0]) + 1
        self.last_motion_ns = int(last_act[-1])
        return offset + n


@register
class Standstill(Detector):
    """Any change of the IMU or wheel signals beyond rest noise while standing."""

    name: ClassVar[str] = "standstill"
    calibration_keys: ClassVar[str] = (
        r"(?:gyro_[xyz]|accel_[xyz]|accel_norm|pitch|roll|wheel_left|wheel_right)_sigma"
    )
    title: ClassVar[str] = "Standstill: any change of IMU or wheel signals while not driving"
    requires: ClassVar[dict[Group, tuple[str, ...]]] = {
        Group.IMU: (
            "accel_x_m_s2",
            "accel_y_m_s2",
            "accel_z_m_s2",
            "gyro_x_rad_s",
            "gyro_y_rad_s",
            "gyro_z_rad_s",
        ),
    }
    thesis_ref: ClassVar[str] = "Norin 2017 §3.1, §5.2"

    settings_type: ClassVar[type[Settings]] = StandstillSettings
    calibration_type: ClassVar[type[Calibration]] = StandstillCalibration
    config: StandstillSettings
    warmup_s: ClassVar[float] = 3.0
    """3.0 s measured by scripts/clip_warmup.py (2.0 s by the formula below):
    ``settle_s + learn_s`` of standing before the first reference window closes (and the same
    after every stop): nothing is evaluated before."""

    def __init__(
        self,
        *,
        calibration: Mapping[str, Any] | Calibration | None = None,
        geometry: MowerGeometry | None = None,
        **settings: Any,
    ) -> None:
        super().__init__(calibration=calibration, geometry=geometry, **settings)
        cfg = self.config
        self.rules = SegmentRules(
            settle_s=cfg.settle_s,
            cmd_timeout_s=cfg.cmd_timeout_s,
            wheel_radius_m=self.geometry.wheel_radius_m,
            track_width_m=self.geometry.track_width_m,
        )
        self.cal = StandstillCalibration.from_table(self.calibration)
        self.calibrated_sigma: dict[str, float] = {
            c: self.cal.keyed[f"{c}_sigma"] for c in CHANNELS if f"{c}_sigma" in self.cal.keyed
        }
        self._imu = _ChannelGroup(self, IMU_CHANNELS, cfg.imu_rate_hz, zero_reference=False)
        self._wheels = _ChannelGroup(self, WHEEL_CHANNELS, cfg.wheel_rate_hz, zero_reference=True)
        self._debounce = Debounce(round(cfg.min_alarm_s * NS_PER_S))
        self._hold = Hold(round(cfg.hold_s * NS_PER_S))
        self.reset()

    @property
    def residual_names(self) -> tuple[str, ...]:
        return tuple(f"{c}_{CHANNEL_UNITS[c]}" for c in CHANNELS)

    @property
    def statistic_names(self) -> tuple[str, ...]:
        return CHANNELS

    def derived(self) -> dict[str, SettingValue]:
        out: dict[str, SettingValue] = {
            "imu_threshold_sigma": self._imu.evaluators[0].threshold,
            "wheel_threshold_sigma": self._wheels.evaluators[0].threshold,
        }
        for c, s in self.calibrated_sigma.items():
            out[f"{c}_sigma"] = s
        return out

    def reset(self) -> None:
        self._motion = MotionState(self.rules)
        self._imu.reset()
        self._wheels.reset()
        self._debounce.reset()
        self._hold.reset()
        self._alarm = False
        self._code = 0
        self._code_strong = False

    @property
    def alarm(self) -> bool:
        return self._alarm

    def update(self, batch: Batch) -> DetectorOutput:
        imu = batch[Group.IMU]
        wheels = batch[Group.WHEELS]
        t = np.union1d(imu.t_ns, wheels.t_ns).astype(np.int64)
        n = t.shape[0]
        flags = self._motion.update(batch, t)
        standing = flags.standing
        ii = np.searchsorted(t, imu.t_ns)
        wi = np.searchsorted(t, wheels.t_ns)
        r_imu, e_imu = self._imu.run(imu.t_ns, imu_channels(imu), standing[ii])
        r_wh, e_wh = self._wheels.run(wheels.t_ns, wheel_channels(wheels), standing[wi])

        residuals: dict[str, F64Array] = {}
        statistics: dict[str, F64Array] = {}
        thresholds: dict[str, F64Array] = {}
        alarm_any = np.zeros(n, dtype=np.bool_)
        score = np.zeros((n, len(CHANNELS)))  # statistic / threshold where alarming
        sides = np.zeros((n, len(CHANNELS)))  # held side of each channel's alarm
        col = 0
        for group, idx, resid, ev in (
            (self._imu, ii, r_imu, e_imu),
            (self._wheels, wi, r_wh, e_wh),
        ):
            held = _hold_levels(n, idx, ev.alarm, group.last_alarm, standing)
            held_stat = _hold_levels_f(n, idx, ev.statistic, group.last_stat, standing)
            held_side = _hold_levels_f(
                n, idx, ev.side.astype(np.float64), group.last_side, standing
            )
            if idx.shape[0]:
                group.last_alarm = ev.alarm[-1].copy()
                group.last_stat = np.nan_to_num(ev.statistic[-1], nan=0.0)
                group.last_side = ev.side[-1].astype(np.float64)
            for c, name in enumerate(group.names):
                r = np.full(n, np.nan)
                s = np.full(n, np.nan)
                h = np.full(n, np.nan)
                r[idx] = resid[:, c]
                s[idx] = ev.statistic[:, c]
                h[idx] = ev.threshold[:, c]
                residuals[f"{name}_{CHANNEL_UNITS[name]}"] = r
                statistics[name] = s
                thresholds[name] = h
                alarm_any |= held[:, c]
                thr = group.evaluators[c].threshold
                score[:, col] = np.where(held[:, c], held_stat[:, c] / max(thr, 1e-9), 0.0)
                sides[:, col] = held_side[:, c]
                col += 1
        # a disturbance alarms until the re-arm rule ends it (gyros quiet for rearm_s): its
        # slowly decaying tail near the threshold is one episode, not a string of new ones
        g = self._imu
        alarm_any |= _hold_levels(n, ii, g.disturbed_rows[:, None], g.last_disturbed, standing)[
            :, 0
        ]
        if ii.shape[0]:
            g.last_disturbed = g.disturbed_rows[-1:].copy()
        alarm = self._hold.update(t, self._debounce.update(t, alarm_any))
        instant, strong = _labels(score, sides)
        codes = self._latch(alarm, instant, strong)
        if n:
            self._alarm = bool(alarm[-1])
        return DetectorOutput(
            t_ns=t,
            residuals=residuals,
            statistics=statistics,
            thresholds=thresholds,
            fault_code=codes,
        )

    def _latch(self, alarm: BoolArray, instant: I8Array, strong: BoolArray) -> I8Array:
        """One label per alarm episode: the first instant's label, replaced once by the
        first label that rests on level evidence (orientation or wheel channels)."""
        codes = np.zeros(alarm.shape[0], dtype=np.int8)
        if not alarm.any():
            self._code, self._code_strong = 0, False
            return codes
        d = np.diff(np.concatenate(([0], alarm.astype(np.int8), [0])))
        starts = np.flatnonzero(d == 1)
        ends = np.flatnonzero(d == -1)
        for lo, hi in zip(starts, ends, strict=True):  # a few alarm episodes per batch
            continuing = lo == 0 and self._alarm and self._code
            code, locked = (
                (self._code, self._code_strong)
                if continuing
                else (int(instant[lo]), bool(strong[lo]))
            )
            pos = lo
            if not locked:
                s_idx = np.flatnonzero(strong[lo:hi])
                if s_idx.size:
                    pos = lo + int(s_idx[0])
                    codes[lo:pos] = code
                    code, locked = int(instant[pos]), True
            codes[pos:hi] = code
            self._code, self._code_strong = code, locked
        if not alarm[-1]:
            self._code, self._code_strong = 0, False
        return codes

    @classmethod
    def fit(cls, data: CalibrationData, *, min_segment_s: float = 2.0) -> dict[str, Any]:
        """Per-channel rest noise sigma: pooled standard deviation about each standing
        segment's own mean, over settled standing segments of >= ``min_segment_s``."""
        rules = SegmentRules()
        sums = np.zeros(len(CHANNELS))
        counts = np.zeros(len(CHANNELS))
        n_segments = 0
        for log in data.logs:
            imu = log.get(Group.IMU)
            if imu is None or not len(imu):
                continue
            parts = [(imu, imu_channels(imu), IMU_CHANNELS)]
            wheels = log.get(Group.WHEELS)
            if wheels is not None and len(wheels):
                parts.append((wheels, wheel_channels(wheels), WHEEL_CHANNELS))
            has_motion = any(
                (log.get(g) is not None and len(log[g])) for g in (Group.CMD, Group.WHEELS)
            )
            if not has_motion:
                continue
            for chunk, x, names in parts:
                flags = motion_flags(log, chunk.t_ns, rules)
                segs = mask_segments(chunk.t_ns, flags.standing, min_segment_s)
                if chunk.group is Group.IMU:
                    n_segments += len(segs)
                off = CHANNELS.index(names[0])
                for lo, hi in segs:
                    seg = x[lo:hi]
                    ok = np.isfinite(seg)
                    with warnings.catch_warnings():  # all-NaN channel: no contribution
                        warnings.simplefilter("ignore", RuntimeWarning)
                        dev = seg - np.nanmean(np.where(ok, seg, np.nan), axis=0)
                    sums[off : off + len(names)] += np.nansum(dev * dev, axis=0)
                    counts[off : off + len(names)] += np.maximum(ok.sum(axis=0) - 1, 0)
        if n_segments == 0:
            raise CalibrationError(
                f"no standing segment of >= {min_segment_s:g} s after the settle time found "
                "(needs IMU plus commands or wheel speeds); standstill needs one"
            )
        table: dict[str, Any] = {}
        for c, name in enumerate(CHANNELS):
            if counts[c] > 0:
                table[f"{name}_sigma"] = float(math.sqrt(sums[c] / counts[c]))
                table[f"{name}_sigma_unit"] = CHANNEL_UNITS[name].replace("_", "/")
        table["n_samples"] = int(counts[: len(IMU_CHANNELS)].max())
        table["n_segments"] = n_segments
        return table


def _hold_levels(
    n: int, idx: I64Array, alarm: BoolArray, last: BoolArray, standing: BoolArray
) -> BoolArray:
    """(n, k) alarm levels on the union grid: each row's level holds until the group's next
    sample; cleared wherever the mower is not standing."""
    k = last.shape[0]
    pos = np.searchsorted(idx, np.arange(n), side="right") - 1
    table = np.vstack((last[None, :], alarm)) if k else np.zeros((1, 0), dtype=np.bool_)
    held = table[pos + 1] if n else np.zeros((0, k), dtype=np.bool_)
    return held & standing[:, None]


def _hold_levels_f(
    n: int, idx: I64Array, values: F64Array, last: F64Array, standing: BoolArray
) -> F64Array:
    """Like :func:`_hold_levels` for float statistics (NaN -> 0)."""
    k = last.shape[0]
    pos = np.searchsorted(idx, np.arange(n), side="right") - 1
    table = np.vstack((last[None, :], np.nan_to_num(values, nan=0.0)))
    held = table[pos + 1] if n else np.zeros((0, k))
    return np.where(standing[:, None], held, 0.0)


def _labels(score: F64Array, sides: F64Array) -> tuple[I8Array, BoolArray]:
    """Fault code per instant from which channels alarm (``score`` > 0 = alarming, value =
    statistic / threshold) and the side of each alarm (+1 residual up, -1 down); plus
    whether the label rests on level evidence (orientation or wheel channels)."""
    ci = {c: i for i, c in enumerate(CHANNELS)}
    n = score.shape[0]
    codes = np.full(n, code_of(Fault.EXTERNAL_FORCE), dtype=np.int8)
    done = np.zeros(n, dtype=np.bool_)

    def assign(mask: BoolArray, fault: Fault) -> None:
        nonlocal done
        m = mask & ~done
        codes[m] = code_of(fault)
        done |= m

    s = {c: score[:, i] for c, i in ci.items()}
    d_pitch = sides[:, ci["pitch"]]
    gyro_y = sides[:, ci["gyro_y"]]
    assign((s["wheel_left"] > 0) | (s["wheel_right"] > 0), Fault.WHEEL_SLIP)
    tilt_p = s["pitch"] > 0
    tilt_r = s["roll"] > 0
    pitch_wins = tilt_p & (~tilt_r | (s["pitch"] >= s["roll"]))
    assign(pitch_wins & (d_pitch < 0), Fault.LIFT_FRONT)
    assign(pitch_wins & (d_pitch >= 0), Fault.LIFT_BACK)
    assign(tilt_r, Fault.LIFT_SIDE)
    strong = done.copy()
    gy = s["gyro_y"] > 0
    gx = s["gyro_x"] > 0
    gy_wins = gy & (~gx | (s["gyro_y"] >= s["gyro_x"]))
    assign(gy_wins & (gyro_y < 0), Fault.LIFT_FRONT)  # nose rising: pitch rate < 0
    assign(gy_wins & (gyro_y >= 0), Fault.LIFT_BACK)
    assign(gx, Fault.LIFT_SIDE)
    horiz = np.maximum(s["accel_x"], s["accel_y"])
    vert = np.maximum(s["accel_z"], s["accel_norm"])
    assign((horiz > 0) & (horiz >= vert), Fault.COLLISION)
    # a tilt lift pushes the IMU up a few samples before its rate alarms: a vertical alarm
    # while exactly one gyro (x or y) is building up is the start of that tilt
    lean_x = np.abs(sides[:, ci["gyro_x"]]) == 2
    lean_y = np.abs(sides[:, ci["gyro_y"]]) == 2
    up = vert > 0
    assign(up & lean_x & ~lean_y, Fault.LIFT_SIDE)
    assign(up & lean_y & ~lean_x & (gyro_y < 0), Fault.LIFT_FRONT)
    assign(up & lean_y & ~lean_x & (gyro_y > 0), Fault.LIFT_BACK)
    assign(up, Fault.LIFT_WHOLE)
    return codes, strong
