"""A detector's statistic/threshold ratio over time, and its alarms at a raised threshold.

A detector's *ratio* at an instant is the largest ``statistic / threshold`` over its
statistics; at threshold scale ``s >= 1`` it alarms where it alarmed originally *and*
ratio > ``s``. That is exact for a memoryless test and an estimate for a detector that holds,
debounces or latches (:mod:`mowerwatch.evaluation.tuning` re-runs those).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mowerwatch.alarms import AlarmInterval, intervals_from_codes
from mowerwatch.detectors.base import DetectorOutput
from mowerwatch.signals import F64Array, I8Array, I64Array
from mowerwatch.truth import TruthEvent


@dataclass(frozen=True)
class RatioSeries:
    """One detector's alarm-relevant output on one log, for threshold scaling.

    ``ratio``: max over statistics of statistic / threshold at each evaluation instant
    (see :func:`ratio_of`). ``fault_code``: the detector's own decision there.
    """

    t_ns: I64Array
    ratio: F64Array
    fault_code: I8Array
    t_start_ns: int
    t_end_ns: int
    events: tuple[TruthEvent, ...] = ()


def ratio_of(out: DetectorOutput) -> F64Array:
    """Largest ``statistic / threshold`` per instant (NaN-safe; -inf where none defined).

    A non-positive threshold gives +inf where the statistic exceeds it, else -inf. A detector
    without any statistic/threshold pair gets +inf everywhere (scaling cannot silence it).
    """
    n = len(out)
    keys = [k for k in out.statistics if k in out.thresholds]
    if not keys:
        return np.full(n, np.inf)
    best = np.full(n, -np.inf)
    for key in keys:
        stat, thr = out.statistics[key], out.thresholds[key]
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(thr > 0, stat / thr, np.where(stat > thr, np.inf, -np.inf))
        r = np.where(np.isnan(r), -np.inf, r)
        best = np.maximum(best, r)
    return best


def scaled_codes(fault_code: I8Array, ratio: F64Array, scale: float) -> I8Array:
    """Decision at threshold scale ``scale >= 1``: the original code where ratio > scale."""
    if scale < 1.0:
        raise ValueError(f"threshold scale must be >= 1, got {scale}")
    keep = ratio > scale if scale > 1.0 else np.ones(ratio.shape, dtype=bool)
    return np.where(keep, fault_code, 0).astype(np.int8)


def scaled_alarms(series: RatioSeries, scale: float) -> list[AlarmInterval]:
    """Alarm intervals of a series at a threshold scale."""
    return intervals_from_codes(
        series.t_ns, scaled_codes(series.fault_code, series.ratio, scale), series.t_end_ns
    )
