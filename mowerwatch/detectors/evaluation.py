"""Residual evaluation as interchangeable parts: a Gaussian test and a two-sided CUSUM.

A detector produces a residual ``r`` (in its own unit) and hands it to an
:class:`Evaluator` built from the residual's calibrated ``mean`` and ``sigma``. The evaluator
returns, per residual sample, a dimensionless test statistic, the threshold it is compared
with, the alarm level (statistic > threshold) and the side of the deviation (+1 residual
above its mean, -1 below, 0 no alarm).

Every evaluator is stateful and chunk-independent: feeding a residual whole or cut into
pieces gives bit-identical output, because the state carried across calls is exactly what
the uncut arithmetic would have had (running cumulative sums and minima, never re-based).
NaN residual samples (residual not defined, e.g. not driving straight) give a NaN statistic
and no alarm, and leave the state unchanged (the CUSUM holds; call :meth:`Evaluator.reset`
to start a new segment fresh).

Gaussian test (Norin 2017, eq. 4.1-4.4): ``z = (r - mean) / sigma``, alarm when
``|z| > T`` with ``T = Phi^-1(1 - alpha/2)`` (two-sided; 1.96 at alpha = 5 %), computed
as ``-Phi^-1(alpha/2)`` so that it stays finite for tiny alpha.

Two-sided CUSUM (Page's test on ``z``; Gustafsson 2000, Basseville & Nikiforov 1993)::

    g+_n = min(U, max(0, g+_{n-1} + z_n - k))
    g-_n = min(U, max(0, g-_{n-1} - z_n - k))
    statistic = max(g+, g-),  alarm when statistic > h

with drift ``k`` and threshold ``h`` in units of sigma. The ceiling ``U`` (default h + 2)
bounds how long the alarm lingers after a fault ends (at most ``(U - h) / k`` samples).
:meth:`Cusum.for_false_alarm_rate` chooses ``h`` for a target false-alarm rate from
Siegmund's approximation of the in-control average run length of a one-sided CUSUM on
i.i.d. N(0, 1) samples::

    ARL0(h, k) = (exp(2 k b) - 2 k b - 1) / (2 k^2),   b = h + 1.166

(k = 0.5, h = 8 gives ~19,100 samples). The two sides together alarm twice as often, so
the two-sided ARL is ARL0 / 2. Real residuals are autocorrelated, which shortens the true
run length: calibrate on fault-free logs and check the measured rate.

Threshold scale: every evaluator (and :func:`make_evaluator`) takes ``threshold_scale``
(default 1.0, must be > 0), a factor on the threshold after it has been derived from
``alpha`` or the false-alarm rate (``T * s``, ``h * s``). It is the one knob
``mowerwatch evaluate --far-per-hour`` tunes (:mod:`mowerwatch.tuning`); 1.0 leaves the
output bit-identical to an evaluator built without it.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from scipy.optimize import brentq
from scipy.special import ndtri

from mowerwatch.detectors.common import EVALUATIONS, SettingValue
from mowerwatch.signals import BoolArray, F64Array, I8Array, I64Array

SIEGMUND_OFFSET = 1.166
"""Siegmund's correction to the CUSUM threshold for Gaussian samples (2 * 0.583)."""

_BLOCK = 4096
"""Samples per vectorised block of the CUSUM (bounds the work redone after a clamp)."""


@dataclass(frozen=True)
class Evaluated:
    """Output of an evaluator for n residual samples.

    ``statistic``: (n,) dimensionless test statistic, NaN where the residual was NaN.
    ``threshold``: (n,) threshold in the statistic's unit (constant for these evaluators).
    ``alarm``: (n,) statistic > threshold (False where the residual was NaN).
    ``side``: (n,) int8, +1 / -1 = alarm with residual above / below its mean, 0 = no alarm.
    """

    statistic: F64Array
    threshold: F64Array
    alarm: BoolArray
    side: I8Array

    def __len__(self) -> int:
        return int(self.statistic.shape[0])

    @staticmethod
    def concat(parts: list[Evaluated]) -> Evaluated:
        """Join consecutive outputs."""
        if not parts:
            return Evaluated(
                np.empty(0), np.empty(0), np.empty(0, dtype=np.bool_), np.empty(0, dtype=np.int8)
            )
        return Evaluated(
            np.concatenate([p.statistic for p in parts]),
            np.concatenate([p.threshold for p in parts]),
            np.concatenate([p.alarm for p in parts]),
            np.concatenate([p.side for p in parts]).astype(np.int8),
        )


@runtime_checkable
class Evaluator(Protocol):
    """What a detector needs from a residual evaluation."""

    kind: str
    mean: float
    sigma: float

    @property
    def threshold(self) -> float:
        """Threshold on the statistic (dimensionless)."""
        ...

    def update(self, residual: F64Array) -> Evaluated:
        """Evaluate the next residual samples (in the residual's unit), in time order."""
        ...

    def reset(self) -> None:
        """Forget the state (start of a new segment)."""
        ...

    def settings(self) -> dict[str, SettingValue]:
        """Parameters in force, for recording properties."""
        ...


def _check_sigma(sigma: float) -> float:
    if not (math.isfinite(sigma) and sigma > 0):
        raise ValueError(f"sigma={sigma!r} must be a finite number > 0")
    return float(sigma)


def check_threshold_scale(threshold_scale: float) -> float:
    """``threshold_scale`` as a float, or ValueError unless it is a finite number > 0."""
    if isinstance(threshold_scale, bool) or not isinstance(threshold_scale, (int, float)):
        raise ValueError(f"threshold_scale={threshold_scale!r} must be a number")
    if not (math.isfinite(threshold_scale) and threshold_scale > 0):
        raise ValueError(f"threshold_scale={threshold_scale!r} must be a finite number > 0")
    return float(threshold_scale)


def alpha_for_false_alarm_rate(sample_rate_hz: float, false_alarms_per_hour: float) -> float:
    """Per-sample false-alarm probability giving ``false_alarms_per_hour`` at i.i.d. samples."""
    if sample_rate_hz <= 0 or false_alarms_per_hour <= 0:
        raise ValueError("sample_rate_hz and false_alarms_per_hour must be > 0")
    return min(1.0, false_alarms_per_hour / (3600.0 * sample_rate_hz))


class GaussianTest:
    """Thesis test (eq. 4.1-4.4): alarm when ``|r - mean| / sigma`` exceeds ``T(alpha)``.

    ``mean``/``sigma`` in the residual's unit (from fault-free data), ``alpha`` the two-sided
    per-sample false-alarm probability, ``threshold_scale`` a factor on ``T(alpha)``.

    >>> test = GaussianTest(mean=0.0, sigma=0.5, alpha=0.05)
    >>> round(test.threshold, 2)
    1.96
    >>> test.update(np.array([0.1, -1.5, np.nan])).side.tolist()
    [0, -1, 0]
    """

    kind = "gaussian"

    def __init__(
        self,
        mean: float = 0.0,
        sigma: float = 1.0,
        alpha: float = 0.05,
        threshold_scale: float = 1.0,
    ) -> None:
        if not 0.0 < alpha < 1.0:
            raise ValueError(f"alpha={alpha!r} must be in (0, 1)")
        self.mean = float(mean)
        self.sigma = _check_sigma(sigma)
        self.alpha = float(alpha)
        self.threshold_scale = check_threshold_scale(threshold_scale)
        # -Phi^-1(alpha/2) == Phi^-1(1 - alpha/2) without the cancellation in 1 - alpha/2
        self._threshold = float(-ndtri(alpha / 2.0)) * self.threshold_scale

    @classmethod
    def for_false_alarm_rate(
        cls,
        sigma: float,
        sample_rate_hz: float,
        false_alarms_per_hour: float,
        mean: float = 0.0,
        threshold_scale: float = 1.0,
    ) -> GaussianTest:
        """A test whose per-sample alpha gives the target rate at i.i.d. samples (before
        ``threshold_scale``)."""
        alpha = alpha_for_false_alarm_rate(sample_rate_hz, false_alarms_per_hour)
        return cls(mean, sigma, alpha, threshold_scale)

    @property
    def threshold(self) -> float:
        return self._threshold

    def update(self, residual: F64Array) -> Evaluated:
        z = (np.asarray(residual, dtype=np.float64) - self.mean) / self.sigma
        stat = np.abs(z)
        with np.errstate(invalid="ignore"):
            alarm = stat > self._threshold
        side = np.where(alarm, np.sign(z), 0.0).astype(np.int8)
        return Evaluated(stat, np.full(z.shape, self._threshold), alarm, side)

    def reset(self) -> None:
        """Stateless test: nothing to forget."""

    def settings(self) -> dict[str, SettingValue]:
        return {
            "evaluation": self.kind,
            "mean": self.mean,
            "sigma": self.sigma,
            "alpha": self.alpha,
            "threshold_scale": self.threshold_scale,
            "threshold_sigma": self._threshold,
        }


def siegmund_arl(threshold_sigma: float, drift_sigma: float) -> float:
    """In-control average run length (samples) of a one-sided CUSUM on N(0, 1) samples."""
    k = drift_sigma
    b = threshold_sigma + SIEGMUND_OFFSET
    if k <= 0:
        raise ValueError("drift_sigma must be > 0")
    return (math.exp(2.0 * k * b) - 2.0 * k * b - 1.0) / (2.0 * k * k)


def cusum_threshold_for_arl(two_sided_arl_samples: float, drift_sigma: float = 0.5) -> float:
    """Threshold h (sigma units) whose two-sided in-control ARL is the given sample count."""
    target = 2.0 * two_sided_arl_samples  # each side alarms half as often as the pair
    if target <= siegmund_arl(0.0, drift_sigma):
        return 0.0
    k = drift_sigma
    # exp(2kb) dominates: 2kb ~ log(2 k^2 target); bracket the root a little above that.
    h_hi = (math.log(2.0 * k * k * target + 1.0) + 5.0) / (2.0 * k)
    return float(brentq(lambda h: math.log(siegmund_arl(h, k)) - math.log(target), 0.0, h_hi))


class _ClampedLindley:
    """One side of the CUSUM: ``g_n = min(U, max(0, g_{n-1} + x_n))``, vectorised.

    Between clamps to the ceiling the recursion is the Lindley recursion, solved as
    ``g_n = C_n - min(0, min_{j<=n} C_j)`` with ``C`` the running sum of ``x`` since the
    segment start. While pinned near the ceiling the same holds for ``U - g`` with ``-x``.
    The state (mode, running sum, running minimum) is carried, never re-based, so any cut
    of the input repeats the uncut arithmetic exactly.
    """

    def __init__(self, ceiling: float) -> None:
        self.ceiling = ceiling
        self.reset()

    def reset(self) -> None:
        self._upper = False  # False: measuring g from 0; True: measuring U - g from 0
        self._sum = 0.0
        self._min = 0.0

    @property
    def value(self) -> float:
        """Current g."""
        h = self._sum - self._min
        return self.ceiling - h if self._upper else h

    def run(self, x: F64Array) -> F64Array:
        n = x.shape[0]
        out = np.empty(n)
        i = 0
        while i < n:
            j = min(n, i + _BLOCK)
            step = -x[i:j] if self._upper else x[i:j]
            csum = np.cumsum(np.concatenate(([self._sum], step)))[1:]
            cmin = np.minimum.accumulate(np.concatenate(([self._min], csum)))[1:]
            dist = csum - cmin
            over = dist > self.ceiling
            if not over.any():
                out[i:j] = self.ceiling - dist if self._upper else dist
                self._sum = float(csum[-1])
                self._min = float(cmin[-1])
                i = j
                continue
            k = int(np.argmax(over))
            out[i : i + k] = self.ceiling - dist[:k] if self._upper else dist[:k]
            out[i + k] = 0.0 if self._upper else self.ceiling
            self._upper = not self._upper
            self._sum = 0.0
            self._min = 0.0
            i += k + 1
        return out


class Cusum:
    """Two-sided CUSUM on ``z = (r - mean) / sigma`` with drift and threshold in sigma units.

    ``drift_sigma`` (k) is half the smallest shift worth detecting quickly; ``threshold_sigma``
    (h) sets the false-alarm rate (see :meth:`for_false_alarm_rate`); ``ceiling_sigma`` (U,
    default h + 2) caps the statistic so an alarm clears within ``(U - h) / k`` samples after
    the residual returns to normal. Alarm is a level: statistic > h.

    ``threshold_scale`` (s, default 1) multiplies h; the ceiling keeps its margin above the
    threshold (default ``s h + 2``; an explicit ``ceiling_sigma`` U becomes ``U + (s - 1) h``),
    so an alarm still clears within ``(U - h) / k`` samples.

    >>> cusum = Cusum(sigma=1.0, drift_sigma=0.5, threshold_sigma=4.0)
    >>> out = cusum.update(np.array([0.0, 2.0, 2.0, 2.0, 0.0]))
    >>> out.statistic.tolist(), out.alarm.tolist()
    ([0.0, 1.5, 3.0, 4.5, 4.0], [False, False, False, True, False])
    """

    kind = "cusum"

    def __init__(
        self,
        sigma: float = 1.0,
        mean: float = 0.0,
        drift_sigma: float = 0.5,
        threshold_sigma: float = 8.0,
        ceiling_sigma: float | None = None,
        threshold_scale: float = 1.0,
    ) -> None:
        if not drift_sigma > 0:
            raise ValueError(f"drift_sigma={drift_sigma!r} must be > 0")
        if not threshold_sigma >= 0:
            raise ValueError(f"threshold_sigma={threshold_sigma!r} must be >= 0")
        self.sigma = _check_sigma(sigma)
        self.mean = float(mean)
        self.drift_sigma = float(drift_sigma)
        self.threshold_scale = check_threshold_scale(threshold_scale)
        base_sigma = float(threshold_sigma)
        self.threshold_sigma = base_sigma * self.threshold_scale
        ceiling = (
            self.threshold_sigma + 2.0
            if ceiling_sigma is None
            else ceiling_sigma + (self.threshold_sigma - base_sigma)
        )
        if not ceiling > threshold_sigma:
            raise ValueError("ceiling_sigma must be above threshold_sigma")
        self.ceiling_sigma = float(ceiling)
        self._up = _ClampedLindley(self.ceiling_sigma)
        self._down = _ClampedLindley(self.ceiling_sigma)

    @classmethod
    def for_false_alarm_rate(
        cls,
        sigma: float,
        sample_rate_hz: float,
        false_alarms_per_hour: float,
        *,
        mean: float = 0.0,
        drift_sigma: float = 0.5,
        threshold_scale: float = 1.0,
    ) -> Cusum:
        """A CUSUM whose Siegmund two-sided ARL equals one false alarm per
        ``1 / false_alarms_per_hour`` hours at ``sample_rate_hz`` (i.i.d. residual), before
        ``threshold_scale``."""
        if sample_rate_hz <= 0 or false_alarms_per_hour <= 0:
            raise ValueError("sample_rate_hz and false_alarms_per_hour must be > 0")
        arl = sample_rate_hz * 3600.0 / false_alarms_per_hour
        h = cusum_threshold_for_arl(arl, drift_sigma)
        return cls(
            sigma=sigma,
            mean=mean,
            drift_sigma=drift_sigma,
            threshold_sigma=h,
            threshold_scale=threshold_scale,
        )

    @property
    def threshold(self) -> float:
        return self.threshold_sigma

    def update(self, residual: F64Array) -> Evaluated:
        z = (np.asarray(residual, dtype=np.float64) - self.mean) / self.sigma
        valid = np.isfinite(z)
        zf = np.where(valid, z, 0.0)
        # NaN samples add exactly 0 to the running sums: the statistic holds across them.
        x_up = np.where(valid, zf - self.drift_sigma, 0.0)
        x_down = np.where(valid, -zf - self.drift_sigma, 0.0)
        g_up = self._up.run(x_up)
        g_down = self._down.run(x_down)
        stat = np.where(valid, np.maximum(g_up, g_down), np.nan)
        h = self.threshold_sigma
        alarm = valid & (np.maximum(g_up, g_down) > h)
        side = np.where(alarm, np.where(g_up >= g_down, 1, -1), 0).astype(np.int8)
        return Evaluated(stat, np.full(z.shape, h), alarm, side)

    def reset(self) -> None:
        self._up.reset()
        self._down.reset()

    def settings(self) -> dict[str, SettingValue]:
        return {
            "evaluation": self.kind,
            "mean": self.mean,
            "sigma": self.sigma,
            "drift_sigma": self.drift_sigma,
            "threshold_scale": self.threshold_scale,
            "threshold_sigma": self.threshold_sigma,
            "ceiling_sigma": self.ceiling_sigma,
        }


def make_evaluator(
    kind: str,
    *,
    sigma: float,
    sample_rate_hz: float,
    mean: float = 0.0,
    alpha: float | None = None,
    false_alarms_per_hour: float = 0.1,
    drift_sigma: float = 0.5,
    threshold_scale: float = 1.0,
) -> Evaluator:
    """Build the evaluation a detector's ``evaluation=`` setting names.

    ``gaussian``: the thesis test; per-sample ``alpha`` if given, else the alpha giving
    ``false_alarms_per_hour`` at ``sample_rate_hz``. ``cusum``: threshold from
    ``false_alarms_per_hour`` (Siegmund) with drift ``drift_sigma``. Either threshold is
    then multiplied by ``threshold_scale`` (> 0).
    """
    if kind == "gaussian":
        if alpha is None:
            return GaussianTest.for_false_alarm_rate(
                sigma,
                sample_rate_hz,
                false_alarms_per_hour,
                mean=mean,
                threshold_scale=threshold_scale,
            )
        return GaussianTest(mean=mean, sigma=sigma, alpha=alpha, threshold_scale=threshold_scale)
    if kind == "cusum":
        return Cusum.for_false_alarm_rate(
            sigma,
            sample_rate_hz,
            false_alarms_per_hour,
            mean=mean,
            drift_sigma=drift_sigma,
            threshold_scale=threshold_scale,
        )
    raise ValueError(f"evaluation={kind!r} is not allowed; choose one of {EVALUATIONS}")


def long_run_sigma(runs: list[F64Array], lag_max: int) -> float:
    """Long-run standard deviation of a stationary, autocorrelated residual, in the
    residual's own unit: the sigma a sum of its samples grows with, which is what a CUSUM
    needs (the per-sample sigma understates it when neighbouring samples are correlated).

    ``sigma * sqrt(1 + 2 sum_k w_k rho_k)`` with Bartlett weights ``w_k = 1 - k/(L+1)`` up to
    lag ``L = lag_max`` samples (Newey-West). ``runs`` are separate stretches of residual
    (e.g. driving-straight segments): one mean over all of them, autocovariances pooled over
    the runs and never taken across a gap. Never below the plain sigma; 0.0 when there are
    fewer than two samples or no spread.
    """
    total = sum(r.shape[0] for r in runs)
    if total < 2:
        return 0.0
    mean = float(np.concatenate(runs).mean())
    gamma = np.zeros(lag_max + 1)
    for r in runs:
        d = r - mean
        for k in range(min(lag_max, d.shape[0] - 1) + 1):
            gamma[k] += float(d[k:] @ d[: d.shape[0] - k])
    gamma /= total
    if gamma[0] <= 0:
        return 0.0
    weights = 1.0 - np.arange(1, lag_max + 1) / (lag_max + 1.0)
    var = gamma[0] + 2.0 * float(weights @ gamma[1:])
    return float(math.sqrt(max(var, gamma[0])))


def evaluate_segments(evaluator: Evaluator, residual: F64Array, starts: BoolArray) -> Evaluated:
    """Evaluate ``residual``, resetting the evaluator just before every sample where
    ``starts`` is True (the first sample of a new segment)."""
    idx = np.flatnonzero(starts)
    bounds = [0, *[int(i) for i in idx if i > 0], residual.shape[0]]
    parts: list[Evaluated] = []
    if idx.size and idx[0] == 0:
        evaluator.reset()
    for lo, hi in itertools.pairwise(bounds):
        if lo > 0:
            evaluator.reset()
        parts.append(evaluator.update(residual[lo:hi]))
    return Evaluated.concat(parts)


class Debounce:
    """Raise an alarm only after the raw alarm has held for ``min_duration_ns``.

    Output is a level: True from the first sample at which the raw alarm has been True
    continuously for at least ``min_duration_ns`` (measured from the first raw-True sample),
    until the first raw-False sample. ``min_duration_ns = 0`` passes the raw alarm through.
    """

    def __init__(self, min_duration_ns: int = 0) -> None:
        if min_duration_ns < 0:
            raise ValueError("min_duration_ns must be >= 0")
        self.min_duration_ns = int(min_duration_ns)
        self.reset()

    def reset(self) -> None:
        self._raw = False
        self._since_ns = 0

    def update(self, t_ns: I64Array, raw: BoolArray) -> BoolArray:
        """Debounced level at the given (increasing) times."""
        n = raw.shape[0]
        if n == 0:
            return np.empty(0, dtype=np.bool_)
        prev = np.concatenate(([self._raw], raw[:-1]))
        rising = raw & ~prev
        last = np.maximum.accumulate(np.where(rising, np.arange(n), -1))
        since = np.where(last >= 0, t_ns[np.maximum(last, 0)], self._since_ns)
        out = raw & (t_ns - since >= self.min_duration_ns)
        self._raw = bool(raw[-1])
        self._since_ns = int(since[-1])
        return out


class Hold:
    """Off-delay: keep an alarm level up for ``hold_ns`` after the raw alarm clears.

    Output at time t is True when the raw alarm was True at some sample in
    ``[t - hold_ns, t]`` (a level; short gaps in a chattering alarm are bridged, so one
    disturbance gives one alarm interval). ``hold_ns = 0`` passes the raw alarm through.
    """

    def __init__(self, hold_ns: int = 0) -> None:
        if hold_ns < 0:
            raise ValueError("hold_ns must be >= 0")
        self.hold_ns = int(hold_ns)
        self.reset()

    def reset(self) -> None:
        self._last_true_ns = int(np.iinfo(np.int64).min)

    def update(self, t_ns: I64Array, raw: BoolArray) -> BoolArray:
        """Held level at the given (increasing) times."""
        if raw.shape[0] == 0:
            return np.empty(0, dtype=np.bool_)
        marks = np.where(raw, t_ns, np.iinfo(np.int64).min)
        last = np.maximum.accumulate(np.concatenate(([self._last_true_ns], marks)))[1:]
        self._last_true_ns = int(last[-1])
        have = last > np.iinfo(np.int64).min
        out = raw | (have & (t_ns - np.where(have, last, 0) <= self.hold_ns))
        return np.asarray(out, dtype=np.bool_)
