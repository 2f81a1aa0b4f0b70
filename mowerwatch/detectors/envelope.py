"""What a calibration covered, and how much of a replay went beyond it.

A detector calibrated on fault-free logs knows its residuals only for the motion those logs
held. Calibrated on 200 s of cruising at 0.8 m/s (the public Husky bag's first part), the
Kalman filter's thresholds say nothing about a slowdown or a stop, and its alarms there
(all 11 held-out ones on that bag) are extrapolation, not evidence. :class:`Envelope` is
the motion a calibration saw, from the wheels: seconds in each motion mode, the driving
speeds (1st to 99th percentile of ``|v|``, m/s) and turn rates (99th percentile of ``|w|``,
rad/s); :class:`EnvelopeTally` counts, during a replay, the time outside it (with a margin
of :data:`MARGIN` and :data:`SPEED_SLACK_M_S` / :data:`YAW_SLACK_RAD_S`) and the alarms that
began there, and words that as one warning line for report.json and the console.

The wheel yaw rate is used on both sides (not the gyro): the envelope is a statement about
what was commanded and driven, and both sides see the same skid-steer scaling.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from mowerwatch.signals import BoolArray, F64Array, I64Array

MARGIN = 1.25
"""A speed or turn rate counts as covered up to this factor beyond the calibrated range."""
SPEED_SLACK_M_S = 0.05
"""... and this much more speed (m/s) on either side (wheel noise at a constant command)."""
YAW_SLACK_RAD_S = 0.05
"""... and this much more turn rate (rad/s)."""
MIN_MODE_SAMPLES = 10
"""A motion mode with fewer calibration samples is not covered (its statistics are defaults),
as ``odometry_kf``'s fit decides."""
ONSET_LOOKBACK_S = 0.5
"""An alarm began outside when the motion this long before its onset was outside: a lift or
a slip itself spins the wheels beyond what was calibrated, so the onset's own samples would
blame the fault on the calibration."""
WARN_SHARE = 0.01
"""Warn when at least this share of the evaluated time is outside, or an alarm began there."""

KEYS = ("speed_min_m_s", "speed_max_m_s", "yaw_rate_max_rad_s")
"""The envelope's range keys in a calibration table (each prefixed ``envelope_``)."""


@dataclass(frozen=True)
class Envelope:
    """The motion of a calibration: ``modes_s`` seconds per motion mode (in the detector's
    order), and while driving the speed range ``speed_min_m_s`` .. ``speed_max_m_s`` and
    the largest turn rate ``yaw_rate_max_rad_s`` (percentiles, see the module docstring)."""

    mode_names: tuple[str, ...]
    modes_s: tuple[float, ...]
    speed_min_m_s: float
    speed_max_m_s: float
    yaw_rate_max_rad_s: float

    @staticmethod
    def fit(
        speed_m_s: F64Array,
        yaw_rate_rad_s: F64Array,
        mode: I64Array,
        mode_names: Sequence[str],
        driving: int,
        rate_hz: float,
    ) -> Envelope:
        """From the calibration's wheel samples: speed (m/s), turn rate (rad/s) and motion
        mode index per sample; ``driving`` is the index of the driving mode, ``rate_hz``
        the wheel rate (samples per second)."""
        counts = [int(np.sum(mode == i)) for i in range(len(mode_names))]
        sel = (mode == driving) & np.isfinite(speed_m_s) & np.isfinite(yaw_rate_rad_s)
        if int(sel.sum()) >= MIN_MODE_SAMPLES:
            v = np.abs(speed_m_s[sel])
            lo, hi = (float(x) for x in np.quantile(v, [0.01, 0.99]))
            w_hi = float(np.quantile(np.abs(yaw_rate_rad_s[sel]), 0.99))
        else:
            lo, hi, w_hi = math.nan, math.nan, math.nan
        return Envelope(tuple(mode_names), tuple(c / rate_hz for c in counts), lo, hi, w_hi)

    def to_table(self) -> dict[str, float | str]:
        """The calibration-table keys (``envelope_*``, with units)."""
        out: dict[str, float | str] = {}
        for name, secs in zip(self.mode_names, self.modes_s, strict=True):
            out[f"envelope_{name}_s"] = secs
            out[f"envelope_{name}_s_unit"] = "s"
        for key in KEYS:
            out[f"envelope_{key}"] = getattr(self, key)
            out[f"envelope_{key}_unit"] = "rad/s" if key.startswith("yaw") else "m/s"
        return out

    @staticmethod
    def from_table(table: Mapping[str, float], mode_names: Sequence[str]) -> Envelope | None:
        """From a calibration's keyed values; None when it holds no envelope (a calibration
        written before there was one, or none at all)."""
        keys = [f"envelope_{n}_s" for n in mode_names] + [f"envelope_{k}" for k in KEYS]
        if not all(k in table for k in keys):
            return None
        modes = tuple(float(table[f"envelope_{n}_s"]) for n in mode_names)
        lo, hi, w_hi = (float(table[f"envelope_{k}"]) for k in KEYS)
        return Envelope(tuple(mode_names), modes, lo, hi, w_hi)

    def covered(self, mode: int, rate_hz: float) -> bool:
        """Whether the calibration held enough samples of ``mode`` (index)."""
        return self.modes_s[mode] * rate_hz >= MIN_MODE_SAMPLES

    def reasons(
        self,
        speed_m_s: F64Array,
        yaw_rate_rad_s: F64Array,
        mode: I64Array,
        driving: int,
        rate_hz: float,
    ) -> I64Array:
        """Per sample: 0 inside the envelope; 1 a motion mode the calibration did not hold;
        2 slower, 3 faster, 4 turning faster than the driving it saw (see
        :data:`REASON_TEXT`)."""
        out = np.zeros(mode.shape[0], dtype=np.int64)
        for i in range(len(self.mode_names)):
            if not self.covered(i, rate_hz):
                out[mode == i] = 1
        drive = (mode == driving) & (out == 0)
        if math.isfinite(self.speed_min_m_s):
            v = np.abs(speed_m_s)
            w = np.abs(yaw_rate_rad_s)
            with np.errstate(invalid="ignore"):
                turn = w > self.yaw_rate_max_rad_s * MARGIN + YAW_SLACK_RAD_S
                slow = v < self.speed_min_m_s / MARGIN - SPEED_SLACK_M_S
                fast = v > self.speed_max_m_s * MARGIN + SPEED_SLACK_M_S
            out[drive & turn] = 4
            out[drive & ~turn & fast] = 3
            out[drive & ~turn & slow] = 2
        return out

    def missing_modes(self, rate_hz: float) -> list[str]:
        """The motion modes the calibration did not hold (their statistics are defaults)."""
        return [n for i, n in enumerate(self.mode_names) if not self.covered(i, rate_hz)]

    def describe(self, rate_hz: float) -> str:
        """What the calibration covered, in words (m/s, rad/s, s; ``rate_hz``: the wheel
        rate, which decides whether a mode's seconds are enough)."""
        modes = ", ".join(
            f"{n} {s:.0f} s"
            if self.covered(i, rate_hz)
            else (f"{n}: none" if s == 0 else f"{n}: {s:.1f} s, too little")
            for i, (n, s) in enumerate(zip(self.mode_names, self.modes_s, strict=True))
        )
        if not math.isfinite(self.speed_min_m_s):
            return modes
        return (
            f"{modes}; driving at {self.speed_min_m_s:.2f}-{self.speed_max_m_s:.2f} m/s, "
            f"turning up to {self.yaw_rate_max_rad_s:.2f} rad/s"
        )


REASON_TEXT = {1: "a motion mode not calibrated", 2: "slower", 3: "faster", 4: "turning faster"}
"""What each nonzero code of :meth:`Envelope.reasons` means."""


class EnvelopeTally:
    """Running count of a replay's samples outside an :class:`Envelope`, per reason, and of
    the alarms that began outside (call :meth:`update` per batch, :meth:`warnings` at the
    end)."""

    def __init__(self, envelope: Envelope, rate_hz: float) -> None:
        self.envelope = envelope
        self.rate_hz = rate_hz
        self._lag = max(1, round(ONSET_LOOKBACK_S * rate_hz))
        self.reset()

    def reset(self) -> None:
        """Forget what was counted."""
        self.samples = 0
        self.by_reason: dict[int, int] = {}
        self.onsets = 0
        self.onsets_outside = 0
        self._recent = np.zeros(self._lag, dtype=np.int64)  # the last reasons, oldest first

    def update(self, reasons: I64Array, evaluated: BoolArray, onsets: BoolArray) -> None:
        """``reasons`` from :meth:`Envelope.reasons`; ``evaluated``: the samples whose time
        counts (the detector judged them and was not alarming); ``onsets``: its alarm onsets
        (judged by the counted samples' reasons :data:`ONSET_LOOKBACK_S` earlier)."""
        self.samples += int(evaluated.sum())
        for code in np.unique(reasons[evaluated & (reasons > 0)]).tolist():
            n = int(np.sum(evaluated & (reasons == code)))
            self.by_reason[code] = self.by_reason.get(code, 0) + n
        self.onsets += int(onsets.sum())
        both = np.concatenate((self._recent, np.where(evaluated, reasons, 0)))
        before = both[: reasons.shape[0]]
        self._recent = both[reasons.shape[0] :]
        self.onsets_outside += int(np.sum(onsets & (before > 0)))

    def warnings(self, detector: str) -> list[str]:
        """One line when at least :data:`WARN_SHARE` of the judged time, or any alarm onset,
        was outside the envelope; else none."""
        outside = sum(self.by_reason.values())
        if self.samples == 0 or (outside < WARN_SHARE * self.samples and not self.onsets_outside):
            return []
        parts = ", ".join(
            f"{REASON_TEXT[c]} {n / self.rate_hz:.1f} s" for c, n in sorted(self.by_reason.items())
        )
        return [
            f"{detector}: {100.0 * outside / self.samples:.1f} % of the time "
            f"({outside / self.rate_hz:.1f} s: {parts}) was outside what its calibration "
            f"covered ({self.envelope.describe(self.rate_hz)}), where its thresholds are "
            "extrapolated"
            + (
                f"; {self.onsets_outside} of its {self.onsets} alarms began there"
                if self.onsets
                else ""
            )
            + ": calibrate on logs that hold such driving"
        ]
