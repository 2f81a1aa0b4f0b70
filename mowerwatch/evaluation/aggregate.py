"""Pool log scores into per-detector, per-case statistics: the ``mowerwatch.evaluation`` JSON.

Aggregation sums counts and pools delays over logs; a case is ``<kind>/<mode>``. A case row's
false alarms and fault-free time are those of the case's mode when the motion of every log is
known (``fa_scope``), else all fault-free time.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mowerwatch.evaluation.breakdown import SizeRow, by_size, confusion
from mowerwatch.evaluation.matching import (
    MODES,
    NS_PER_H,
    NS_PER_S,
    EventMatch,
    LogScore,
    MatchRules,
)

EVALUATION_SCHEMA_VERSION = 1
COMBINED = "combined"
"""Name under which the engine's combined decision is scored."""


@dataclass
class CaseStats:
    """Counts and delays of one detector on one case (or ``all``), pooled over logs.

    ``fa_scope``: which fault-free time the false alarms belong to: the case's mode
    (``driving``/``standing``) when the motion is known, else ``all``.
    """

    case: str
    n_events: int = 0
    detected: int = 0
    label_correct: int = 0
    first_label_correct: int = 0
    """Detected, and the earliest onset in the window carries the event's own label."""
    active_at_start: int = 0
    delays_ns: list[int] = field(default_factory=list)
    label_delays_ns: list[int] = field(default_factory=list)
    false_alarms: int = 0
    fault_free_ns: int = 0
    alarm_on_ns: int = 0
    fa_scope: str = "all"
    sides: dict[str, list[int]] = field(default_factory=dict)
    """side -> [n_events, detected, label_correct] (lift_side and other sided events)."""
    blind_ns: int | None = None
    """Fault-free time in scope in which the detector could not decide, ns (None: unknown)."""

    @property
    def missed(self) -> int:
        """Events with no alarm onset in their window."""
        return self.n_events - self.detected

    @property
    def fault_free_h(self) -> float:
        """Fault-free hours in scope."""
        return self.fault_free_ns / NS_PER_H

    @property
    def false_alarms_per_h(self) -> float | None:
        """False alarms per fault-free hour (None without fault-free time)."""
        return self.false_alarms / self.fault_free_h if self.fault_free_ns > 0 else None

    @property
    def alarm_on_fraction(self) -> float | None:
        """Share of the fault-free time in scope during which the detector alarmed."""
        return self.alarm_on_ns / self.fault_free_ns if self.fault_free_ns > 0 else None

    @property
    def blind_fraction(self) -> float | None:
        """Share of the fault-free time in scope in which the detector could not decide."""
        if self.blind_ns is None or self.fault_free_ns <= 0:
            return None
        return self.blind_ns / self.fault_free_ns

    def add_match(self, m: EventMatch) -> None:
        """Count one event."""
        self.n_events += 1
        self.detected += m.detected
        self.label_correct += m.label_correct
        self.first_label_correct += m.detected and m.alarm_fault == m.event.kind
        self.active_at_start += m.alarm_active_at_start
        if m.delay_ns is not None:
            self.delays_ns.append(m.delay_ns)
        if m.label_delay_ns is not None:
            self.label_delays_ns.append(m.label_delay_ns)
        if m.event.side:
            row = self.sides.setdefault(m.event.side, [0, 0, 0])
            row[0] += 1
            row[1] += m.detected
            row[2] += m.label_correct

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (field names documented in docs/evaluation.md)."""
        kind, _, mode = self.case.partition("/")
        d = delay_stats_s(self.delays_ns)
        ld = delay_stats_s(self.label_delays_ns)
        fa_h = self.false_alarms_per_h
        return {
            "case": self.case,
            "kind": kind,
            "mode": mode,
            "n_events": self.n_events,
            "detected": self.detected,
            "missed": self.missed,
            "label_correct": self.label_correct,
            "alarm_active_at_start": self.active_at_start,
            "detection_rate": _ratio(self.detected, self.n_events),
            "label_rate": _ratio(self.label_correct, self.n_events),
            "first_label_correct": self.first_label_correct,
            "first_label_rate": _ratio(self.first_label_correct, self.n_events),
            "delay_median_s": d["median"],
            "delay_p90_s": d["p90"],
            "delay_p95_s": d["p95"],
            "delay_max_s": d["max"],
            "label_delay_median_s": ld["median"],
            "label_delay_p90_s": ld["p90"],
            "label_delay_max_s": ld["max"],
            "false_alarms": self.false_alarms,
            "fault_free_h": round(self.fault_free_h, 6),
            "false_alarms_per_h": None if fa_h is None else round(fa_h, 6),
            "alarm_on_fraction": (
                None if self.alarm_on_fraction is None else round(self.alarm_on_fraction, 6)
            ),
            "blind_fraction": (
                None if self.blind_fraction is None else round(self.blind_fraction, 6)
            ),
            "fa_scope": self.fa_scope,
            "sides": {
                s: {"n_events": r[0], "detected": r[1], "label_correct": r[2]}
                for s, r in sorted(self.sides.items())
            },
        }


def _ratio(num: int, den: int) -> float | None:
    return round(num / den, 6) if den else None


def delay_stats_s(delays_ns: Sequence[int]) -> dict[str, float | None]:
    """Median, 90th and 95th percentiles (linear interpolation) and max of delays, s (None if
    empty)."""
    if not delays_ns:
        return {"median": None, "p90": None, "p95": None, "max": None}
    d = np.asarray(delays_ns, dtype=np.float64) / NS_PER_S
    return {
        "median": round(float(np.median(d)), 6),
        "p90": round(float(np.percentile(d, 90)), 6),
        "p95": round(float(np.percentile(d, 95)), 6),
        "max": round(float(d.max()), 6),
    }


@dataclass
class DetectorSummary:
    """One detector over all logs: ``all`` (every event, every false alarm) and per case.

    ``confusion``: truth kind -> first label (or ``missed``) -> events
    (:func:`~mowerwatch.evaluation.breakdown.confusion`); ``by_size``: detection per kind
    and size bin (:func:`~mowerwatch.evaluation.breakdown.by_size`); ``blind_ns_by_mode``:
    fault-free time (ns) in which the detector could not decide, per mode (empty when the
    blind time or the motion is unknown), over ``fault_free_ns_by_mode``.
    """

    detector: str
    all: CaseStats
    cases: dict[str, CaseStats]
    confusion: dict[str, dict[str, int]] = field(default_factory=dict)
    by_size: list[SizeRow] = field(default_factory=list)
    blind_ns_by_mode: dict[str, int] = field(default_factory=dict)
    fault_free_ns_by_mode: dict[str, int] = field(default_factory=dict)
    false_alarms_by_mode: dict[str, int] = field(default_factory=dict)
    """False alarms per mode (by the onset's mode; empty when the motion is unknown)."""

    def situation(self, mode: str = "all") -> tuple[int, float, float | None] | None:
        """``(false alarms, fault-free h, false alarms per h)`` over all fault-free time or
        in ``mode`` (``driving``/``standing``); None when the motion is unknown."""
        if mode == "all":
            return self.all.false_alarms, self.all.fault_free_h, self.all.false_alarms_per_h
        if mode not in self.false_alarms_by_mode:
            return None
        n, h = self.false_alarms_by_mode[mode], self.fault_free_ns_by_mode.get(mode, 0) / NS_PER_H
        return n, h, (n / h if h > 0 else None)

    def blind_fraction(self, mode: str = "all") -> float | None:
        """Share of fault-free time (``all`` or in ``mode``) the detector could not decide."""
        if mode == "all":
            return self.all.blind_fraction
        ff = self.fault_free_ns_by_mode.get(mode, 0)
        if mode not in self.blind_ns_by_mode or ff <= 0:
            return None
        return self.blind_ns_by_mode[mode] / ff

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        blind = {m: self.blind_fraction(m) for m in ("all", *MODES)}
        situations = {m: self.situation(m) for m in ("all", *MODES)}
        return {
            "detector": self.detector,
            "all": self.all.to_dict(),
            "cases": {c: s.to_dict() for c, s in sorted(self.cases.items())},
            "first_label_confusion": self.confusion,
            "by_size": [r.to_dict() for r in self.by_size],
            "blind_fraction": {m: None if v is None else round(v, 6) for m, v in blind.items()},
            "false_alarms_by_mode": {
                m: None
                if v is None
                else {
                    "false_alarms": v[0],
                    "fault_free_h": round(v[1], 6),
                    "false_alarms_per_h": None if v[2] is None else round(v[2], 6),
                }
                for m, v in situations.items()
            },
        }


@dataclass
class Evaluation:
    """Everything ``mowerwatch evaluate`` reports."""

    rules: MatchRules
    detectors: dict[str, DetectorSummary]
    logs: list[dict[str, Any]]
    scores: list[LogScore]
    settings: dict[str, Any] = field(default_factory=dict)

    def to_dict(self, *, events: bool = True) -> dict[str, Any]:
        """JSON form (schema ``mowerwatch.evaluation`` v1, see docs/evaluation.md)."""
        doc: dict[str, Any] = {
            "schema": "mowerwatch.evaluation",
            "schema_version": EVALUATION_SCHEMA_VERSION,
            "rules": self.rules.to_dict(),
            "settings": dict(self.settings),
            "logs": list(self.logs),
            "detectors": {n: s.to_dict() for n, s in self.detectors.items()},
        }
        if events:
            doc["events"] = [_match_dict(s, m) for s in self.scores for m in s.matches]
            doc["false_alarms"] = [
                {
                    "log": s.log,
                    "detector": s.detector,
                    "start_s": _rel_s(fa.start_ns, s.t_start_ns),
                    "end_s": _rel_s(fa.end_ns, s.t_start_ns),
                    "faults": list(fa.faults),
                    "mode": fa.mode,
                }
                for s in self.scores
                for fa in s.false_alarms
            ]
        return doc


def _rel_s(t_ns: int, t0_ns: int) -> float:
    return round((t_ns - t0_ns) / NS_PER_S, 6)


def _opt_s(ns: int | None) -> float | None:
    return None if ns is None else round(ns / NS_PER_S, 6)


def _match_dict(s: LogScore, m: EventMatch) -> dict[str, Any]:
    e = m.event
    return {
        "log": s.log,
        "detector": s.detector,
        "case": m.case,
        "side": e.side,
        "size": e.size,
        "size_unit": e.size_unit,
        "start_s": _rel_s(e.start_ns, s.t_start_ns),
        "end_s": _rel_s(e.end_ns, s.t_start_ns),
        "detected": m.detected,
        "delay_s": _opt_s(m.delay_ns),
        "alarm_fault": m.alarm_fault,
        "label_correct": m.label_correct,
        "label_delay_s": _opt_s(m.label_delay_ns),
        "alarm_active_at_start": m.alarm_active_at_start,
        "label_refined_delay_s": _opt_s(m.label_refined_delay_ns),
    }


def aggregate(
    scores: Sequence[LogScore],
    rules: MatchRules = MatchRules(),
    settings: dict[str, Any] | None = None,
) -> Evaluation:
    """Pool log scores per detector and case (detector order = first appearance).

    A case row's false alarms and fault-free time are those of the case's mode in logs
    whose motion is known; if any log lacks motion, every case row uses all fault-free time
    (``fa_scope = "all"``).
    """
    motion_known = bool(scores) and all(s.fault_free_ns_by_mode for s in scores)
    detectors: dict[str, DetectorSummary] = {}
    for s in scores:
        summary = detectors.setdefault(
            s.detector, DetectorSummary(s.detector, CaseStats("all"), {})
        )
        for m in s.matches:
            summary.all.add_match(m)
            cs = summary.cases.get(m.case)
            if cs is None:
                cs = CaseStats(m.case, fa_scope=m.event.mode if motion_known else "all")
                summary.cases[m.case] = cs
            cs.add_match(m)
    # False alarms and fault-free time: over every log of the detector, by scope.
    for name, summary in detectors.items():
        mine = [s for s in scores if s.detector == name]
        summary.all.false_alarms = sum(len(s.false_alarms) for s in mine)
        summary.all.fault_free_ns = sum(s.fault_free_ns for s in mine)
        summary.all.alarm_on_ns = sum(s.alarm_on_ns for s in mine)
        blind_known = all(s.blind_ns is not None for s in mine)
        if blind_known:
            summary.all.blind_ns = sum(s.blind_ns or 0 for s in mine)
        matches = [m for s in mine for m in s.matches]
        summary.confusion = confusion(matches)
        summary.by_size = by_size(matches)
        if motion_known:
            summary.fault_free_ns_by_mode = {
                mode: sum(s.fault_free_ns_by_mode.get(mode, 0) for s in mine) for mode in MODES
            }
            summary.false_alarms_by_mode = {
                mode: sum(1 for s in mine for fa in s.false_alarms if fa.mode == mode)
                for mode in MODES
            }
            if blind_known:
                summary.blind_ns_by_mode = {
                    mode: sum(s.blind_ns_by_mode.get(mode, 0) for s in mine) for mode in MODES
                }
        for cs in summary.cases.values():
            if cs.fa_scope == "all":
                cs.false_alarms = summary.all.false_alarms
                cs.fault_free_ns = summary.all.fault_free_ns
                cs.alarm_on_ns = summary.all.alarm_on_ns
                cs.blind_ns = summary.all.blind_ns
            else:
                if blind_known:
                    cs.blind_ns = sum(s.blind_ns_by_mode.get(cs.fa_scope, 0) for s in mine)
                cs.alarm_on_ns = sum(s.alarm_on_ns_by_mode.get(cs.fa_scope, 0) for s in mine)
                cs.false_alarms = sum(
                    1 for s in mine for fa in s.false_alarms if fa.mode == cs.fa_scope
                )
                cs.fault_free_ns = sum(s.fault_free_ns_by_mode.get(cs.fa_scope, 0) for s in mine)
    logs: dict[str, dict[str, Any]] = {}
    for s in scores:
        logs.setdefault(
            s.log,
            {
                "log": s.log,
                "duration_s": round(s.duration_ns / NS_PER_S, 6),
                "n_events": len(s.matches),
                "fault_free_s": round(s.fault_free_ns / NS_PER_S, 6),
                "fault_free_driving_s": (
                    round(s.fault_free_ns_by_mode["driving"] / NS_PER_S, 6)
                    if s.fault_free_ns_by_mode
                    else None
                ),
            },
        )
    return Evaluation(rules, detectors, list(logs.values()), list(scores), dict(settings or {}))
