"""Match one detector's alarms on one log against its ground-truth events.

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
6. **Blind time** (when the detector's undecided spans are given, see
   :mod:`mowerwatch.evaluation.blind`): the part of the fault-free time in which the
   detector could not decide, split by mode like the fault-free time.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from mowerwatch.alarms import AlarmInterval
from mowerwatch.evaluation.spans import (
    Span,
    complement_spans,
    in_spans,
    intersect_length,
    intersect_spans,
    spans_length,
    union_spans,
)
from mowerwatch.truth import TruthEvent

NS_PER_S = 1_000_000_000
NS_PER_H = 3600 * NS_PER_S
MODES: tuple[str, ...] = ("standing", "driving")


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
    ``alarm_fault``: label of that onset (for the combined decision: the isolation's class,
    named ``window_s`` after the onset). ``label_delay_ns``: same for the earliest onset
    with the event's own label (None when no such onset). ``label_refined_delay_ns``: when
    the isolation named the first onset's class - event start (None: not refined, or a
    detector's own alarm).
    """

    event: TruthEvent
    delay_ns: int | None
    alarm_fault: str | None
    label_delay_ns: int | None
    alarm_active_at_start: bool
    label_refined_delay_ns: int | None = None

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
    blind_ns: int | None = None
    """Fault-free time in which the detector could not decide, ns (None: not known)."""
    blind_ns_by_mode: dict[str, int] = field(default_factory=dict)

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
        label_refined_delay_ns=(
            None
            if first is None or first.label_refined_at_ns is None
            else first.label_refined_at_ns - event.start_ns
        ),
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
    blind: Sequence[Span] | None = None,
) -> LogScore:
    """Score one detector's alarm intervals on one log spanning ``[t_start_ns, t_end_ns]``.

    ``driving``: intervals (ns) in which the mower was commanded to move; when given,
    fault-free time and false alarms are split into ``driving`` and ``standing``.
    ``blind``: spans (ns) in which the detector could not decide (rule 6); when given, the
    score holds the blind part of the fault-free time.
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
        if in_spans(ep.start_ns, windows):
            continue
        mode = ""
        if driving is not None:
            mode = "driving" if in_spans(ep.start_ns, drive_spans) else "standing"
        false_alarms.append(FalseAlarm(ep.start_ns, ep.end_ns, ep.faults, mode))
    alarm_spans = union_spans(((a.start_ns, a.end_ns) for a in alarms), t_start_ns, t_end_ns)
    fault_free = complement_spans(windows, t_start_ns, t_end_ns)
    on_ff = intersect_spans(alarm_spans, fault_free)
    on_ns = spans_length(on_ff)
    on_by_mode: dict[str, int] = {}
    if driving is not None:
        on_drive = intersect_length(on_ff, drive_spans)
        on_by_mode = {"standing": on_ns - on_drive, "driving": on_drive}
    blind_ns: int | None = None
    blind_by_mode: dict[str, int] = {}
    if blind is not None:
        blind_ff = intersect_spans(union_spans(blind, t_start_ns, t_end_ns), fault_free)
        blind_ns = spans_length(blind_ff)
        if driving is not None:
            blind_drive = intersect_length(blind_ff, drive_spans)
            blind_by_mode = {"standing": blind_ns - blind_drive, "driving": blind_drive}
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
        blind_ns=blind_ns,
        blind_ns_by_mode=blind_by_mode,
    )
