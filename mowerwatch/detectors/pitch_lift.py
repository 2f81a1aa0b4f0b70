"""Front and back lifts from the body pitch change over short windows (beyond the thesis).

A person lifting the front rotates the mower nose up about the rear axle; lifting the back
rotates it nose down about the caster line (docs/simulator.md). The body pitch rate
``gyro_y`` measures that rotation directly, and on a plane it is zero even in turns and
across slopes: turning rotates the body about its own z axis, so only the terrain's
curvature (bumps, roots, slope changes) and a lift pitch the body. For every window length
``W`` (default 0.25, 0.5 and 1.0 s) the residual is the pitch change over the last ``W``::

    r_W(t) = sum over the samples in (t - W, t] of gyro_y * dt          (rad, + = nose down)

with ``dt`` the IMU sample interval (from the stamps, at most two nominal intervals). Each
side of it is tested on its own: the nose-up deviation ``u = max(mean - r_W, 0)`` and the
nose-down deviation ``d = max(r_W - mean, 0)`` (rad), in two tiers:

* **fast**: ``u`` (``d``) itself, against ``tail_margin`` times its fault-free peak;
* **held** (longest window only): the smallest ``u`` (``d``) over the last ``hold_s``,
  against ``hold_margin`` times its fault-free peak. A root under a caster tilts the nose
  up like a small front lift (thesis §3.2.1), but only while the caster climbs it: the nose
  drops again within a few tenths of a second. A lift holds, so the held tier can use a
  lower threshold.

The terrain part is not modelled: its size is measured. :meth:`PitchLiftDetector.fit`
takes each window's fault-free mean and spread and each side's and tier's largest deviation
over the calibration logs (driving over rough ground and roots, turning on slopes,
standing); each test's Gaussian threshold (from ``false_alarms_per_hour``) is raised until it
clears its margin times that peak, as the other detectors do.

Turns on the spot: a drive wheel climbing a root while the body pivots tilts it about y for
longer than a caster does on a straight leg. While the commanded forward speed is at most
``spin_max_speed_m_s`` and ``|gyro_z|`` exceeds ``spin_rate_rad_s``, and for
``spin_settle_s`` after, the nose-up tests have their own fault-free peaks, fitted on those
samples of the calibration logs only (``dpitch_<ms>ms_peak_up<tier>_spin_rad``, with at least
``MIN_SPIN_S`` of turning), and a wider margin, ``spin_margin``: a few minutes of turns in
calibration see only part of their tail (over 12 tuning hours on rough, steep and bumpy
ground the largest nose-up deviation in a turn reached 2.1 times the calibrated spin peak;
nose down 3.1). There the deviation is scaled by ``margin * peak / (spin_margin * spin
peak)``, at most 1, so that the same threshold stands for the spin peak times
``spin_margin`` and a turn is never tested more finely than driving. The nose-down tests
stay off while turning (a back lift in a turn is found by the current models and the
odometry filter within 0.1-0.2 s), and so does every test without a spin peak (calibration
logs without turns on the spot or without commands).

``evaluation = "cusum"`` (the shared setting) runs Page's test on the same standardised
deviations; the scales are sized for the Gaussian test's single-sample threshold, so the
CUSUM alarms sooner on terrain: not recommended.

Labels: nose up -> ``lift_front``; nose down -> ``lift_back`` (when both alarm, the test
furthest beyond its threshold decides).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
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
    Calibration,
    KeyedCalibration,
    MowerGeometry,
    ResidualTest,
    Settings,
    setting,
)
from mowerwatch.detectors.evaluation import Evaluator, make_evaluator
from mowerwatch.detectors.odometry import whole_log_batch
from mowerwatch.detectors.pitch_current_arx import effective_sigma
from mowerwatch.detectors.running import WindowMin, WindowSums
from mowerwatch.errors import CalibrationError
from mowerwatch.signals import Batch, BoolArray, F64Array, Fault, Group, I64Array, fault_code

DEFAULT_SIGMA_RAD = 0.01
"""Uncalibrated fault-free spread of each window's pitch change, rad."""
DEFAULT_PEAK_RAD = 0.07
"""Uncalibrated largest fault-free pitch change (about 4 deg, rough ground), rad."""
MIN_SPIN_S = 10.0
"""Least time turning on the spot (s, summed over the calibration logs) to fit spin peaks."""
SIDES: tuple[str, ...] = ("up", "down")
"""The two sides of a pitch change: nose up (front lift, pitch falls) and nose down (back lift)."""
TIERS: tuple[str, ...] = ("", "_held")
"""Suffixes of the two tiers' tests: fast and held (see the module docstring)."""
MIN_SIGMA_RAD = 1e-5
"""Floor of a fitted spread, rad (a perfectly quiet log must not give a zero sigma)."""


def parse_windows_s(spec: str) -> tuple[float, ...]:
    """Window lengths in s from a comma-separated setting such as ``"0.25,0.5,1.0"``."""
    try:
        windows = tuple(sorted({float(w) for w in spec.split(",") if w.strip()}))
    except ValueError as err:
        raise ValueError(f"windows_s={spec!r} must be comma-separated numbers") from err
    if not windows or min(windows) <= 0 or not all(math.isfinite(w) for w in windows):
        raise ValueError(f"windows_s={spec!r} needs at least one window > 0 s")
    return windows


def window_key(window_s: float) -> str:
    """Channel key of a window, e.g. ``dpitch_250ms``."""
    return f"dpitch_{round(window_s * 1000)}ms"


PEAK_KEYS = (
    r"dpitch_\d+ms_(?:mean|sigma|peak_up|peak_down|peak_up_held|peak_down_held)(?:_spin)?_rad"
)
"""Pattern of the per-window calibration keys."""


@dataclass(frozen=True, kw_only=True)
class PitchLiftCalibration(KeyedCalibration):
    """Calibration of :class:`PitchLiftDetector` (what its ``fit`` writes): per window
    ``dpitch_<ms>ms_mean_rad``, ``_sigma_rad``, ``_peak_up_rad`` (largest nose-up deviation),
    ``_peak_down_rad`` (largest nose-down deviation) and the same held over ``hold_s``
    (``_peak_up_held_rad``, ``_peak_down_held_rad``), else the DEFAULT_* values of this
    module."""

    detector: ClassVar[str] = "pitch_lift"
    keyed_pattern: ClassVar[str] = PEAK_KEYS


@dataclass(frozen=True, kw_only=True)
class PitchLiftSettings(ResidualTest):
    """Settings of :class:`PitchLiftDetector` (see the module docstring)."""

    detector: ClassVar[str] = "pitch_lift"
    windows_s: str = setting("0.25,0.5,1.0", "s", doc="comma-separated window lengths")
    imu_rate_hz: float = setting(180.0, "Hz", gt=0.0)
    tail_margin: float = setting(2.0, "1", ge=0.0, doc="fast tier")
    hold_s: float = setting(0.5, "s", ge=0.0)
    hold_margin: float = setting(1.75, "1", ge=0.0, doc="held tier")
    spin_rate_rad_s: float = setting(0.2, "rad/s", gt=0.0)
    spin_settle_s: float = setting(0.5, "s", ge=0.0)
    spin_max_speed_m_s: float = setting(0.05, "m/s", ge=0.0)
    spin_margin: float = setting(
        3.0, "1", gt=0.0, doc="nose-up tests while turning on the spot, times the spin peak"
    )

    def check(self) -> None:
        try:
            parse_windows_s(self.windows_s)  # a window shorter than a sample holds one
        except ValueError as err:
            raise self.error(str(err)) from err


@register
class PitchLiftDetector(Detector):
    """Nose-up / nose-down pitch change over short windows beyond what the terrain gives."""

    name: ClassVar[str] = "pitch_lift"
    title: ClassVar[str] = "Pitch change over 0.25/0.5/1 s beyond the terrain's (front/back lift)"
    calibration_keys: ClassVar[str] = r"windows_s|hold_s|spin_s|" + PEAK_KEYS
    requires: ClassVar[dict[Group, tuple[str, ...]]] = {
        Group.IMU: ("gyro_y_rad_s", "gyro_z_rad_s"),
    }
    thesis_ref: ClassVar[str] = "beyond the thesis (issue 12)"
    settings_type: ClassVar[type[Settings]] = PitchLiftSettings
    calibration_type: ClassVar[type[Calibration]] = PitchLiftCalibration
    config: PitchLiftSettings
    warmup_s: ClassVar[float] = 1.5
    """The longest default window plus ``hold_s``."""

    def __init__(
        self,
        *,
        calibration: Mapping[str, Any] | Calibration | None = None,
        geometry: MowerGeometry | None = None,
        **settings: Any,
    ) -> None:
        super().__init__(calibration=calibration, geometry=geometry, **settings)
        c = self.config
        self._windows = parse_windows_s(c.windows_s)
        self._n = {window_key(w): max(1, round(w * c.imu_rate_hz)) for w in self._windows}
        self._dt_max_s = 2.0 / c.imu_rate_hz
        cal = PitchLiftCalibration.from_table(self.calibration)
        self.means: dict[str, float] = {}
        self.sigmas: dict[str, float] = {}
        self.peaks: dict[str, float] = {}
        """``<window>_<side>`` -> largest fault-free deviation on that side, rad."""
        self.spin_peaks: dict[str, float] = {}
        """The same while turning on the spot, rad (NaN: not calibrated, not tested there)."""
        self.spin_factor: dict[str, float] = {}
        """What a deviation is multiplied by while turning on the spot (0: not tested)."""
        self.scales: dict[str, float] = {}
        """``<window>_<side>`` -> spread the side's test standardises with, rad."""
        self._hold_n = max(1, round(c.hold_s * c.imu_rate_hz) + 1)
        self._held_key = window_key(max(self._windows))
        """The held tier tests the longest window only (a held lift has no pitch rate)."""
        for k in self._n:
            self.means[k] = cal.value(f"{k}_mean_rad", 0.0)
            self.sigmas[k] = max(cal.value(f"{k}_sigma_rad", DEFAULT_SIGMA_RAD), MIN_SIGMA_RAD)
            for side in SIDES:
                for tier, margin in zip(TIERS, (c.tail_margin, c.hold_margin), strict=True):
                    if tier and k != self._held_key:
                        continue
                    ks = f"{k}_{side}{tier}"
                    self.peaks[ks] = cal.value(f"{k}_peak_{side}{tier}_rad", DEFAULT_PEAK_RAD)
                    sp = cal.value(f"{k}_peak_{side}{tier}_spin_rad", math.nan)
                    self.spin_peaks[ks] = sp
                    # nose up only: a back lift in a turn is the current models' and odometry's
                    self.spin_factor[ks] = (
                        min(1.0, margin * self.peaks[ks] / (c.spin_margin * sp))
                        if side == "up" and sp > 0
                        else 0.0
                    )
                    self.scales[ks] = effective_sigma(
                        "gaussian",
                        self.sigmas[k],
                        0.0,
                        self.peaks[ks],
                        margin,
                        c.alpha,
                        c.false_alarms_per_hour,
                        c.imu_rate_hz,
                    )
        self._held = WindowMin(self._hold_n, len(SIDES))
        self._held_spin = WindowMin(self._hold_n, len(SIDES))
        self._spin = WindowSums(max(1, round(c.spin_settle_s * c.imu_rate_hz) + 1))
        self._sums = WindowSums(max(self._n.values()))
        self.reset()

    @property
    def residual_names(self) -> tuple[str, ...]:
        return tuple(f"{k}_rad" for k in self._n)

    @property
    def statistic_names(self) -> tuple[str, ...]:
        return tuple(self._test_keys())

    def _test_keys(self) -> list[str]:
        return [
            f"{k}_{side}{tier}"
            for k in self._n
            for side in SIDES
            for tier in TIERS
            if not tier or k == self._held_key
        ]

    def derived(self) -> dict[str, SettingValue]:
        out: dict[str, SettingValue] = {}
        for k in self._n:
            out[f"{k}_mean_rad"] = self.means[k]
            out[f"{k}_sigma_rad"] = self.sigmas[k]
            for side in SIDES:
                for tier in TIERS if k == self._held_key else TIERS[:1]:
                    out[f"{k}_peak_{side}{tier}_rad"] = self.peaks[f"{k}_{side}{tier}"]
                    out[f"{k}_scale_{side}{tier}_rad"] = self.scales[f"{k}_{side}{tier}"]
        return out

    def reset(self) -> None:
        c = self.config
        self._sums.reset()
        self._held.reset()
        self._held_spin.reset()
        self._spin.reset()
        self._cmd_v = math.nan
        self._last_t_ns: int | None = None
        self._tests: dict[str, Evaluator] = {
            ks: make_evaluator(
                c.evaluation,
                sigma=self.scales[ks],
                sample_rate_hz=c.imu_rate_hz,
                mean=0.0,
                alpha=c.alpha,
                false_alarms_per_hour=c.false_alarms_per_hour,
                threshold_scale=c.threshold_scale,
            )
            for ks in self._test_keys()
        }
        self._alarm = False

    @property
    def alarm(self) -> bool:
        return self._alarm

    def pitch_changes(self, batch: Batch) -> tuple[I64Array, dict[str, F64Array]]:
        """Per IMU sample: t_ns and the pitch change over each window, rad (+ = nose down;
        NaN until the window is full or while it holds a missing rate)."""
        imu = batch[Group.IMU]
        t = imu.t_ns
        if not len(imu):
            return t, {k: np.empty(0) for k in self._n}
        prev = np.concatenate(([t[0] if self._last_t_ns is None else self._last_t_ns], t[:-1]))
        dt = (t - prev).astype(np.float64) / 1e9
        if self._last_t_ns is None:
            dt[0] = 1.0 / self.config.imu_rate_hz
        dt = np.minimum(dt, self._dt_max_s)
        self._last_t_ns = int(t[-1])
        c_all, k_all = self._sums.extend(imu.col("gyro_y_rad_s") * dt)
        return t, {k: self._sums.windows(c_all, k_all, n)[:, 0] for k, n in self._n.items()}

    def spinning(self, batch: Batch) -> BoolArray:
        """Per IMU sample: whether the mower turned on the spot (commanded forward speed at
        most ``spin_max_speed_m_s`` and ``|gyro_z|`` above ``spin_rate_rad_s``) within the
        last ``spin_settle_s``. A wheel climbing a root while the body pivots tilts it about y
        for longer than a caster does on a straight leg; the tests are off then (a lift
        during a turn on the spot is left to the other detectors). Without commands: never."""
        imu = batch[Group.IMU]
        cmd = batch[Group.CMD]
        if not len(imu):
            return np.empty(0, dtype=np.bool_)
        v_cmd = cmd.col("linear_m_s")
        j = np.searchsorted(cmd.t_ns, imu.t_ns, side="right") - 1  # command before IMU at ties
        v = np.where(j >= 0, v_cmd[np.maximum(j, 0)] if len(cmd) else 0.0, self._cmd_v)
        if len(cmd):
            self._cmd_v = float(v_cmd[-1])
        c = self.config
        with np.errstate(invalid="ignore"):
            spin = (np.abs(v) <= c.spin_max_speed_m_s) & (
                np.abs(imu.col("gyro_z_rad_s")) > c.spin_rate_rad_s
            )
        c_all, _ = self._spin.extend(spin.astype(np.float64))
        d, m = self._spin.depth, spin.shape[0]
        # turns on the spot among the last `depth` samples (before the first sample the
        # carried cumulative count is NaN: nothing was seen, i.e. 0)
        counts = c_all[d:, 0] - np.nan_to_num(c_all[:m, 0])
        return np.asarray(counts > 0.5, dtype=np.bool_)

    def deviation_parts(
        self, batch: Batch
    ) -> tuple[I64Array, dict[str, F64Array], dict[str, F64Array], dict[str, F64Array], BoolArray]:
        """Per IMU sample: t_ns, the pitch change of each window (rad, key ``dpitch_<ms>ms``),
        each test's one-sided deviation (rad >= 0, key ``dpitch_<ms>ms_<side><tier>``; NaN
        where undefined) as the driving test sees it (0 while turning on the spot) and as the
        spin test sees it (unscaled; the held tier over those samples too), and whether the
        mower turned on the spot (:meth:`spinning`)."""
        t, changes = self.pitch_changes(batch)
        spun = self.spinning(batch)
        raw: dict[str, F64Array] = {}
        for k, r in changes.items():
            mean = self.means[k]
            with np.errstate(invalid="ignore"):
                raw[f"{k}_up"] = np.maximum(mean - r, 0.0)
                raw[f"{k}_down"] = np.maximum(r - mean, 0.0)
        drive = {ks: np.where(spun, 0.0, v) for ks, v in raw.items()}
        spin = dict(raw)
        k = self._held_key
        if t.shape[0]:
            held = self._held.update(np.column_stack([drive[f"{k}_{side}"] for side in SIDES]))
            held_spin = self._held_spin.update(
                np.column_stack([raw[f"{k}_{side}"] for side in SIDES])
            )
        else:
            held = held_spin = np.empty((0, len(SIDES)))
        for i, side in enumerate(SIDES):
            drive[f"{k}_{side}_held"] = held[:, i]
            spin[f"{k}_{side}_held"] = held_spin[:, i]
        return t, changes, drive, spin, spun

    def deviations(self, batch: Batch) -> tuple[I64Array, dict[str, F64Array], dict[str, F64Array]]:
        """Per IMU sample: t_ns, the pitch change of each window (rad) and each test's
        deviation (rad >= 0; NaN where undefined): the driving one, or while turning on the
        spot the spin one times ``spin_factor`` (see :meth:`deviation_parts`)."""
        t, changes, drive, spin, spun = self.deviation_parts(batch)
        dev = {
            ks: np.where(spun, spin[ks] * self.spin_factor[ks], v) if self.spin_factor[ks] else v
            for ks, v in drive.items()
        }
        return t, changes, dev

    def update(self, batch: Batch) -> DetectorOutput:
        t, changes, dev = self.deviations(batch)
        m = t.shape[0]
        if m == 0:
            return DetectorOutput.empty()
        stats: dict[str, F64Array] = {}
        thr: dict[str, F64Array] = {}
        best = np.zeros(m)  # largest statistic / threshold among alarming tests
        side = np.zeros(m, dtype=np.int8)
        for ks in self._test_keys():
            ev = self._tests[ks].update(dev[ks])
            stats[ks], thr[ks] = ev.statistic, ev.threshold
            ratio = np.where(ev.alarm, ev.statistic / ev.threshold, 0.0)
            take = ratio > best
            best = np.where(take, ratio, best)
            side = np.where(take, -1 if "_up" in ks else 1, side).astype(np.int8)
        codes = np.where(
            side < 0,
            fault_code(Fault.LIFT_FRONT),
            np.where(side > 0, fault_code(Fault.LIFT_BACK), 0),
        ).astype(np.int8)
        self._alarm = bool(codes[-1] > 0)
        return DetectorOutput(
            t_ns=t.copy(),
            residuals={f"{k}_rad": r for k, r in changes.items()},
            statistics=stats,
            thresholds=thr,
            fault_code=codes,
        )

    @classmethod
    def fit(
        cls, data: CalibrationData, *, windows_s: str = "0.25,0.5,1.0", hold_s: float = 0.5
    ) -> dict[str, Any]:
        """Fault-free mean and spread of each window's pitch change, and the largest
        deviation of each side and tier (two passes: the deviations need the mean)."""
        vals: dict[str, list[F64Array]] = {}
        for log in data.logs:
            det0 = cls(windows_s=windows_s, hold_s=hold_s, **data.rate_settings(cls))
            _, changes = det0.pitch_changes(whole_log_batch(log))
            for k, v in changes.items():
                vals.setdefault(k, []).append(v[np.isfinite(v)])
        out: dict[str, Any] = {
            "windows_s": windows_s,
            "windows_s_unit": "s",
            "hold_s": hold_s,
            "hold_s_unit": "s",
        }
        n_min: int | None = None
        for k, parts in vals.items():
            v = np.concatenate(parts) if parts else np.empty(0)
            n_min = v.size if n_min is None else min(n_min, v.size)
            if v.size < 100:
                raise CalibrationError(
                    f"{cls.name}: too few IMU pitch-rate samples for {k} ({v.size}; need a "
                    "log with gyro_y of at least a few seconds)"
                )
            out[f"{k}_mean_rad"] = float(v.mean())
            out[f"{k}_mean_rad_unit"] = "rad"
            out[f"{k}_mean_rad_stderr"] = float(v.std() / np.sqrt(v.size))
            out[f"{k}_sigma_rad"] = float(max(v.std(), MIN_SIGMA_RAD))
            out[f"{k}_sigma_rad_unit"] = "rad"
        if n_min is None:
            raise CalibrationError(f"{cls.name}: no log with an IMU pitch rate")
        det = cls(calibration=out, windows_s=windows_s, hold_s=hold_s, **data.rate_settings(cls))
        peaks: dict[str, float] = {}
        spin_peaks: dict[str, float] = {}
        spin_s = 0.0
        for log in data.logs:
            det.reset()
            _, _, drive, spin, spun = det.deviation_parts(whole_log_batch(log))
            spin_s += float(spun.sum()) / det.config.imu_rate_hz
            for ks, d in drive.items():
                ok = d[np.isfinite(d)]
                peaks[ks] = max(peaks.get(ks, 0.0), float(ok.max()) if ok.size else 0.0)
                d_spin = spin[ks][spun]
                ok = d_spin[np.isfinite(d_spin)]
                spin_peaks[ks] = max(spin_peaks.get(ks, 0.0), float(ok.max()) if ok.size else 0.0)
        for k in vals:
            for test in (f"{side}{tier}" for side in SIDES for tier in TIERS):
                if f"{k}_{test}" not in peaks:
                    continue
                out[f"{k}_peak_{test}_rad"] = peaks[f"{k}_{test}"]
                out[f"{k}_peak_{test}_rad_unit"] = "rad"
                if spin_s >= MIN_SPIN_S:
                    out[f"{k}_peak_{test}_spin_rad"] = spin_peaks[f"{k}_{test}"]
                    out[f"{k}_peak_{test}_spin_rad_unit"] = "rad"
        out["spin_s"] = spin_s
        out["spin_s_unit"] = "s"
        out["n_samples"] = int(n_min)
        out["residual_sigma"] = max(out[f"{k}_sigma_rad"] for k in vals)
        return out
