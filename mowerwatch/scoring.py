"""Score alarm intervals against ground-truth events: detections, delays, false alarms.

Pure functions, no I/O. The matching rule (documented for users in ``docs/evaluation.md``):

1. **Event window.** Event ``e`` owns the window
   ``[e.start_ns - tolerance_before_ns, e.end_ns + grace_ns]`` (defaults 0.1 s and 1 s),
   clipped to the log span.
2. **Detection** uses raw alarm onsets (each :class:`~mowerwatch.alarms.AlarmInterval`
   start; a label change inside an alarm is a new onset). ``e`` is *detected* by the earliest
   onset inside its window, whatever its label; it is *label-correct* when some onset inside
   the window carries ``e.kind`` (``external_force`` never matches).
   An alarm that began before the window and is still on does not detect ``e`` (it is flagged
   as ``alarm_active_at_start``). One onset may detect every event whose window holds it.
3. **Delay** = onset - ``e.start_ns``, signed (not clipped): it lies in
   ``[-tolerance_before_ns, e.end_ns - e.start_ns + grace_ns]``.
4. **Alarm episodes.** Alarm intervals separated by less than ``merge_gap_ns`` (default
   0.5 s) merge into one episode. An episode whose *onset* lies in no event window is one
   **false alarm** (so an alarm that starts in fault-free time and runs into an event is a
   false alarm too, and chatter counts once).
5. **Fault-free time** = the log span minus the union of event windows. When the driving
   intervals are known, fault-free time and false alarms are split into ``driving`` and
   ``standing`` (by the false alarm's onset). False alarms per hour = false alarms /
   fault-free hours (None when there is no fault-free time).

Aggregation sums counts and pools delays over logs; a case is ``<kind>/<mode>``.

Threshold scaling for a target false-alarm rate (``tune_threshold_scale``): a detector's
*ratio* at an instant is the largest ``statistic / threshold`` over its statistics; at scale
``s >= 1`` it alarms where it alarmed originally *and* ratio > ``s``. The smallest grid scale
from which on every larger grid scale meets the target on fault-free data is chosen, then
refined by bisection towards the grid point below it.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mowerwatch.alarms import AlarmInterval, intervals_from_codes
from mowerwatch.detectors.base import DetectorOutput
from mowerwatch.signals import F64Array, I8Array, I64Array
from mowerwatch.truth import TruthEvent

NS_PER_S = 1_000_000_000
NS_PER_H = 3600 * NS_PER_S
MODES: tuple[str, ...] = ("standing", "driving")
EVALUATION_SCHEMA_VERSION = 1
COMBINED = "combined"
"""Name under which the engine's combined decision is scored."""

Span = tuple[int, int]


@dataclass(frozen=True)
class MatchRules:
    """Parameters of the matching rule, ns."""

    merge_gap_ns: int = 500_000_000
    tolerance_before_ns: int = 100_000_000
    grace_ns: int = 1_000_000_000

    def to_dict(self) -> dict[str, float]:
        """JSON form, seconds."""
        return {
            "merge_gap_s": self.merge_gap_ns / NS_PER_S,
            "tolerance_before_s": self.tolerance_before_ns / NS_PER_S,
            "grace_s": self.grace_ns / NS_PER_S,
        }


@dataclass(frozen=True)
class AlarmEpisode:
    """Alarm intervals merged across gaps shorter than ``merge_gap_ns``; ``faults`` lists
    the labels in onset order (duplicates removed)."""

    start_ns: int
    end_ns: int
    faults: tuple[str, ...]


@dataclass(frozen=True)
class EventMatch:
    """How one truth event fared against one detector's alarms.

    ``delay_ns``: earliest onset in the window - event start (None when missed).
    ``alarm_fault``: label of that onset. ``label_delay_ns``: same for the earliest onset
    with the event's own label (None when no such onset).
    """

    event: TruthEvent
    delay_ns: int | None
    alarm_fault: str | None
    label_delay_ns: int | None
    alarm_active_at_start: bool

    @property
    def detected(self) -> bool:
        """Some alarm started inside the event window."""
        return self.delay_ns is not None

    @property
    def label_correct(self) -> bool:
        """An alarm with the event's own label started inside the event window."""
        return self.label_delay_ns is not None

    @property
    def case(self) -> str:
        """``<kind>/<mode>``, e.g. ``lift_front/driving``."""
        return case_name(self.event)


@dataclass(frozen=True)
class FalseAlarm:
    """An alarm episode whose onset lies in fault-free time; ``mode`` at the onset
    (``driving``/``standing``, or ``""`` when the motion is unknown)."""

    start_ns: int
    end_ns: int
    faults: tuple[str, ...]
    mode: str


@dataclass(frozen=True)
class LogScore:
    """One detector scored on one log.

    ``fault_free_ns_by_mode``: fault-free time split by mode; empty when the motion is
    unknown. ``n_episodes``: merged alarm episodes, true and false.
    """

    log: str
    detector: str
    t_start_ns: int
    t_end_ns: int
    fault_free_ns: int
    fault_free_ns_by_mode: dict[str, int]
    matches: list[EventMatch]
    false_alarms: list[FalseAlarm]
    n_episodes: int
    alarm_on_ns: int = 0
    """Time the detector alarmed during fault-free time, ns (a latched or chattering alarm
    raises few false alarms but is on most of the time)."""
    alarm_on_ns_by_mode: dict[str, int] = field(default_factory=dict)

    @property
    def duration_ns(self) -> int:
        """Log span, ns."""
        return self.t_end_ns - self.t_start_ns


def case_name(event: TruthEvent) -> str:
    """``<kind>/<mode>`` of an event."""
    return f"{event.kind}/{event.mode}"


def merge_alarms(alarms: Sequence[AlarmInterval], merge_gap_ns: int) -> list[AlarmEpisode]:
    """Merge alarm intervals (any order) whose gap to the previous one is < ``merge_gap_ns``."""
    out: list[AlarmEpisode] = []
    cur_start = cur_end = 0
    cur_faults: list[str] = []
    for a in sorted(alarms, key=lambda a: (a.start_ns, a.end_ns)):
        if cur_faults and a.start_ns - cur_end < merge_gap_ns:
            cur_end = max(cur_end, a.end_ns)
            if a.fault not in cur_faults:
                cur_faults.append(a.fault)
            continue
        if cur_faults:
            out.append(AlarmEpisode(cur_start, cur_end, tuple(cur_faults)))
        cur_start, cur_end, cur_faults = a.start_ns, a.end_ns, [a.fault]
    if cur_faults:
        out.append(AlarmEpisode(cur_start, cur_end, tuple(cur_faults)))
    return out


def event_window(event: TruthEvent, rules: MatchRules) -> Span:
    """``[start - tolerance_before, end + grace]`` of an event, ns (not clipped)."""
    return event.start_ns - rules.tolerance_before_ns, event.end_ns + rules.grace_ns


def union_spans(spans: Iterable[Span], lo: int, hi: int) -> list[Span]:
    """Disjoint, sorted union of spans clipped to ``[lo, hi]`` (empty ones dropped)."""
    clipped = sorted((max(a, lo), min(b, hi)) for a, b in spans)
    out: list[Span] = []
    for a, b in clipped:
        if b <= a:
            continue
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


def spans_length(spans: Iterable[Span]) -> int:
    """Total length of disjoint spans, ns."""
    return sum(b - a for a, b in spans)


def intersect_length(a: Sequence[Span], b: Sequence[Span]) -> int:
    """Length of the intersection of two disjoint sorted span lists, ns."""
    i = j = total = 0
    while i < len(a) and j < len(b):
        lo, hi = max(a[i][0], b[j][0]), min(a[i][1], b[j][1])
        if hi > lo:
            total += hi - lo
        if a[i][1] < b[j][1]:
            i += 1
        else:
            j += 1
    return total


def intersect_spans(a: Sequence[Span], b: Sequence[Span]) -> list[Span]:
    """Intersection of two disjoint sorted span lists (disjoint, sorted)."""
    out: list[Span] = []
    i = j = 0
    while i < len(a) and j < len(b):
        lo, hi = max(a[i][0], b[j][0]), min(a[i][1], b[j][1])
        if hi > lo:
            out.append((lo, hi))
        if a[i][1] < b[j][1]:
            i += 1
        else:
            j += 1
    return out


def complement_spans(spans: Sequence[Span], lo: int, hi: int) -> list[Span]:
    """``[lo, hi]`` minus disjoint sorted spans inside it."""
    out: list[Span] = []
    cur = lo
    for a, b in spans:
        if a > cur:
            out.append((cur, a))
        cur = max(cur, b)
    if cur < hi:
        out.append((cur, hi))
    return out


def _in_spans(t_ns: int, spans: Sequence[Span]) -> bool:
    return any(a <= t_ns <= b for a, b in spans)


def match_event(
    event: TruthEvent, alarms: Sequence[AlarmInterval], rules: MatchRules
) -> EventMatch:
    """Score one event against raw alarm intervals (rules 1-3 of the module doc)."""
    lo, hi = event_window(event, rules)
    inside = sorted((a for a in alarms if lo <= a.start_ns <= hi), key=lambda a: a.start_ns)
    first = inside[0] if inside else None
    own = next((a for a in inside if a.fault == event.kind), None)
    active = any(a.start_ns < lo < a.end_ns for a in alarms)
    return EventMatch(
        event=event,
        delay_ns=None if first is None else first.start_ns - event.start_ns,
        alarm_fault=None if first is None else first.fault,
        label_delay_ns=None if own is None else own.start_ns - event.start_ns,
        alarm_active_at_start=active,
    )


def score_log(
    alarms: Sequence[AlarmInterval],
    events: Sequence[TruthEvent],
    t_start_ns: int,
    t_end_ns: int,
    *,
    rules: MatchRules = MatchRules(),
    driving: Sequence[Span] | None = None,
    log: str = "",
    detector: str = "",
) -> LogScore:
    """Score one detector's alarm intervals on one log spanning ``[t_start_ns, t_end_ns]``.

    ``driving``: intervals (ns) in which the mower was commanded to move; when given,
    fault-free time and false alarms are split into ``driving`` and ``standing``.
    """
    if t_end_ns < t_start_ns:
        raise ValueError(f"log ends ({t_end_ns}) before it starts ({t_start_ns})")
    windows = union_spans((event_window(e, rules) for e in events), t_start_ns, t_end_ns)
    span_ns = t_end_ns - t_start_ns
    fault_free_ns = span_ns - spans_length(windows)
    by_mode: dict[str, int] = {}
    drive_spans: list[Span] = []
    if driving is not None:
        drive_spans = union_spans(driving, t_start_ns, t_end_ns)
        drive_ns = spans_length(drive_spans) - intersect_length(drive_spans, windows)
        by_mode = {"standing": fault_free_ns - drive_ns, "driving": drive_ns}
    matches = [match_event(e, alarms, rules) for e in sorted(events, key=lambda e: e.start_ns)]
    episodes = merge_alarms(alarms, rules.merge_gap_ns)
    false_alarms: list[FalseAlarm] = []
    for ep in episodes:
        if _in_spans(ep.start_ns, windows):
            continue
        mode = ""
        if driving is not None:
            mode = "driving" if _in_spans(ep.start_ns, drive_spans) else "standing"
        false_alarms.append(FalseAlarm(ep.start_ns, ep.end_ns, ep.faults, mode))
    alarm_spans = union_spans(((a.start_ns, a.end_ns) for a in alarms), t_start_ns, t_end_ns)
    on_ff = intersect_spans(alarm_spans, complement_spans(windows, t_start_ns, t_end_ns))
    on_ns = spans_length(on_ff)
    on_by_mode: dict[str, int] = {}
    if driving is not None:
        on_drive = intersect_length(on_ff, drive_spans)
        on_by_mode = {"standing": on_ns - on_drive, "driving": on_drive}
    return LogScore(
        log=log,
        detector=detector,
        t_start_ns=t_start_ns,
        t_end_ns=t_end_ns,
        fault_free_ns=fault_free_ns,
        fault_free_ns_by_mode=by_mode,
        matches=matches,
        false_alarms=false_alarms,
        n_episodes=len(episodes),
        alarm_on_ns=on_ns,
        alarm_on_ns_by_mode=on_by_mode,
    )


def driving_spans(
    t_ns: I64Array, moving: Sequence[bool] | np.ndarray, t_end_ns: int | None = None
) -> list[Span]:
    """Intervals where a level series ``moving`` (held from each sample to the next) is True.

    The last run ends at ``t_end_ns`` (default: the last sample time).
    """
    t = np.asarray(t_ns, dtype=np.int64)
    m = np.asarray(moving, dtype=bool)
    if t.shape[0] == 0:
        return []
    end = int(t[-1]) if t_end_ns is None else t_end_ns
    edges = np.flatnonzero(np.diff(np.concatenate([[False], m, [False]]).astype(np.int8)))
    starts, stops = edges[0::2], edges[1::2]
    t_ext = np.concatenate([t, [end]])
    return [(int(t_ext[a]), int(t_ext[b])) for a, b in zip(starts, stops, strict=True)]


# --------------------------------------------------------------------------- aggregation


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
    active_at_start: int = 0
    delays_ns: list[int] = field(default_factory=list)
    label_delays_ns: list[int] = field(default_factory=list)
    false_alarms: int = 0
    fault_free_ns: int = 0
    alarm_on_ns: int = 0
    fa_scope: str = "all"
    sides: dict[str, list[int]] = field(default_factory=dict)
    """side -> [n_events, detected, label_correct] (lift_side and other sided events)."""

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

    def add_match(self, m: EventMatch) -> None:
        """Count one event."""
        self.n_events += 1
        self.detected += m.detected
        self.label_correct += m.label_correct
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
            "delay_median_s": d["median"],
            "delay_p90_s": d["p90"],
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
            "fa_scope": self.fa_scope,
            "sides": {
                s: {"n_events": r[0], "detected": r[1], "label_correct": r[2]}
                for s, r in sorted(self.sides.items())
            },
        }


def _ratio(num: int, den: int) -> float | None:
    return round(num / den, 6) if den else None


def delay_stats_s(delays_ns: Sequence[int]) -> dict[str, float | None]:
    """Median, 90th percentile (linear interpolation) and max of delays, s (None if empty)."""
    if not delays_ns:
        return {"median": None, "p90": None, "max": None}
    d = np.asarray(delays_ns, dtype=np.float64) / NS_PER_S
    return {
        "median": round(float(np.median(d)), 6),
        "p90": round(float(np.percentile(d, 90)), 6),
        "max": round(float(d.max()), 6),
    }


@dataclass
class DetectorSummary:
    """One detector over all logs: ``all`` (every event, every false alarm) and per case."""

    detector: str
    all: CaseStats
    cases: dict[str, CaseStats]

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {
            "detector": self.detector,
            "all": self.all.to_dict(),
            "cases": {c: s.to_dict() for c, s in sorted(self.cases.items())},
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
        for cs in summary.cases.values():
            if cs.fa_scope == "all":
                cs.false_alarms = summary.all.false_alarms
                cs.fault_free_ns = summary.all.fault_free_ns
                cs.alarm_on_ns = summary.all.alarm_on_ns
            else:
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


# --------------------------------------------------------------------------- rendering


def _fmt(x: float | None, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)


def table_rows(ev: Evaluation) -> list[list[str]]:
    """Rows (as text) of the summary table: one per detector and case, then ``all``."""
    rows: list[list[str]] = []
    for name, summary in ev.detectors.items():
        for cs in [*(summary.cases[c] for c in sorted(summary.cases)), summary.all]:
            d = cs.to_dict()
            sides = " ".join(
                f"{s[:1].upper()}{v['detected']}/{v['n_events']}" for s, v in d["sides"].items()
            )
            rows.append(
                [
                    name,
                    cs.case + (f" ({sides})" if sides else ""),
                    str(cs.n_events),
                    str(cs.detected),
                    str(cs.missed),
                    str(cs.label_correct),
                    _fmt(d["delay_median_s"]),
                    _fmt(d["delay_p90_s"]),
                    _fmt(d["delay_max_s"]),
                    str(cs.false_alarms),
                    _fmt(cs.fault_free_h, ".3f"),
                    _fmt(cs.false_alarms_per_h, ".1f"),
                    _fmt(
                        None if cs.alarm_on_fraction is None else 100 * cs.alarm_on_fraction, ".1f"
                    ),
                ]
            )
    return rows


TABLE_HEADER: tuple[str, ...] = (
    "detector",
    "case",
    "events",
    "detected",
    "missed",
    "label ok",
    "delay med s",
    "delay p90 s",
    "delay max s",
    "false al.",
    "fault-free h",
    "FA/h",
    "on %",
)


def evaluation_markdown(ev: Evaluation) -> str:
    """The summary table as GitHub markdown."""
    lines = ["| " + " | ".join(TABLE_HEADER) + " |", "|" + "---|" * len(TABLE_HEADER)]
    lines += ["| " + " | ".join(r) + " |" for r in table_rows(ev)]
    return "\n".join(lines) + "\n"


RICH_HEADER: tuple[str, ...] = (
    "case",
    "n",
    "det",
    "miss",
    "label",
    "med s",
    "p90 s",
    "max s",
    "FA",
    "ff h",
    "FA/h",
    "on %",
)
"""Short column names of the terminal table (same columns as :data:`TABLE_HEADER` minus
the detector, which heads each block)."""


def evaluation_table(ev: Evaluation, title: str = "") -> Any:
    """The summary table as a compact :class:`rich.table.Table`: a heading row per detector,
    then its cases and ``all``. Delays: median / 90th percentile / max of detected events, s;
    FA = false alarms, ff h = fault-free hours in the row's mode, on % = share of that time
    the detector alarmed."""
    from rich import box
    from rich.table import Table
    from rich.text import Text

    table = Table(title=title or None, box=box.SIMPLE_HEAD, padding=(0, 1), pad_edge=False)
    for i, h in enumerate(RICH_HEADER):
        table.add_column(h, justify="left" if i == 0 else "right", no_wrap=i == 0)
    prev = None
    for row in table_rows(ev):
        if row[0] != prev:
            table.add_row(Text(row[0], style="bold"), *([""] * (len(RICH_HEADER) - 1)))
            prev = row[0]
        table.add_row(Text("  " + row[1]), *row[2:])
    return table


# --------------------------------------------------------------------------- threshold scale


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
