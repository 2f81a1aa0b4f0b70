"""Shared helpers for the detector tests: running a detector over cuts, comparing outputs,
simulator logs."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from functools import lru_cache
from typing import Any

import numpy as np

from mowerwatch.alarms import AlarmInterval, intervals_from_codes
from mowerwatch.detectors.base import Detector, DetectorOutput
from mowerwatch.engine.batching import cut_batches
from mowerwatch.evaluation.matching import FalseAlarm, MatchRules, match_event, score_log
from mowerwatch.signals import Group, GroupChunk
from mowerwatch.truth import TruthEvent

NS = 1_000_000_000


def run(
    det: Detector, data: Mapping[Group, GroupChunk], cuts_ns: Iterable[int] = ()
) -> DetectorOutput:
    """Reset the detector and feed it the whole log, cut at ``cuts_ns``."""
    det.reset()
    return DetectorOutput.concat([det.update(b) for b in cut_batches(data, list(cuts_ns))])


def random_cuts(chunks: Mapping[Group, GroupChunk], seed: int, n: int = 40) -> list[int]:
    """Sorted random cut times inside the log, including cuts on sample timestamps."""
    rng = np.random.default_rng(seed)
    t = np.concatenate([c.t_ns for c in chunks.values()])
    lo, hi = int(t.min()), int(t.max())
    cuts = set(rng.integers(lo, hi, n).tolist()) | set(rng.choice(t, n // 2).tolist())
    return sorted(int(c) for c in cuts)


def assert_identical(a: DetectorOutput, b: DetectorOutput) -> None:
    """Bit-identical outputs (NaN equal to NaN)."""
    np.testing.assert_array_equal(a.t_ns, b.t_ns)
    np.testing.assert_array_equal(a.fault_code, b.fault_code)
    for name in ("residuals", "statistics", "thresholds"):
        da, db = getattr(a, name), getattr(b, name)
        assert da.keys() == db.keys(), name
        for k in da:
            np.testing.assert_array_equal(da[k], db[k], err_msg=f"{name}[{k}] differs")


def intervals(out: DetectorOutput) -> list[AlarmInterval]:
    """Alarm intervals of a whole output."""
    return intervals_from_codes(out.t_ns, out.fault_code)


def onsets_s(out: DetectorOutput, t0_ns: int) -> list[tuple[float, str]]:
    """(onset time in s since t0, label) of every alarm interval."""
    return [((iv.start_ns - t0_ns) / NS, iv.fault) for iv in intervals(out)]


@lru_cache(maxsize=64)
def sim_log(
    scenario: str, duration_s: float, seed: int, overrides: tuple[tuple[str, float], ...] = ()
) -> tuple[dict[Group, GroupChunk], tuple[TruthEvent, ...], int]:
    """A simulator log (cached per test session): groups, truth events, t0_ns.
    ``overrides``: simulator parameters, e.g. ``(("accel_bias_m_s2", 0.0),)``."""
    from mowerwatch.sim import simulate

    params: dict[str, Any] = dict(overrides)  # MowerParams fields only
    res = simulate(scenario, duration_s, seed=seed, **params)
    return dict(res.groups), tuple(res.truth), int(res.t0_ns)


def detections(
    out: DetectorOutput, truth: Iterable[TruthEvent], grace_ns: int = NS
) -> list[tuple[TruthEvent, AlarmInterval | None]]:
    """For each event, the alarm interval the evaluation's matching rule
    (:func:`mowerwatch.evaluation.matching.match_event`) takes as its detection: the first
    one starting in ``[start - 0.1 s, end + grace]``; None when it was missed."""
    rules = MatchRules(grace_ns=grace_ns)
    ivs = intervals(out)
    found: list[tuple[TruthEvent, AlarmInterval | None]] = []
    for e in truth:
        m = match_event(e, ivs, rules)
        hit = None
        if m.delay_ns is not None:
            hit = next(iv for iv in ivs if iv.start_ns == e.start_ns + m.delay_ns)
        found.append((e, hit))
    return found


def false_onsets(
    out: DetectorOutput, truth: Iterable[TruthEvent], grace_ns: int = NS
) -> list[FalseAlarm]:
    """False alarms by the evaluation's matching rule
    (:func:`mowerwatch.evaluation.matching.score_log`): alarm episodes (intervals merged over
    gaps < 0.5 s) starting outside every event window ``[start - 0.1 s, end + grace]``."""
    if not len(out):
        return []
    score = score_log(
        intervals(out),
        list(truth),
        int(out.t_ns[0]),
        int(out.t_ns[-1]),
        rules=MatchRules(grace_ns=grace_ns),
    )
    return list(score.false_alarms)


@lru_cache(maxsize=1)
def sim_calibration() -> dict[str, dict[str, object]]:
    """Calibration tables fitted on two fault-free simulator logs (4 min each)."""
    from mowerwatch.calibration import calibrate_logs

    logs = [
        sim_log("fault_free_mixed", 240.0, 102)[0],  # has standing periods (9, 18, 6 s)
        sim_log("fault_free_slopes", 240.0, 102)[0],
    ]
    return calibrate_logs(logs, detectors=["pitch_current_static", "standstill"])


@lru_cache(maxsize=8)
def rough_mowing_calibration(detector: str) -> dict[str, Any]:
    """One detector's calibration table fitted on 4 fault-free minutes over rough ground and
    4 of mowing with turns on slopes (simulator seeds 103 / 104)."""
    from mowerwatch.calibration import calibrate_logs

    logs = [
        sim_log("fault_free_rough", 240.0, 103)[0],
        sim_log("fault_free_mowing", 240.0, 104)[0],
    ]
    return dict(calibrate_logs(logs, detectors=[detector])[detector])
