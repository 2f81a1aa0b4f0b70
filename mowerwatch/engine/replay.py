"""The replay engine: source -> order checks -> time-ordered batches -> detectors -> sink.

Rules (documented in the README, tested in tests/engine/):

* **Sample time** is the source's ``t_ns`` (header stamp where set, else log time).
* **Order checks, per group.** A row whose time equals the last accepted time of its group
  is rejected as ``duplicate``; one whose time is earlier is rejected as ``out_of_order``.
  A step larger than ``gap_factor`` times the group's nominal period (median of its first
  intervals) is counted as a ``gap``; the row is kept. Every rejection and gap is counted,
  shown in the recording (``/streams/<group>/issues``) and reported.
* **Merge.** Groups are merged on a watermark: all rows with ``t <= W`` are released,
  ``W = max(min_g last_g, read_upto - max_lag_ns)``, the minimum taken once every group the
  source declares has been seen, where
  ``read_upto`` is the log time up to which the source has delivered everything. A silent
  group (e.g. a command topic that only publishes while driving) thus holds the others back
  by at most ``max_lag_ns``; sample stamps are assumed to lag their log time by less than
  that. A row that arrives at or before an already released watermark is rejected as
  ``late``.
* **Batches** are contiguous time windows ``(t_start, t_end]`` holding every released row of
  every group; detectors must not depend on where they are cut (tested per detector).
* **Combined decision**: alarming while any detector with ``in_combined`` alarms. One
  alarming detector leads and gives the label (its own current one): at the start of an
  episode, or when the lead clears, the first alarming detector in priority order
  (:data:`mowerwatch.detectors.PRIORITY`) with a specific label (not ``external_force``),
  else the first alarming one; a lead saying only ``external_force`` gives way to a
  specific one. A label change splits the interval.
"""

from __future__ import annotations

import hashlib
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mowerwatch.alarms import AlarmInterval, IntervalTracker
from mowerwatch.detectors.base import Detector, DetectorOutput
from mowerwatch.signals import (
    FAULT_CODES,
    GROUP_FIELDS,
    Batch,
    Fault,
    Group,
    GroupChunk,
    I8Array,
    I64Array,
)
from mowerwatch.sinks.base import DetectorInfo, Sink, StreamIssues
from mowerwatch.sources.base import RawChunk, Source, TopicStats
from mowerwatch.truth import TruthEvent

GROUP_ORDER: tuple[Group, ...] = (Group.CMD, Group.WHEELS, Group.IMU)
"""Tie order of groups at equal timestamps (see :class:`~mowerwatch.signals.Batch`)."""

GAP_FACTOR = 5.0
"""A step between accepted rows larger than this many nominal periods is a gap."""

_EXTERNAL = FAULT_CODES.index(Fault.EXTERNAL_FORCE.value)
_PERIOD_SAMPLES = 32


@dataclass
class StreamCounts:
    """What happened to the rows of one group.

    ``received`` = ``accepted`` + sum(``rejected``); ``gaps`` counts kept rows that follow a
    gap; ``largest_gap_s`` is the largest step between accepted rows, s.
    """

    group: str
    topics: tuple[str, ...]
    received: int = 0
    accepted: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    gaps: int = 0
    largest_gap_s: float = 0.0
    nominal_period_s: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """The report.json form."""
        return {
            "group": self.group,
            "topics": list(self.topics),
            "received": self.received,
            "accepted": self.accepted,
            "rejected": dict(sorted(self.rejected.items())),
            "gaps": self.gaps,
            "largest_gap_s": round(self.largest_gap_s, 6),
            "nominal_rate_hz": (
                round(1.0 / self.nominal_period_s, 3) if self.nominal_period_s else None
            ),
        }


@dataclass
class ReplayResult:
    """Everything a replay produced apart from what went to the sink."""

    source_name: str
    profile_name: str
    t_start_ns: int | None
    t_end_ns: int | None
    streams: dict[Group, StreamCounts]
    topic_stats: list[TopicStats]
    detectors: dict[str, Detector]
    detector_alarms: dict[str, list[AlarmInterval]]
    alarms: list[AlarmInterval]
    skipped: dict[str, str]
    warnings: list[str]
    truth: list[TruthEvent]
    n_batches: int = 0


class _GroupState:
    """Order checking and release buffer of one group."""

    def __init__(self, group: Group, topics: tuple[str, ...]) -> None:
        self.group = group
        self.counts = StreamCounts(group.value, topics)
        self.first_t: int | None = None
        self.last_t: int | None = None
        self._t: list[I64Array] = []
        self._v: list[np.ndarray] = []
        self._period_probe: list[int] = []
        self.period_ns: int | None = None
        self.buffered = 0

    def push(self, chunk: RawChunk, released_ns: int | None) -> dict[str, I64Array]:
        """Check order of a raw chunk, buffer accepted rows; return rejected times by kind."""
        t = chunk.t_ns.astype(np.int64, copy=False)
        n = int(t.shape[0])
        self.counts.received += n
        if n == 0:
            return {}
        start = np.iinfo(np.int64).min if self.last_t is None else self.last_t
        prev_max = np.maximum.accumulate(np.concatenate([[start], t[:-1]]))
        dup = t == prev_max
        ooo = t < prev_max
        ok = ~(dup | ooo)
        late = np.zeros(n, dtype=bool)
        if released_ns is not None:
            late = ok & (t <= released_ns)
            ok &= ~late
        issues: dict[str, I64Array] = {}
        for kind, mask in (("duplicate", dup), ("out_of_order", ooo), ("late", late)):
            k = int(mask.sum())
            if k:
                self.counts.rejected[kind] += k
                issues[kind] = t[mask]
        t_ok = t[ok]
        if t_ok.shape[0]:
            v_ok = chunk.values[ok]
            gaps = self._gaps(t_ok)
            if gaps.shape[0]:
                issues["gap"] = gaps
            if self.first_t is None:
                self.first_t = int(t_ok[0])
            self.last_t = int(t_ok[-1])
            self._t.append(t_ok)
            self._v.append(v_ok)
            self.buffered += int(t_ok.shape[0])
            self.counts.accepted += int(t_ok.shape[0])
        return issues

    def _gaps(self, t_ok: I64Array) -> I64Array:
        prev = np.concatenate([[self.last_t if self.last_t is not None else t_ok[0]], t_ok[:-1]])
        dt = t_ok - prev
        if self.period_ns is None:
            self._period_probe.extend(int(x) for x in dt[dt > 0][:_PERIOD_SAMPLES])
            if len(self._period_probe) >= _PERIOD_SAMPLES:
                self.period_ns = int(np.median(self._period_probe))
                self.counts.nominal_period_s = self.period_ns * 1e-9
        if dt.shape[0]:
            self.counts.largest_gap_s = max(self.counts.largest_gap_s, float(dt.max()) * 1e-9)
        if self.period_ns is None:
            return np.empty(0, dtype=np.int64)
        is_gap = dt > GAP_FACTOR * self.period_ns
        self.counts.gaps += int(is_gap.sum())
        gaps: I64Array = t_ok[is_gap]
        return gaps

    def release(self, upto_ns: int) -> GroupChunk:
        """Take every buffered row with t <= upto_ns."""
        if not self._t:
            return GroupChunk.empty(self.group)
        t = np.concatenate(self._t) if len(self._t) > 1 else self._t[0]
        v = np.concatenate(self._v) if len(self._v) > 1 else self._v[0]
        cut = int(np.searchsorted(t, upto_ns, side="right"))
        out = GroupChunk(self.group, t[:cut], v[:cut])
        if cut < t.shape[0]:
            self._t, self._v = [t[cut:]], [v[cut:]]
        else:
            self._t, self._v = [], []
        self.buffered = int(t.shape[0]) - cut
        return out


class _Combiner:
    """Combined decision of all detectors, evaluated at their change points only.

    While any detector alarms, one of them *leads* and the combined label is the lead's own
    current label (so a detector that refines its label mid-episode is followed). The lead
    is chosen when the episode starts, or when the lead clears while others still alarm:
    the first alarming detector in priority order with a specific label (not
    ``external_force``), else the first alarming one. A lead that only says
    ``external_force`` gives way to a specific one as soon as one alarms. A detector that
    starts alarming later does not take the lead from one that still alarms.
    """

    def __init__(self, names: Sequence[str]) -> None:
        self._names = list(names)
        self._codes = dict.fromkeys(self._names, 0)
        self._lead: str | None = None
        self.code = 0
        self.tracker = IntervalTracker()

    def update(self, outputs: dict[str, DetectorOutput]) -> tuple[I64Array, I8Array]:
        """Feed one batch of outputs; return the combined level's change points."""
        events: list[tuple[int, int, str, int]] = []
        for order, name in enumerate(self._names):
            out = outputs.get(name)
            if out is None or not len(out):
                continue
            codes = out.fault_code
            prev = np.concatenate([[self._codes[name]], codes[:-1]])
            for i in np.flatnonzero(codes != prev):
                events.append((int(out.t_ns[i]), order, name, int(codes[i])))
        events.sort()
        ts: list[int] = []
        cs: list[int] = []
        for k, (t, _, name, code) in enumerate(events):
            self._codes[name] = code
            if k + 1 < len(events) and events[k + 1][0] == t:
                continue  # decide once all changes at this instant are in
            combined = self._decide()
            if combined != self.code:
                ts.append(t)
                cs.append(combined)
                self.code = combined
        t_arr = np.asarray(ts, dtype=np.int64)
        c_arr = np.asarray(cs, dtype=np.int8)
        self.tracker.update(t_arr, c_arr)
        return t_arr, c_arr

    def _decide(self) -> int:
        active = [n for n in self._names if self._codes[n]]
        if not active:
            self._lead = None
            return 0
        specific = [n for n in active if self._codes[n] != _EXTERNAL]
        lead = self._lead
        if lead not in active or (self._codes[lead] == _EXTERNAL and specific):
            lead = specific[0] if specific else active[0]
        self._lead = lead
        return self._codes[lead]


def missing_inputs(
    detector_cls: type[Detector], available: dict[Group, tuple[str, ...]]
) -> list[str]:
    """``group.field`` names a detector requires that the source does not provide."""
    return [
        f"{g.value}.{f}"
        for g, fields in detector_cls.requires.items()
        for f in fields
        if f not in available.get(g, ())
    ]


def detector_info(det: Detector, probe: DetectorOutput | None = None) -> DetectorInfo:
    """Static description of a detector for the sink (names from a probe output)."""
    residuals = det.residual_names
    statistics = det.statistic_names
    if probe is not None:
        residuals = residuals or tuple(probe.residuals)
        statistics = statistics or tuple(probe.statistics)
    return DetectorInfo(det.name, det.title, residuals, statistics)


def _probe_names(det: Detector) -> DetectorOutput:
    """Run a detector on an empty batch to learn its output names, then reset it."""
    out = det.update(Batch(0, 0, {g: GroupChunk.empty(g) for g in GROUP_FIELDS}))
    det.reset()
    return out


def replay(
    source: Source,
    detectors: Sequence[Detector],
    sink: Sink | None = None,
    *,
    properties: dict[str, str] | None = None,
    skipped: dict[str, str] | None = None,
    max_lag_ns: int = 1_000_000_000,
    batch_ns: int = 10_000_000_000,
    batch_rows: int = 16_384,
    progress: Callable[[int], None] | None = None,
    on_batch: Callable[[Batch], None] | None = None,
) -> ReplayResult:
    """Replay a source through detectors into a sink; return counts and alarm intervals.

    ``batch_ns``/``batch_rows``: a batch is released once the watermark has advanced by
    ``batch_ns`` of log time or ``batch_rows`` rows are buffered (small values give a live
    viewer fresher data; results do not depend on them). ``progress`` is called with the
    newest sample time, ns.
    """
    skipped = dict(skipped or {})
    topics = getattr(source, "group_topics", {})
    states = {g: _GroupState(g, tuple(topics.get(g, ()))) for g in GROUP_FIELDS}
    names = [d.name for d in detectors]
    trackers = {d.name: IntervalTracker() for d in detectors}
    combiner = _Combiner([d.name for d in detectors if d.in_combined])
    infos = [detector_info(d, _probe_names(d)) for d in detectors]
    warnings: list[str] = []
    if sink is not None:
        sink.begin(properties or {}, dict(source.available), infos)
        texts = [f"detector {n} skipped: {why}" for n, why in skipped.items()]
        if texts:
            sink.log_events([0] * len(texts), texts, ["WARN"] * len(texts))

    released: int | None = None
    n_batches = 0

    def emit(upto: int) -> None:
        nonlocal released, n_batches
        start = released if released is not None else upto
        groups = {g: states[g].release(upto) for g in GROUP_FIELDS}
        if released is None:
            firsts = [int(c.t_ns[0]) for c in groups.values() if len(c)]
            start = (min(firsts) - 1) if firsts else upto
        batch = Batch(start, upto, groups)
        released = upto
        n_batches += 1
        if on_batch is not None:
            on_batch(batch)
        if sink is not None:
            for g in GROUP_ORDER:
                if len(groups[g]):
                    sink.log_inputs(groups[g])
        outputs: dict[str, DetectorOutput] = {}
        for det in detectors:
            out = det.update(batch)
            outputs[det.name] = out
            if len(out):
                trackers[det.name].update(out.t_ns, out.fault_code)
                if sink is not None:
                    sink.log_detector(det.name, out)
        t_c, c_c = combiner.update(outputs)
        if sink is not None and t_c.shape[0]:
            sink.log_combined(t_c, c_c)
            sink.log_events(
                [int(t) for t in t_c],
                [f"ALARM {FAULT_CODES[int(c)]}" if c else "alarm cleared" for c in c_c],
                ["WARN" if c else "INFO" for c in c_c],
            )

    read_upto: int | None = None
    declared = set(source.available)
    for chunk in source.chunks():
        if chunk.read_upto_ns is not None:
            read_upto = chunk.read_upto_ns
        st = states[chunk.group]
        issues = st.push(chunk, released)
        if sink is not None:
            for kind, t_bad in issues.items():
                sink.log_issues(StreamIssues(chunk.group, kind, t_bad))
        watermark = _watermark(states, declared, read_upto, max_lag_ns)
        if watermark is None:
            continue
        buffered = sum(s.buffered for s in states.values())
        firsts = [s.first_t for s in states.values() if s.first_t is not None]
        ref = released if released is not None else min(firsts)
        if (watermark - ref >= batch_ns or buffered >= batch_rows) and (
            released is None or watermark > released
        ):
            emit(watermark)
            if progress is not None:
                progress(watermark)
    lasts = [s.last_t for s in states.values() if s.last_t is not None]
    if lasts and (released is None or max(lasts) > released):
        emit(max(lasts))
    if progress is not None and lasts:
        progress(max(lasts))

    t_end = max(lasts) if lasts else None
    firsts = [s.first_t for s in states.values() if s.first_t is not None]
    t_start = min(firsts) if firsts else None
    detector_alarms = {n: trackers[n].finish(t_end) for n in names}
    alarms = combiner.tracker.finish(t_end)
    warnings.extend(source.warnings())
    truth = list(source.truth)
    if sink is not None:
        if warnings:
            t0 = t_start or 0
            sink.log_events([t0] * len(warnings), warnings, ["WARN"] * len(warnings))
        if truth:
            sink.log_truth(truth)
        sink.close()
    return ReplayResult(
        source_name=source.name,
        profile_name=source.profile_name,
        t_start_ns=t_start,
        t_end_ns=t_end,
        streams={g: s.counts for g, s in states.items() if s.counts.received},
        topic_stats=source.topic_stats(),
        detectors={d.name: d for d in detectors},
        detector_alarms=detector_alarms,
        alarms=alarms,
        skipped=skipped,
        warnings=warnings,
        truth=truth,
        n_batches=n_batches,
    )


def _watermark(
    states: dict[Group, _GroupState], declared: set[Group], read_upto: int | None, max_lag_ns: int
) -> int | None:
    """Time up to which every group is complete (see the module docstring), or None.

    The per-group minimum only counts once every group the source declares has been seen:
    an unseen group could still deliver earlier rows.
    """
    candidates = []
    seen = {g for g, s in states.items() if s.last_t is not None}
    if seen and declared <= seen:
        candidates.append(min(s.last_t for s in states.values() if s.last_t is not None))
    if read_upto is not None:
        candidates.append(read_upto - max_lag_ns)
    return max(candidates) if candidates else None


def file_sha256(path: Path) -> str:
    """sha256 of a log: the file itself, or for a bag folder, its files in name order."""
    h = hashlib.sha256()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for f in files:
        with f.open("rb") as fh:
            while block := fh.read(1 << 20):
                h.update(block)
    return h.hexdigest()


def collect(source: Source, *, max_lag_ns: int = 1_000_000_000) -> dict[Group, GroupChunk]:
    """Read a whole source into one ordered chunk per group (for calibration; not streaming)."""
    parts: dict[Group, list[GroupChunk]] = {g: [] for g in GROUP_FIELDS}

    def keep(batch: Batch) -> None:
        for g in GROUP_FIELDS:
            if len(batch[g]):
                parts[g].append(batch[g])

    replay(source, [], None, max_lag_ns=max_lag_ns, on_batch=keep)
    out: dict[Group, GroupChunk] = {}
    for g, ps in parts.items():
        t = np.concatenate([p.t_ns for p in ps]) if ps else np.empty(0, dtype=np.int64)
        v = np.concatenate([p.values for p in ps]) if ps else GroupChunk.empty(g).values
        out[g] = GroupChunk(g, t, v)
    return out
