"""Stepping detectors over released batches: trackers, the combined decision, the sink.

**Combined decision**: alarming while any detector with ``in_combined`` alarms. One alarming
detector leads and gives the label (its own current one): at the start of an episode, or
when the lead clears, the first alarming detector in priority order
(:data:`mowerwatch.detectors.PRIORITY`) with a specific label (not ``external_force``), else
the first alarming one; a lead saying only ``external_force`` gives way to a specific one.
A label change splits the interval.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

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
from mowerwatch.truth import TruthEvent

GROUP_ORDER: tuple[Group, ...] = (Group.CMD, Group.WHEELS, Group.IMU)
"""Tie order of groups at equal timestamps (see :class:`~mowerwatch.signals.Batch`)."""

_EXTERNAL = FAULT_CODES.index(Fault.EXTERNAL_FORCE.value)


class Combiner:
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

    def update(self, outputs: Mapping[str, DetectorOutput]) -> tuple[I64Array, I8Array]:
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


class Stepper:
    """Steps every detector over each batch, tracks alarms, combines, and feeds the sink."""

    def __init__(self, detectors: Sequence[Detector], sink: Sink | None) -> None:
        self.detectors = list(detectors)
        self.sink = sink
        self.trackers = {d.name: IntervalTracker() for d in self.detectors}
        self.combiner = Combiner([d.name for d in self.detectors if d.in_combined])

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
        """Log a batch's inputs, step every detector over it, combine their decisions."""
        sink = self.sink
        if sink is not None:
            for g in GROUP_ORDER:
                if len(batch[g]):
                    sink.log_inputs(batch[g])
        outputs: dict[str, DetectorOutput] = {}
        for det in self.detectors:
            out = det.update(batch)
            outputs[det.name] = out
            if len(out):
                self.trackers[det.name].update(out.t_ns, out.fault_code)
                if sink is not None:
                    sink.log_detector(det.name, out)
        t_c, c_c = self.combiner.update(outputs)
        if sink is not None and t_c.shape[0]:
            sink.log_combined(t_c, c_c)
            sink.log_events(
                [int(t) for t in t_c],
                [f"ALARM {FAULT_CODES[int(c)]}" if c else "alarm cleared" for c in c_c],
                ["WARN" if c else "INFO" for c in c_c],
            )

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
        alarms = self.combiner.tracker.finish(t_end_ns)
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
