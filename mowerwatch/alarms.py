"""Alarm intervals from fault-code levels, shared by the report, the recording and scoring."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mowerwatch.signals import FAULT_CODES, I8Array, I64Array


@dataclass(frozen=True)
class AlarmInterval:
    """An alarm held from ``start_ns`` (first alarming sample) to ``end_ns`` (first sample
    after it cleared, or the last sample of the log if it never cleared), log clock.

    A combined alarm (:class:`~mowerwatch.engine.step.Combiner`) also carries the label it
    had at its onset (``onset_fault``) and, when the isolation step named the class later,
    when it did (``label_refined_at_ns``, log clock; None: the onset label stayed); its
    ``fault`` is then the isolation's class. ``onset_fault`` None: a detector's own alarm.
    """

    start_ns: int
    end_ns: int
    fault: str
    onset_fault: str | None = None
    label_refined_at_ns: int | None = None

    def to_dict(self) -> dict[str, int | str | None]:
        """The report.json form (``onset_fault`` and ``label_refined_at_ns`` only for a
        combined alarm)."""
        out: dict[str, int | str | None] = {
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "fault": self.fault,
        }
        if self.onset_fault is not None:
            out["onset_fault"] = self.onset_fault
            out["label_refined_at_ns"] = self.label_refined_at_ns
        return out


class IntervalTracker:
    """Turns a stream of (t_ns, fault_code) levels into closed alarm intervals, online.

    A change of fault label while alarming closes one interval and opens the next.
    """

    def __init__(self) -> None:
        self.intervals: list[AlarmInterval] = []
        self._open_code = 0
        self._open_start_ns = 0
        self._last_t_ns: int | None = None

    def update(self, t_ns: I64Array, codes: I8Array) -> None:
        """Consume levels at increasing times."""
        if t_ns.shape[0] == 0:
            return
        prev = np.concatenate([[self._open_code], codes[:-1]]).astype(np.int8)
        change = np.flatnonzero(codes != prev)
        for i in change:
            t = int(t_ns[i])
            if self._open_code:
                self.intervals.append(
                    AlarmInterval(self._open_start_ns, t, FAULT_CODES[self._open_code])
                )
            self._open_code = int(codes[i])
            self._open_start_ns = t
        self._last_t_ns = int(t_ns[-1])

    def finish(self, t_end_ns: int | None = None) -> list[AlarmInterval]:
        """Close an alarm still open at the end (at ``t_end_ns`` or the last sample)."""
        if self._open_code:
            end = t_end_ns if t_end_ns is not None else (self._last_t_ns or self._open_start_ns)
            self.intervals.append(
                AlarmInterval(self._open_start_ns, end, FAULT_CODES[self._open_code])
            )
            self._open_code = 0
        return self.intervals


def intervals_from_codes(
    t_ns: I64Array, codes: I8Array, t_end_ns: int | None = None
) -> list[AlarmInterval]:
    """Alarm intervals of a whole level series."""
    tracker = IntervalTracker()
    tracker.update(np.asarray(t_ns, dtype=np.int64), np.asarray(codes, dtype=np.int8))
    return tracker.finish(t_end_ns)
