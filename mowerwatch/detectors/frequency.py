"""Loss of ground-induced current fluctuation: short-time spectra of each motor current
(Norin 2017 §4.3, §5.1.3).

Rough ground makes each wheel's PID current fluctuate; a wheel off the ground turns freely
and its current goes flat. For every wheel and every window length (``windows_s``, default
0.56, 1.11 and 1.67 s: N = 10, 20 and 30 samples at 18 Hz, 6, 11 and 17 at 10 Hz; N is the
window times ``wheel_rate_hz``, rounded) the detector takes the last N currents,
removes their mean and computes the periodogram ``|X_f|^2 / N`` (A^2, rectangular window);
the residual is the natural log of its energy at frequencies ``>= hf_low_hz``::

    r_{wheel,N} = ln(E_hf + eps) - mu_{wheel,N}         (dimensionless, ln of A^2 ratio)

with ``mu`` and ``sigma`` the fault-free mean and spread of ``ln E_hf`` (from :meth:`fit`;
defaults below). Only a *drop* is a fault sign: the residual is evaluated one-sided (values
above the mean are clipped to it before the test). A window is defined only while driving
(straight or turning, ``settle_s`` after the command started it) and when every sample in it
was driving. The statistic is autocorrelated (windows overlap by N - 1 samples), so the
default evaluation is the Gaussian test, whose per-sample false-alarm probability does not
depend on that; calibrate the rate on fault-free logs.

Labels: both wheels flat -> ``lift_whole`` (a back lift also takes both drive wheels off the
ground and is reported as ``lift_whole`` here); one wheel -> ``lift_side``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, ClassVar

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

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
    Settle,
    setting,
)
from mowerwatch.detectors.evaluation import (
    Evaluator,
    long_run_sigma,
)
from mowerwatch.detectors.odometry import channel_evaluators, whole_log_batch
from mowerwatch.detectors.pitch_current_arx import effective_sigma, run_lengths
from mowerwatch.detectors.segments import MotionState, SegmentRules
from mowerwatch.errors import CalibrationError
from mowerwatch.signals import Batch, F64Array, Fault, Group, I64Array, fault_code

WHEELS: tuple[str, ...] = ("left", "right")
ENERGY_FLOOR_A2 = 1e-12
"""Added to the band energy before the log, A^2; a window whose variance is at or below it is
exactly constant (a frozen sensor) and has no residual."""

DEFAULT_MEAN_LN_A2 = -7.4
"""Uncalibrated fault-free mean of ``ln E`` (A^2 under the log), from the simulator."""
DEFAULT_SIGMA_LN = 1.0
DEFAULT_LONG_RUN_FACTOR = 0.25
"""Uncalibrated long-run sigma of ``ln E`` per window sample (times the window length)."""
DEFAULT_PEAK_DROP_LN = 3.5
"""Uncalibrated largest fault-free drop of ``ln E`` below its mean."""


MIN_WINDOW_SAMPLES = 4
"""Shortest window, samples (a shorter one has no band to speak of)."""

DEFAULT_WINDOWS_S = "0.56,1.11,1.67"
"""Default window lengths, s: 10, 20 and 30 samples at the reference mower's 18 Hz."""


def parse_windows_s(spec: str) -> tuple[float, ...]:
    """Window lengths in seconds from a comma-separated setting such as ``"0.56,1.11,1.67"``.

    >>> parse_windows_s("1.11, 0.56")
    (0.56, 1.11)
    """
    try:
        windows = tuple(sorted({float(w) for w in spec.split(",") if w.strip()}))
    except ValueError as err:
        raise ValueError(f"windows_s={spec!r} must be comma-separated numbers of seconds") from err
    if not windows or not all(w > 0 and np.isfinite(w) for w in windows):
        raise ValueError(f"windows_s={spec!r} needs at least one window of > 0 s")
    return windows


def window_samples(spec: str, rate_hz: float) -> tuple[int, ...]:
    """Window lengths in samples at ``rate_hz``: each of ``windows_s`` times the rate,
    rounded (windows that round alike are one); ValueError when one is shorter than
    :data:`MIN_WINDOW_SAMPLES`.

    >>> window_samples(DEFAULT_WINDOWS_S, 18.0), window_samples(DEFAULT_WINDOWS_S, 10.0)
    ((10, 20, 30), (6, 11, 17))
    """
    windows = parse_windows_s(spec)
    samples = tuple(sorted({round(w * rate_hz) for w in windows}))
    if samples[0] < MIN_WINDOW_SAMPLES:
        raise ValueError(
            f"windows_s={spec!r}: {windows[0]:g} s is {samples[0]} sample(s) at "
            f"{rate_hz:g} Hz; every window needs >= {MIN_WINDOW_SAMPLES} samples "
            f"(>= {MIN_WINDOW_SAMPLES / rate_hz:.3g} s at this rate)"
        )
    return samples


_BLOCK = 2048
"""Windows per vectorised block in :func:`hf_log_energy` (bounds the temporary arrays)."""


@lru_cache(maxsize=32)
def _dft_rows(window: int, rate_hz: float, hf_low_hz: float) -> tuple[F64Array, F64Array, F64Array]:
    """cos and sin rows (bins x samples) of the band's DFT bins, and each bin's one-sided
    weight (2, or 1 for the Nyquist bin of an even window)."""
    freqs = np.arange(window // 2 + 1) * rate_hz / window
    k = np.flatnonzero(freqs >= hf_low_hz)
    phase = 2.0 * np.pi * np.outer(k, np.arange(window)) / window
    rows = (np.cos(phase), np.sin(phase), np.where(2 * k == window, 1.0, 2.0))
    for r in rows:
        r.setflags(write=False)  # cached and shared
    return rows


def hf_log_energy(current_a: F64Array, window: int, rate_hz: float, hf_low_hz: float) -> F64Array:
    """ln of the band periodogram energy of each full window ending at each sample.

    ``current_a``: (n,) samples; returns (n - window + 1,) values, A^2 under the log. The
    energy is the one-sided periodogram summed over the bins at ``>= hf_low_hz`` and divided
    by the window length, so with every non-DC bin it equals the window's variance
    (Parseval). The DFT is evaluated as row-wise sums against cached cos/sin rows rather than
    with an FFT, whose batched transforms round differently with the number of windows: the
    value of a window must not depend on how the log is cut into batches.
    """
    if current_a.shape[0] < window:
        return np.empty(0)
    seg = sliding_window_view(current_a, window)
    seg = seg - seg.mean(axis=1, keepdims=True)
    cos_kn, sin_kn, weight = _dft_rows(window, rate_hz, hf_low_hz)
    energy = np.empty(seg.shape[0])
    for lo in range(0, seg.shape[0], _BLOCK):
        part = seg[lo : lo + _BLOCK, None, :]
        re = (part * cos_kn).sum(axis=2)  # row-wise sums: no batched-FFT rounding
        im = (part * sin_kn).sum(axis=2)
        energy[lo : lo + _BLOCK] = ((re * re + im * im) * weight).sum(axis=1) / window
    energy /= window
    # an exactly constant window is a frozen or saturated sensor, not a quiet ground
    constant = (seg * seg).sum(axis=1) / window <= ENERGY_FLOOR_A2
    return np.asarray(
        np.where(constant, np.nan, np.log(energy + ENERGY_FLOOR_A2)), dtype=np.float64
    )


def _key(wheel: str, window: int) -> str:
    return f"{wheel}_w{window}"


@dataclass(frozen=True, kw_only=True)
class FrequencyCalibration(KeyedCalibration):
    """Calibration of :class:`FrequencyDetector` (what its ``fit`` writes): per wheel and
    window ``<wheel>_w<N>_mean_ln_a2``, ``_sigma_ln``, ``_sigma_long_run_ln`` and
    ``_peak_drop_ln`` (else the DEFAULT_* values of this module)."""

    detector: ClassVar[str] = "frequency"
    keyed_pattern: ClassVar[str] = (
        r"(?:left|right)_w\d+_(?:mean_ln_a2|sigma_ln|sigma_long_run_ln|peak_drop_ln)"
    )


@dataclass(frozen=True, kw_only=True)
class FrequencySettings(ResidualTest, Settle):
    """Settings of :class:`FrequencyDetector` (see the module docstring)."""

    detector: ClassVar[str] = "frequency"
    renamed: ClassVar[Mapping[str, str]] = {
        "windows": (
            "the windows are in seconds now: write windows_s (e.g. windows_s = "
            f'"{DEFAULT_WINDOWS_S}", the former windows = "10,20,30" at 18 Hz)'
        )
    }
    windows_s: str = setting(DEFAULT_WINDOWS_S, "s", doc="comma-separated window lengths")
    hf_low_hz: float = setting(0.5, "Hz", gt=0.0)
    wheel_rate_hz: float = setting(18.0, "Hz", gt=0.0)
    tail_margin: float = setting(1.25, "1", ge=0.0)

    def check(self) -> None:
        try:
            window_samples(self.windows_s, self.wheel_rate_hz)
        except ValueError as err:
            raise self.error(str(err)) from err
        if not self.hf_low_hz < self.wheel_rate_hz / 2:
            raise self.error(
                f"hf_low_hz = {self.hf_low_hz!r} must be below wheel_rate_hz / 2 "
                f"= {self.wheel_rate_hz / 2:g}"
            )


@register
class FrequencyDetector(Detector):
    """Drop of each motor current's high-frequency energy while driving (thesis §4.3)."""

    name: ClassVar[str] = "frequency"
    calibration_keys: ClassVar[str] = (
        r"hf_low_hz|(?:left|right)_w\d+_(?:mean_ln_a2|sigma_ln|sigma_long_run_ln|"
        r"peak_drop_ln)"
    )
    title: ClassVar[str] = (
        "Motor-current high-band energy drop, windows 0.56/1.11/1.67 s (thesis §4.3)"
    )
    requires: ClassVar[dict[Group, tuple[str, ...]]] = {
        Group.WHEELS: ("current_left_a", "current_right_a"),
        Group.CMD: ("linear_m_s", "angular_rad_s"),
    }
    thesis_ref: ClassVar[str] = "Norin 2017 §4.3, §5.1.3"

    settings_type: ClassVar[type[Settings]] = FrequencySettings
    calibration_type: ClassVar[type[Calibration]] = FrequencyCalibration
    config: FrequencySettings
    warmup_s: ClassVar[float] = 2.7
    """``settle_s`` of driving plus the longest window (1.67 s)."""

    def __init__(
        self,
        *,
        calibration: Mapping[str, Any] | Calibration | None = None,
        geometry: MowerGeometry | None = None,
        **settings: Any,
    ) -> None:
        super().__init__(calibration=calibration, geometry=geometry, **settings)
        c = self.config
        self._windows = window_samples(c.windows_s, c.wheel_rate_hz)
        self.wheel_rate_hz = c.wheel_rate_hz
        self.hf_low_hz = c.hf_low_hz
        cal = FrequencyCalibration.from_table(self.calibration)
        self.cal = cal
        self.means: dict[str, float] = {}
        self.sigmas: dict[str, float] = {}
        self.scales: dict[str, float] = {}
        for w in WHEELS:
            for n in self._windows:
                k = _key(w, n)
                self.means[k] = cal.value(f"{k}_mean_ln_a2", DEFAULT_MEAN_LN_A2)
                self.sigmas[k] = cal.value(f"{k}_sigma_ln", DEFAULT_SIGMA_LN)
                self.scales[k] = effective_sigma(
                    c.evaluation,
                    self.sigmas[k],
                    cal.value(f"{k}_sigma_long_run_ln", DEFAULT_LONG_RUN_FACTOR * n),
                    cal.value(f"{k}_peak_drop_ln", DEFAULT_PEAK_DROP_LN),
                    c.tail_margin,
                    c.alpha,
                    c.false_alarms_per_hour,
                    c.wheel_rate_hz,
                )
        self._motion = MotionState(
            SegmentRules(
                settle_s=c.settle_s,
                wheel_radius_m=self.geometry.wheel_radius_m,
                track_width_m=self.geometry.track_width_m,
            )
        )
        self._depth = max(self._windows) - 1
        self.reset()

    @property
    def residual_names(self) -> tuple[str, ...]:
        return tuple(f"{_key(w, n)}_ln" for w in WHEELS for n in self._windows)

    @property
    def statistic_names(self) -> tuple[str, ...]:
        return tuple(_key(w, n) for w in WHEELS for n in self._windows)

    def derived(self) -> dict[str, SettingValue]:
        s: dict[str, SettingValue] = {}
        for k in self.means:
            s[f"{k}_mean_ln_a2"] = self.means[k]
            s[f"{k}_sigma_ln"] = self.sigmas[k]
            s[f"{k}_scale_ln"] = self.scales[k]
        return s

    def reset(self) -> None:
        self._motion.reset()
        self._hist = np.full((self._depth, 2), np.nan)
        self._run = 0
        zero = dict.fromkeys(self.means, 0.0)
        c = self.config
        self._tests: dict[str, Evaluator] = channel_evaluators(
            c.evaluation,
            zero,
            self.scales,
            c.alpha,
            c.false_alarms_per_hour,
            c.wheel_rate_hz,
            c.threshold_scale,
        )
        self._alarm = False

    @property
    def alarm(self) -> bool:
        return self._alarm

    def log_energies(self, batch: Batch) -> tuple[I64Array, dict[str, F64Array]]:
        """Per wheel sample: t_ns and ``ln E_hf`` per ``<wheel>_w<N>`` (NaN if undefined)."""
        wheels = batch[Group.WHEELS]
        t_w = wheels.t_ns
        m = t_w.shape[0]
        cur = wheels.cols("current_left_a", "current_right_a")
        driving = self._motion.update(batch, t_w).drive_active & np.all(np.isfinite(cur), axis=1)
        run = run_lengths(driving, self._run) if m else np.empty(0, dtype=np.int64)
        need = round(self.config.settle_s * self.wheel_rate_hz)
        allc = np.concatenate((self._hist, cur))
        out: dict[str, F64Array] = {}
        for j, w in enumerate(WHEELS):
            for n in self._windows:
                e = hf_log_energy(
                    allc[self._depth - n + 1 :, j], n, self.wheel_rate_hz, self.hf_low_hz
                )
                out[_key(w, n)] = np.where(run >= n + need, e, np.nan) if m else np.empty(0)
        if m:
            self._run = int(run[-1])
            self._hist = allc[-self._depth :].copy() if self._depth else self._hist
        return t_w, out

    def update(self, batch: Batch) -> DetectorOutput:
        t_w, energies = self.log_energies(batch)
        m = t_w.shape[0]
        if m == 0:
            return DetectorOutput.empty()
        residuals: dict[str, F64Array] = {}
        stats: dict[str, F64Array] = {}
        thr: dict[str, F64Array] = {}
        flat = {w: np.zeros(m, dtype=bool) for w in WHEELS}
        for w in WHEELS:
            for n in self._windows:
                k = _key(w, n)
                r = energies[k] - self.means[k]
                residuals[f"{k}_ln"] = r
                ev = self._tests[k].update(np.minimum(r, 0.0))
                stats[k], thr[k] = ev.statistic, ev.threshold
                flat[w] |= ev.alarm
        both = flat["left"] & flat["right"]
        one = flat["left"] ^ flat["right"]
        codes = np.where(
            both, fault_code(Fault.LIFT_WHOLE), np.where(one, fault_code(Fault.LIFT_SIDE), 0)
        ).astype(np.int8)
        self._alarm = bool(codes[-1] > 0)
        return DetectorOutput(
            t_ns=t_w.copy(), residuals=residuals, statistics=stats, thresholds=thr, fault_code=codes
        )

    @classmethod
    def fit(
        cls,
        data: CalibrationData,
        *,
        windows_s: str = DEFAULT_WINDOWS_S,
        hf_low_hz: float = 0.5,
    ) -> dict[str, Any]:
        """Fault-free mean and spread of ``ln E_hf`` per wheel and window while driving, at
        the logs' wheel rate (the keys' ``w<N>`` are the windows in samples at that rate)."""
        vals: dict[str, list[F64Array]] = {}
        runs: dict[str, list[F64Array]] = {}
        for log in data.logs:
            det = cls(windows_s=windows_s, hf_low_hz=hf_low_hz, **data.rate_settings(cls))
            _, e = det.log_energies(whole_log_batch(log))
            for k, v in e.items():
                ok = np.isfinite(v)
                vals.setdefault(k, []).append(v[ok])
                edges = np.flatnonzero(np.diff(ok.astype(np.int8))) + 1
                runs.setdefault(k, []).extend(
                    r for r in np.split(v, edges) if r.size and np.isfinite(r[0])
                )
        out: dict[str, Any] = {
            "windows_s": windows_s,
            "hf_low_hz": hf_low_hz,
            "hf_low_hz_unit": "Hz",
        }
        n_min = None
        for k, parts in vals.items():
            v = np.concatenate(parts) if parts else np.empty(0)
            n_min = v.size if n_min is None else min(n_min, v.size)
            if v.size < 20:
                raise CalibrationError(
                    f"{cls.name}: no usable driving segment for {k} (need a driving command "
                    f"held for more than {1.0 + max(parse_windows_s(windows_s)):.1f} s with "
                    "both motor currents)"
                )
            out[f"{k}_mean_ln_a2"] = float(v.mean())
            out[f"{k}_mean_ln_a2_unit"] = "ln(A^2)"
            out[f"{k}_mean_ln_a2_stderr"] = float(v.std() / np.sqrt(v.size))
            out[f"{k}_sigma_ln"] = float(max(v.std(), 1e-3))
            out[f"{k}_sigma_ln_unit"] = "1"
            n_win = int(k.rsplit("_w", 1)[1])
            out[f"{k}_sigma_long_run_ln"] = float(long_run_sigma(runs[k], 2 * n_win))
            out[f"{k}_sigma_long_run_ln_unit"] = "1"
            out[f"{k}_peak_drop_ln"] = float(v.mean() - v.min())
            out[f"{k}_peak_drop_ln_unit"] = "1"
        if n_min is None:
            raise CalibrationError(f"{cls.name}: no log with motor currents and commands")
        out["n_samples"] = int(n_min)
        out["residual_sigma"] = max(out[f"{k}_sigma_ln"] for k in vals)
        return out
