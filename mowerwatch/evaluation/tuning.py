"""Per-detector threshold scales for a false-alarm target: the ratio estimate and the exact
re-run search.

Every registered detector takes ``threshold_scale`` (a factor on all thresholds of its
residual evaluation, default 1.0; ``mower.toml`` key ``threshold_scale``).

- **Ratio estimate** (:func:`tune_threshold_scale`, :func:`tune_scales`): rescale the recorded
  statistic/threshold ratio (:mod:`mowerwatch.evaluation.ratios`) after the fact. The smallest
  grid scale from which on every larger grid scale meets the target on fault-free data is
  chosen, then refined by bisection towards the grid point below it. Exact only for a bare
  test: a detector that debounces, holds, latches or re-arms behaves differently at a higher
  threshold.
- **Exact search** (:func:`search_threshold_scales`, :func:`tune_scales_exact`): re-run the
  detectors at trial scales until the target is met. :func:`search_threshold_scales` is
  independent of how a round is run: it asks a callback for the false alarms of every
  detector at a dict of trial scales (one round re-runs all detectors at once, each at its
  own scale), brackets the target by stepping from a starting estimate, then bisects
  geometrically to ``rel_tol``. :func:`tune_scales_exact` runs each round's replays through a
  :class:`concurrent.futures.Executor` (:func:`mowerwatch.evaluation.runs.run_logs`).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from mowerwatch.errors import MowerwatchError
from mowerwatch.evaluation.matching import NS_PER_H, MatchRules, score_log
from mowerwatch.evaluation.ratios import RatioSeries, scaled_alarms
from mowerwatch.evaluation.runs import LogRun, RunSpec, executor_scope, run_logs, score_runs

# --------------------------------------------------------------------------- ratio estimate


@dataclass(frozen=True)
class ScaleChoice:
    """Result of :func:`tune_threshold_scale`.

    ``scale``: chosen threshold scale (>= 1). ``false_alarms``/``fault_free_h``: on the
    tuning data at that scale. ``grid``: (scale, false alarms) tried, increasing scale.
    """

    scale: float
    false_alarms: int
    fault_free_h: float
    target_per_h: float
    grid: tuple[tuple[float, int], ...]

    @property
    def false_alarms_per_h(self) -> float | None:
        """Achieved rate on the tuning data."""
        return self.false_alarms / self.fault_free_h if self.fault_free_h > 0 else None


def false_alarms_at_scale(
    series: Sequence[RatioSeries], scale: float, rules: MatchRules = MatchRules()
) -> tuple[int, int]:
    """(false alarms, fault-free ns) over the series at a threshold scale."""
    fa = ff = 0
    for s in series:
        sc = score_log(scaled_alarms(s, scale), s.events, s.t_start_ns, s.t_end_ns, rules=rules)
        fa += len(sc.false_alarms)
        ff += sc.fault_free_ns
    return fa, ff


def tune_threshold_scale(
    series: Sequence[RatioSeries],
    target_per_h: float,
    rules: MatchRules = MatchRules(),
    *,
    n_grid: int = 60,
    n_refine: int = 8,
    max_scale: float | None = None,
) -> ScaleChoice:
    """Smallest threshold scale from which on false alarms/h <= ``target_per_h`` on the
    fault-free time of ``series``.

    The grid is geometric from 1 to just above the largest finite ratio seen in fault-free
    time (or ``max_scale``), ``n_grid`` points. With under ``1/target_per_h`` hours of data
    the target allows no false alarm at all, so the result is the smallest scale that silences
    the data (optimistic: say so when reporting it). The step from the last failing grid
    scale to the chosen one is then bisected ``n_refine`` times (geometric midpoints).
    """
    if target_per_h < 0:
        raise ValueError("target false-alarm rate must be >= 0")
    if max_scale is None:
        peak = 1.0
        for s in series:
            finite = s.ratio[np.isfinite(s.ratio)]
            if finite.shape[0]:
                peak = max(peak, float(finite.max()))
        max_scale = peak * 1.0001
    max_scale = max(max_scale, 1.0)
    grid = np.unique(np.geomspace(1.0, max_scale, n_grid)) if max_scale > 1.0 else np.ones(1)
    tried: list[tuple[float, int]] = []
    ff_ns = 0
    for g in grid:
        fa, ff_ns = false_alarms_at_scale(series, float(g), rules)
        tried.append((float(g), fa))
    ff_h = ff_ns / NS_PER_H
    allowed = target_per_h * ff_h
    ok = [fa <= allowed for _, fa in tried]
    idx = len(ok)
    while idx > 0 and ok[idx - 1]:
        idx -= 1
    if idx == len(ok):  # even the largest scale fails (inf ratios): take the largest
        idx = len(ok) - 1
    scale, fa = tried[idx]
    if 0 < idx < len(ok) and ok[idx]:  # refine between the last failing and the first passing
        lo = tried[idx - 1][0]
        for _ in range(n_refine):
            mid = float(np.sqrt(lo * scale))
            fa_mid, _ = false_alarms_at_scale(series, mid, rules)
            if fa_mid <= allowed:
                scale, fa = mid, fa_mid
            else:
                lo = mid
    return ScaleChoice(scale, fa, ff_h, target_per_h, tuple(tried))


def _with_events(s: RatioSeries, events: Sequence[Any]) -> RatioSeries:
    return RatioSeries(s.t_ns, s.ratio, s.fault_code, s.t_start_ns, s.t_end_ns, tuple(events))


def tune_scales(
    runs: Sequence[LogRun], target_per_h: float, rules: MatchRules = MatchRules()
) -> dict[str, ScaleChoice]:
    """Per detector, the ratio-estimate threshold scale meeting ``target_per_h`` false alarms
    per hour on the fault-free time of ``runs`` (which must have been run with
    ``keep_series``)."""
    names: list[str] = []
    for r in runs:
        names += [n for n in r.series if n not in names]
    return {
        n: tune_threshold_scale(
            [_with_events(r.series[n], r.truth) for r in runs if n in r.series],
            target_per_h,
            rules,
        )
        for n in names
    }


# --------------------------------------------------------------------------- exact search


class TuningError(MowerwatchError):
    """No threshold scale met the false-alarm target within the allowed re-runs."""


@dataclass(frozen=True)
class ExactChoice:
    """Threshold scale found by re-running the detector on the tuning logs.

    ``scale``: smallest scale tried that met the target (``lower``: largest that did not, 1.0
    if none failed). ``false_alarms``/``fault_free_h``: on the tuning logs at ``scale``.
    ``estimate``: the scale the search started from (e.g. the ratio-scaling estimate).
    ``runs``: rounds of re-runs (including the check). ``check_scale``/``check_false_alarms``:
    one larger scale re-run to check that raising the threshold further stays quiet
    (0.0 / -1 when not checked).
    """

    scale: float
    lower: float
    false_alarms: int
    fault_free_h: float
    estimate: float
    runs: int
    check_scale: float = 0.0
    check_false_alarms: int = -1

    @property
    def false_alarms_per_h(self) -> float | None:
        """Achieved rate on the tuning logs at ``scale``, per fault-free hour."""
        return self.false_alarms / self.fault_free_h if self.fault_free_h > 0 else None

    def to_dict(self) -> dict[str, Any]:
        """JSON form (``settings.threshold_scales.<detector>`` of the evaluation JSON)."""
        return {
            "scale": round(self.scale, 6),
            "lower": round(self.lower, 6),
            "estimate": round(self.estimate, 6),
            "tuning_false_alarms": self.false_alarms,
            "tuning_fault_free_h": round(self.fault_free_h, 6),
            "rounds": self.runs,
            "check_scale": round(self.check_scale, 6),
            "check_false_alarms": self.check_false_alarms,
            "method": "rerun",
        }


FalseAlarmsAt = Callable[[Mapping[str, float]], Mapping[str, int]]
"""Callback of the search: trial scale per detector -> false alarms per detector on the
tuning logs with every detector re-run at its trial scale."""


def search_threshold_scales(
    false_alarms_at: FalseAlarmsAt,
    names: Sequence[str],
    target_per_h: float,
    fault_free_h: float,
    *,
    at_one: Mapping[str, int] | None = None,
    start: Mapping[str, float] | None = None,
    rel_tol: float = 0.03,
    step: float = 1.25,
    max_rounds: int = 14,
    check_factor: float = 1.5,
    on_round: Callable[[int, Mapping[str, float], Mapping[str, int]], None] | None = None,
) -> dict[str, ExactChoice]:
    """Per detector, the smallest threshold scale >= 1 (to ``rel_tol``) at which the re-run
    detector raises at most ``target_per_h * fault_free_h`` false alarms on the tuning logs.

    ``at_one``: false alarms at scale 1 if already known (a detector that meets the target
    there starts bracketed at 1; without it, scale 1 is not assumed to pass).
    ``start``: first trial per detector (default 1.0; values below 1 are raised to 1).
    Each round: a detector without a passing scale steps up by ``step``; one that passed at its
    first try steps down by ``step`` while above 1; otherwise the geometric midpoint of the
    bracket. Finished detectors are re-run at their chosen scale (the callback sees every
    detector each round). Then one check round at ``check_factor`` x the chosen scales
    (skipped when ``check_factor <= 0``). ``on_round(round, trial, false_alarms)`` reports
    progress. Raises :class:`TuningError` when a detector has no passing scale after
    ``max_rounds``.
    """
    if not (target_per_h >= 0 and fault_free_h >= 0):
        raise ValueError("target_per_h and fault_free_h must be >= 0")
    if not (rel_tol > 0 and step > 1):
        raise ValueError("rel_tol must be > 0 and step > 1")
    names = list(names)
    allowed = target_per_h * fault_free_h
    lo: dict[str, float] = dict.fromkeys(names, 1.0)
    hi: dict[str, tuple[float, int]] = {}
    for n in names:
        if at_one is not None and n in at_one and at_one[n] <= allowed:
            hi[n] = (1.0, int(at_one[n]))
    cand = {n: max(1.0, float((start or {}).get(n, 1.0))) for n in names}
    rounds = 0

    def done(n: str) -> bool:
        return n in hi and hi[n][0] / lo[n] <= 1.0 + rel_tol

    while rounds < max_rounds and not all(done(n) for n in names):
        rounds += 1
        trial = {n: (hi[n][0] if done(n) else cand[n]) for n in names}
        fas = false_alarms_at(trial)
        for n in names:
            if done(n):
                continue
            fa = int(fas[n])
            if fa <= allowed:
                hi[n] = (trial[n], fa)
            else:
                lo[n] = max(lo[n], trial[n])
            if n not in hi:
                cand[n] = trial[n] * step
            elif lo[n] == 1.0 and hi[n][0] == trial[n] and trial[n] / step > 1.0:
                cand[n] = trial[n] / step  # passed at the first try: step down first
            else:
                cand[n] = math.sqrt(lo[n] * hi[n][0])
        if on_round is not None:
            on_round(rounds, trial, fas)
    missing = [n for n in names if n not in hi]
    if missing:
        raise TuningError(
            f"no threshold scale met {target_per_h:g} false alarms/h for {', '.join(missing)} "
            f"on the tuning logs within {max_rounds} re-runs"
        )
    check: dict[str, float] = {}
    check_fa: Mapping[str, int] = {}
    if check_factor > 0:
        check = {n: hi[n][0] * check_factor for n in names}
        check_fa = false_alarms_at(check)
        rounds += 1
    return {
        n: ExactChoice(
            scale=hi[n][0],
            lower=lo[n],
            false_alarms=hi[n][1],
            fault_free_h=fault_free_h,
            estimate=cand_start,
            runs=rounds,
            check_scale=check.get(n, 0.0),
            check_false_alarms=int(check_fa[n]) if n in check_fa else -1,
        )
        for n in names
        for cand_start in [max(1.0, float((start or {}).get(n, 1.0)))]
    }


def config_with_scales(
    config: Mapping[str, Any] | None, scales: Mapping[str, float]
) -> dict[str, dict[str, Any]]:
    """A copy of a ``mower.toml`` mapping with ``threshold_scale`` set in each named
    detector's table (a table is created for a detector that has none)."""
    out: dict[str, dict[str, Any]] = {
        k: copy.deepcopy(dict(v)) for k, v in (config or {}).items() if isinstance(v, Mapping)
    }
    for name, s in scales.items():
        if not (math.isfinite(s) and s > 0):
            raise ValueError(f"threshold scale of {name} must be a number > 0, got {s!r}")
        out.setdefault(name, {})["threshold_scale"] = float(s)
    return out


RoundReport = Callable[[int, Mapping[str, float], Mapping[str, int]], None]
"""``on_round(round, trial scales, false alarms)``: progress of the exact search."""


def tune_scales_exact(
    paths: Sequence[Path],
    target_per_h: float,
    rules: MatchRules = MatchRules(),
    *,
    spec: RunSpec = RunSpec(),
    at_one: Sequence[LogRun] | None = None,
    executor: Executor | None = None,
    on_round: RoundReport | None = None,
    rel_tol: float = 0.03,
    step: float = 1.25,
    max_rounds: int = 14,
    check_factor: float = 1.5,
) -> dict[str, ExactChoice]:
    """Per detector, the threshold scale meeting ``target_per_h`` false alarms per fault-free
    hour on the logs ``paths``, found by re-running every detector with ``threshold_scale``
    (:func:`search_threshold_scales`; ``rel_tol``, ``step``, ``max_rounds`` and
    ``check_factor`` are its own). The search starts at the ratio estimate
    (:func:`tune_scales`) of the runs at scale 1 (``at_one``, which must have
    ``keep_series``; replayed here when not given).

    ``spec``: how each log is replayed (config, profile, detectors, settings); each round
    replays ``paths`` with ``spec.config`` plus the trial scales. ``executor`` runs the
    replays (default: a process pool, see :func:`~mowerwatch.evaluation.runs.executor_scope`).
    Raises :class:`TuningError` when a detector has no passing scale after ``max_rounds``.
    """
    with executor_scope(executor, len(paths)) as pool:
        if at_one is None:
            at_one = run_logs(
                paths, replace(spec, keep_series=True, require_truth=False), executor=pool
            )
        estimates = tune_scales(at_one, target_per_h, rules)
        base = score_runs(at_one, rules)
        dets = [n for n in estimates if n in base.detectors]
        if not dets:
            return {}
        fault_free_h = base.detectors[dets[0]].all.fault_free_h

        def false_alarms_at(trial: Mapping[str, float]) -> dict[str, int]:
            trial_spec = replace(
                spec,
                config=config_with_scales(spec.config, trial),
                keep_series=False,
                require_truth=False,
            )
            ev = score_runs(run_logs(paths, trial_spec, executor=pool), rules)
            return {n: ev.detectors[n].all.false_alarms for n in dets}

        return search_threshold_scales(
            false_alarms_at,
            dets,
            target_per_h,
            fault_free_h,
            at_one={n: base.detectors[n].all.false_alarms for n in dets},
            start={n: estimates[n].scale for n in dets},
            rel_tol=rel_tol,
            step=step,
            max_rounds=max_rounds,
            check_factor=check_factor,
            on_round=on_round,
        )
