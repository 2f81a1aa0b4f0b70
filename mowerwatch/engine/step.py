"""Stepping detectors over released batches: trackers, the combined decision, the sink.

**Combined decision: decide, then isolate.** The combined level alarms while any detector
with ``in_combined`` alarms: the stop never waits for a label, the onset is the earliest
detector's. The fast decision's label is the leading detector's: at the start of an
episode, or when the lead clears while others still alarm, the first alarming detector in
priority order (:data:`mowerwatch.detectors.PRIORITY`) with a specific label (not
``external_force``), else the first alarming one; a lead saying only ``external_force``
gives way to a specific one. A change of that label splits the combined alarm into
intervals exactly as before the isolation step existed, so onsets (detection, delays,
false alarms) do not depend on it.

The isolation step (:mod:`mowerwatch.engine.isolation`) then names the class of each
interval once, ``window_s`` (0.2 s) after its onset, from the signed evidence around it:
the level switches from the fast label to that class at the isolation time and keeps it
until the interval ends; the interval's ``fault`` is the class, ``onset_fault`` the fast
label and ``label_refined_at_ns`` the isolation time (None when the evidence was
incomplete and the fast label stayed, or the log ended first). An interval that ended
before its isolation time still gets its class then (its ``fault``; the level, already
changed, is not rewritten).

**Restart after a data gap.** A step longer than ``restart_gap_ns`` (default
:data:`RESTART_GAP_S`) between consecutive rows of a sampled group (:data:`RESTART_GROUPS`:
wheels, IMU) restarts every detector that requires that group: the batch is cut just before
the row that ends the gap, the detector is :meth:`~mowerwatch.detectors.base.Detector.reset`
there (its calibration stays) and warms up again on what follows, so a stretch of lost
messages (a recorder that fell behind, a dropped bridge) is not judged as motion. Each
restart is a :class:`Restart` (an ``/events`` line, a report entry, one warning line per
group); the detector is blind while it warms up again, which the evaluation counts as blind
time. The command group is not watched: command topics are silent while the mower stands.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Protocol, runtime_checkable

import numpy as np

from mowerwatch.alarms import AlarmInterval, IntervalTracker
from mowerwatch.detectors.base import Detector, DetectorOutput
from mowerwatch.detectors.common import MowerGeometry
from mowerwatch.engine.batching import slice_chunk
from mowerwatch.engine.isolation import Isolation, IsolationSettings, Isolator
from mowerwatch.results import Restart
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
from mowerwatch.truth import TruthEvent

GROUP_ORDER: tuple[Group, ...] = (Group.CMD, Group.WHEELS, Group.IMU)
"""Tie order of groups at equal timestamps (see :class:`~mowerwatch.signals.Batch`)."""

RESTART_GAP_S = 0.35
"""A step between rows of a sampled group longer than this (s) restarts the detectors that
require the group. Chosen with ``benchmarks/bench_gaps.py`` on the ``mowing_tune`` logs
(holes every 60 s on average): without a restart, IMU holes of 0.2 and 0.3 s raised no more
false alarms than no holes (3-5 against 3), holes of 0.4 s 14, of 1 s 70; with it, 4 each."""

RESTART_GAP_NS = round(RESTART_GAP_S * 1e9)
""":data:`RESTART_GAP_S` in ns."""

RESTART_GROUPS: tuple[Group, ...] = (Group.WHEELS, Group.IMU)
"""Groups whose gaps restart detectors (sampled streams, not event-like commands)."""


def gap_ends(
    times: Mapping[Group, I64Array], gap_ns: int, last_ns: Mapping[Group, int] | None = None
) -> dict[int, list[tuple[Group, int]]]:
    """The rows of :data:`RESTART_GROUPS` that end a step longer than ``gap_ns``: ``{t_ns:
    [(group, step_ns)]}``, from each group's increasing sample times ``times`` (ns; the step
    into a group's first row counts from ``last_ns[group]`` when given)."""
    found: dict[int, list[tuple[Group, int]]] = {}
    for g in RESTART_GROUPS:
        t = times.get(g)
        if t is None or not t.shape[0]:
            continue
        prev = np.concatenate(([(last_ns or {}).get(g, int(t[0]))], t[:-1]))
        steps = t - prev
        for i in np.flatnonzero(steps > gap_ns).tolist():
            found.setdefault(int(t[i]), []).append((g, int(steps[i])))
    return found


_EXTERNAL = FAULT_CODES.index(Fault.EXTERNAL_FORCE.value)


@runtime_checkable
class IsolationSink(Protocol):
    """A sink that can show the isolation's evidence and decision (optional: a sink without
    this method still gets the decision as an ``/events`` line)."""

    def log_isolation(self, t_ns: int, text: str) -> None:
        """One isolation decision at ``t_ns`` (log clock): class, rule and evidence."""
        ...


def restart_warnings(restarts: Sequence[Restart], restart_gap_ns: int | None) -> list[str]:
    """One line per gapped group: how many gaps longer than ``restart_gap_ns`` restarted
    which detectors."""
    lines = []
    for group in RESTART_GROUPS:
        mine = [r for r in restarts if r.group is group]
        if not mine:
            continue
        gaps = sorted({r.t_ns for r in mine})
        names = sorted({r.detector for r in mine})
        largest = max(r.gap_s for r in mine)
        lines.append(
            f"{group.value}: {len(gaps)} gap(s) longer than {(restart_gap_ns or 0) * 1e-9:.2f} s "
            f"(largest {largest:.2f} s) restarted {', '.join(names)}; each warms up again "
            "after the gap and cannot alarm meanwhile"
        )
    return lines


@runtime_checkable
class RestartSink(Protocol):
    """A sink that shows detector restarts apart from the event log (optional: every sink
    gets them as ``/events`` lines)."""

    def log_restart(self, t_ns: int, names: list[str], group: Group, gap_s: float) -> None:
        """Detectors ``names`` restarted at ``t_ns`` (log clock) after ``gap_s`` s without
        ``group`` data."""
        ...


class _Episode:
    """One combined alarm interval from its onset: the fast label and, once named, the
    isolation's class."""

    def __init__(self, onset_ns: int, onset_code: int, decide_ns: int) -> None:
        self.onset_ns = onset_ns
        self.onset_code = onset_code
        self.decide_ns = decide_ns
        self.end_ns: int | None = None
        self.code = onset_code
        self.refined_ns: int | None = None
        self.decided = False

    def interval(self, end_ns: int) -> AlarmInterval:
        return AlarmInterval(
            self.onset_ns,
            end_ns,
            FAULT_CODES[self.code],
            onset_fault=FAULT_CODES[self.onset_code],
            label_refined_at_ns=self.refined_ns,
        )


class Combiner:
    """Combined decision of all detectors: any alarm stops at once, the isolation names the
    class of each interval once (see the module docstring).

    ``update`` takes a batch's detector outputs and the batch's end; the level changes at
    detector change points and at isolation times. ``isolator`` must have observed every
    batch up to that end (:class:`Stepper` does it); without one, the onset label stays.
    """

    def __init__(self, names: Sequence[str], isolator: Isolator | None = None) -> None:
        self._names = list(names)
        self._codes = dict.fromkeys(self._names, 0)
        self._lead: str | None = None
        self.isolator = isolator
        self.code = 0
        self._fast = 0
        self._open: _Episode | None = None
        self._pending: list[_Episode] = []
        self._done: list[_Episode] = []
        self.decisions: list[tuple[Isolation, str]] = []
        """Every isolation decision with the onset label it refined (in time order)."""
        self._new: list[tuple[Isolation, str]] = []
        self._last_t_ns: int | None = None

    def update(
        self, outputs: Mapping[str, DetectorOutput], t_end_ns: int | None = None
    ) -> tuple[I64Array, I8Array]:
        """Feed one batch of outputs (the batch ends at ``t_end_ns``; None: at its last
        output); return the combined level's change points."""
        events: list[tuple[int, int, str, int]] = []
        for order, name in enumerate(self._names):
            out = outputs.get(name)
            if out is None or not len(out):
                continue
            codes = out.fault_code
            prev = np.concatenate([[self._codes[name]], codes[:-1]])
            for i in np.flatnonzero(codes != prev):
                events.append((int(out.t_ns[i]), order, name, int(codes[i])))
            self._last_t_ns = max(self._last_t_ns or int(out.t_ns[-1]), int(out.t_ns[-1]))
        events.sort()
        ts: list[int] = []
        cs: list[int] = []

        def emit(t: int, code: int) -> None:
            if code != self.code:
                ts.append(t)
                cs.append(code)
                self.code = code

        for k, (t, _, name, code) in enumerate(events):
            self._isolate_until(t - 1, emit)  # decisions strictly before this change
            self._codes[name] = code
            if k + 1 < len(events) and events[k + 1][0] == t:
                continue  # decide once all changes at this instant are in
            fast = self._decide()
            if fast == self._fast:
                continue
            self._fast = fast
            if self._open is not None:  # a new lead label splits the alarm, as it always did
                self._open.end_ns = t
                self._done.append(self._open)
                self._open = None
            if fast:
                ep = _Episode(t, fast, t + self._window_ns())
                self._open = ep
                if self.isolator is not None:
                    self._pending.append(ep)
            emit(t, fast)
        end = t_end_ns if t_end_ns is not None else self._last_t_ns
        if end is not None:
            self._isolate_until(end, emit)
        return np.asarray(ts, dtype=np.int64), np.asarray(cs, dtype=np.int8)

    def _window_ns(self) -> int:
        return self.isolator.window_ns if self.isolator is not None else 0

    def _isolate_until(self, t_ns: int, emit: Callable[[int, int], None]) -> None:
        """Take every isolation decision due at or before ``t_ns``."""
        if self.isolator is None:
            return
        while self._pending and self._pending[0].decide_ns <= t_ns:
            ep = self._pending.pop(0)
            dec = self.isolator.decide(ep.onset_ns, ep.decide_ns)
            ep.decided = True
            if dec.fault is not None:
                ep.code = FAULT_CODES.index(dec.fault)
                ep.refined_ns = dec.t_ns
            self.decisions.append((dec, FAULT_CODES[ep.onset_code]))
            self._new.append((dec, FAULT_CODES[ep.onset_code]))
            if ep is self._open:
                emit(dec.t_ns, ep.code)

    def take_decisions(self) -> list[tuple[Isolation, str]]:
        """Isolation decisions taken since the last call (for the sink)."""
        out, self._new = self._new, []
        return out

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

    def finish(self, t_end_ns: int | None) -> list[AlarmInterval]:
        """The combined alarm intervals; one still open ends at ``t_end_ns`` (or the last
        output). Isolations not yet due (the log ended first) keep the onset label."""
        episodes = list(self._done)
        end = t_end_ns if t_end_ns is not None else self._last_t_ns
        if self._open is not None:
            self._open.end_ns = end if end is not None else self._open.onset_ns
            episodes.append(self._open)
        return [ep.interval(ep.end_ns if ep.end_ns is not None else ep.onset_ns) for ep in episodes]


def _sub_batch(batch: Batch, lo_ns: int, hi_ns: int) -> Batch:
    """The rows of ``batch`` with ``lo_ns < t <= hi_ns``."""
    groups = {g: slice_chunk(batch[g], lo_ns, hi_ns) for g in GROUP_FIELDS}
    return Batch(lo_ns, hi_ns, groups)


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


class Stepper:
    """Steps every detector over each batch, tracks alarms, combines, and feeds the sink."""

    def __init__(
        self,
        detectors: Sequence[Detector],
        sink: Sink | None,
        isolation: IsolationSettings | None = None,
        restart_gap_ns: int | None = RESTART_GAP_NS,
    ) -> None:
        self.detectors = list(detectors)
        self.sink = sink
        self.restart_gap_ns = restart_gap_ns
        """Gap (ns) after which detectors restart; None: never."""
        self.restarts: list[Restart] = []
        self._last_t: dict[Group, int] = {}
        self.trackers = {d.name: IntervalTracker() for d in self.detectors}
        # the mower's geometry, as every detector got it (``mower.toml``, profile, default)
        geometries = [g for d in self.detectors if (g := getattr(d, "geometry", None))]
        geometry = geometries[0] if geometries else MowerGeometry()
        self.isolator = Isolator(isolation, geometry)
        self.combiner = Combiner([d.name for d in self.detectors if d.in_combined], self.isolator)

    def begin(
        self,
        properties: Mapping[str, str],
        available: Mapping[Group, tuple[str, ...]],
        skipped: Mapping[str, str],
    ) -> None:
        """Describe the detectors to the sink (before any data) and note skipped ones."""
        infos = [detector_info(d, _probe_names(d)) for d in self.detectors]
        if self.sink is None:
            return
        self.sink.begin(dict(properties), dict(available), infos)
        texts = [f"detector {n} skipped: {why}" for n, why in skipped.items()]
        if texts:
            self.sink.log_events([0] * len(texts), texts, ["WARN"] * len(texts))

    def log_issues(self, issues: Sequence[StreamIssues]) -> None:
        """Pass rejected / flagged rows on to the sink."""
        if self.sink is not None:
            for item in issues:
                self.sink.log_issues(item)

    def step(self, batch: Batch) -> None:
        """Log a batch's inputs, step every detector over it, combine their decisions; cut
        it where a data gap restarts detectors (see the module docstring)."""
        points = self._gaps(batch)
        lo = batch.t_start_ns
        for t_ns, gaps in points:
            if t_ns - 1 > lo:
                self._step(_sub_batch(batch, lo, t_ns - 1))
                lo = t_ns - 1
            self._restart(t_ns, gaps)
        self._step(batch if lo == batch.t_start_ns else _sub_batch(batch, lo, batch.t_end_ns))

    def _gaps(self, batch: Batch) -> list[tuple[int, list[tuple[Group, int]]]]:
        """Rows of the batch that end a gap longer than the restart gap, in time order:
        ``(t_ns, [(group, gap_ns)])``; remembers each group's last row."""
        times = {g: batch[g].t_ns for g in RESTART_GROUPS}
        gap_ns = self.restart_gap_ns
        found = {} if gap_ns is None else gap_ends(times, gap_ns, self._last_t)
        self._last_t.update({g: int(t[-1]) for g, t in times.items() if t.shape[0]})
        return sorted(found.items())

    def _restart(self, t_ns: int, gaps: list[tuple[Group, int]]) -> None:
        """Reset the detectors that require a gapped group, just before ``t_ns``."""
        new: list[Restart] = []
        for det in self.detectors:
            hit = [(g, n) for g, n in gaps if g in det.requires]
            if not hit:
                continue
            det.reset()
            group, gap_ns = max(hit, key=lambda x: x[1])
            new.append(Restart(t_ns, group, gap_ns * 1e-9, det.name))
        self.restarts += new
        if not new or self.sink is None:
            return
        texts = [
            f"{r.detector} restarted: {r.gap_s:.2f} s without {r.group.value} data" for r in new
        ]
        self.sink.log_events([t_ns] * len(texts), texts, ["WARN"] * len(texts))
        if isinstance(self.sink, RestartSink):
            worst = max(new, key=lambda r: r.gap_s)
            self.sink.log_restart(t_ns, [r.detector for r in new], worst.group, worst.gap_s)

    def _step(self, batch: Batch) -> None:
        sink = self.sink
        if sink is not None:
            for g in GROUP_ORDER:
                if len(batch[g]):
                    sink.log_inputs(batch[g])
        self.isolator.observe(batch)
        outputs: dict[str, DetectorOutput] = {}
        for det in self.detectors:
            out = det.update(batch)
            outputs[det.name] = out
            if len(out):
                self.trackers[det.name].update(out.t_ns, out.fault_code)
                if sink is not None:
                    sink.log_detector(det.name, out)
        self.isolator.observe_outputs(outputs)
        t_c, c_c = self.combiner.update(outputs, batch.t_end_ns)
        self.isolator.trim(batch.t_end_ns)
        decisions = self.combiner.take_decisions()
        if sink is None:
            return
        if t_c.shape[0]:
            sink.log_combined(t_c, c_c)
            refined = {d.t_ns for d, _ in decisions}
            texts = []
            for t, c in zip(t_c.tolist(), c_c.tolist(), strict=True):
                if not c:
                    texts.append("alarm cleared")
                elif t in refined:
                    texts.append(f"ALARM label {FAULT_CODES[c]} (isolation)")
                else:
                    texts.append(f"ALARM {FAULT_CODES[c]}")
            sink.log_events(t_c.tolist(), texts, ["WARN" if c else "INFO" for c in c_c])
        if decisions and isinstance(sink, IsolationSink):
            for dec, onset_fault in decisions:
                sink.log_isolation(dec.t_ns, dec.text(onset_fault))

    def finish(
        self,
        t_start_ns: int | None,
        t_end_ns: int | None,
        warnings: Sequence[str],
        truth: Sequence[TruthEvent],
        final_properties: Mapping[str, str] | None = None,
    ) -> tuple[dict[str, list[AlarmInterval]], list[AlarmInterval]]:
        """Close open alarms at ``t_end_ns``, log warnings, truth and the properties known
        only at the end (``final_properties``, e.g. ``interrupted``), close the sink.

        Returns the alarm intervals per detector and combined.
        """
        detector_alarms = {n: tr.finish(t_end_ns) for n, tr in self.trackers.items()}
        alarms = self.combiner.finish(t_end_ns)
        if self.sink is not None:
            if warnings:
                t0 = t_start_ns or 0
                self.sink.log_events([t0] * len(warnings), list(warnings), ["WARN"] * len(warnings))
            if truth:
                self.sink.log_truth(list(truth))
            if final_properties:
                self.sink.log_properties(dict(final_properties))
            self.sink.close()
        return detector_alarms, alarms
