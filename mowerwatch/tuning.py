"""Exact threshold-scale search: re-run the detectors until a false-alarm target is met.

Every registered detector takes ``threshold_scale`` (a factor on all thresholds of its
residual evaluation, default 1.0; ``mower.toml`` key ``threshold_scale``). Rescaling a
recorded statistic/threshold ratio after the fact (:func:`mowerwatch.scoring.tune_threshold_scale`)
is exact only for a bare test; a detector that debounces, holds, latches or re-arms behaves
differently at a higher threshold, so the search here re-runs the detector at each trial scale.

:func:`search_threshold_scales` is independent of how a round is run: it asks a callback for
the false alarms of every detector at a dict of trial scales (one round re-runs all detectors
at once, each at its own scale), brackets the target by stepping from a starting estimate,
then bisects geometrically to ``rel_tol``. ``mowerwatch evaluate --far-per-hour`` and
``scripts/reproduce_thesis.py`` both use it.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from mowerwatch.errors import MowerwatchError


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
