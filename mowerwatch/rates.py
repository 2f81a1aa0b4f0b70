"""Sample rates: which rate each detector works at, and where it came from.

A detector's ``imu_rate_hz`` / ``wheel_rate_hz`` settings turn its false-alarm budget
(``false_alarms_per_hour``) into a per-sample one and its windows in seconds into samples.
The rate in force is, first that applies:

1. ``config``: the setting in the detector's ``mower.toml`` table (or an override);
2. ``log``: the rate the log has, measured by the source (:func:`rate_from_times`);
3. ``calibration``: for a source that cannot measure it (a live ``watch``), the rate the
   detector's calibration was fitted at (``fit_imu_rate_hz`` / ``fit_wheel_rate_hz``);
4. ``default``: the simulated reference mower's (180 Hz IMU, 18 Hz wheels).

:func:`rate_from_times` is deterministic and does not depend on where a log starts or ends:
the median, over the first :data:`RATE_PROBE_MESSAGES` messages of the group's topics, of the
time spanned by :data:`RATE_SPAN_STEPS` consecutive steps (a median ignores gaps and bursts),
snapped to a whole number of Hz within 0.5 %, else rounded to three significant digits
(:func:`quantize_rate`), so a clip of a steady stream measures the same rate as the whole
log.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from mowerwatch.signals import Group

RATE_SETTINGS: dict[str, Group] = {"imu_rate_hz": Group.IMU, "wheel_rate_hz": Group.WHEELS}
"""Detector settings that hold a sample rate, and the signal group whose rate they are."""

DEFAULT_RATES_HZ: dict[Group, float] = {Group.IMU: 180.0, Group.WHEELS: 18.0}
"""The simulated reference mower's rates (the settings' defaults), Hz."""

FIT_RATE_KEYS: dict[str, str] = {
    "imu_rate_hz": "fit_imu_rate_hz",
    "wheel_rate_hz": "fit_wheel_rate_hz",
}
"""Calibration-table key that records the rate a detector was fitted at, per rate setting."""

RATE_PROBE_MESSAGES = 600
"""Messages of a group read (log times only, no decoding) to measure its rate."""

RATE_SPAN_STEPS = 20
"""Steps spanned by each period estimate (the median is taken over these spans)."""

RATE_MISMATCH = 0.1
"""Relative difference between the rate in force and a calibration's fitted rate beyond which
replay warns (or, for a model whose orders are in samples, refuses)."""


@dataclass(frozen=True)
class SampleRate:
    """A sample rate in Hz and where it came from: ``config``, ``log``, ``calibration`` or
    ``default`` (see the module docstring), with ``detail`` saying how (e.g. the method)."""

    hz: float
    source: str
    detail: str = ""

    def describe(self) -> str:
        """``"30 Hz (log: ...)"``."""
        how = f"{self.source}: {self.detail}" if self.detail else self.source
        return f"{self.hz:g} Hz ({how})"

    def to_dict(self) -> dict[str, float | str]:
        """JSON-ready: ``hz``, ``source``, ``detail``."""
        return {"hz": self.hz, "source": self.source, "detail": self.detail}


RATE_SNAP = 0.005
"""A measured rate within this fraction of a whole number of Hz is that number."""


def quantize_rate(hz: float) -> float:
    """``hz`` as a whole number of Hz when within :data:`RATE_SNAP` of one (receive-time
    jitter: 9.99 -> 10.0, 179.6 -> 180.0), else rounded to three significant digits (33.33 ->
    33.3, 12.5 stays).

    >>> quantize_rate(29.97), quantize_rate(179.6), quantize_rate(9.99), quantize_rate(33.33)
    (30.0, 180.0, 10.0, 33.3)
    >>> quantize_rate(12.5), quantize_rate(0.4567)
    (12.5, 0.457)
    """
    if not (hz > 0 and math.isfinite(hz)):
        raise ValueError(f"a rate must be a finite number > 0, got {hz!r}")
    whole = round(hz)
    if whole >= 1 and abs(hz - whole) <= RATE_SNAP * whole:
        return float(whole)
    digits = 2 - math.floor(math.log10(hz))
    return float(round(hz, digits))


def rate_from_times(times_ns: Sequence[int], span_steps: int = RATE_SPAN_STEPS) -> float | None:
    """Sample rate (Hz, :func:`quantize_rate`-d) of a stream from its first sample times:
    ``span / median(t[i + span] - t[i])``, with ``span`` = ``span_steps`` or fewer for a short
    stream; None with fewer than 3 increasing times.

    >>> rate_from_times([k * 33_333_333 for k in range(100)])
    30.0
    >>> t = [k * 20_000_000 for k in range(100)]
    >>> rate_from_times(t[:40] + [x + 5_000_000_000 for x in t[40:]])  # a 5 s gap
    50.0
    """
    t = sorted(int(x) for x in times_ns)
    if len(t) < 3 or t[-1] <= t[0]:
        return None
    span = max(1, min(span_steps, (len(t) - 1) // 2))
    spans = sorted(b - a for a, b in zip(t, t[span:], strict=False) if b > a)
    if not spans:
        return None
    mid = spans[len(spans) // 2]
    return quantize_rate(span * 1e9 / mid)


def rate_mismatch(in_force_hz: float, fitted_hz: float) -> bool:
    """Whether two rates differ by more than :data:`RATE_MISMATCH` (relative)."""
    return abs(in_force_hz - fitted_hz) > RATE_MISMATCH * fitted_hz
