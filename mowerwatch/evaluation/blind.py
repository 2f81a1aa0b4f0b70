"""Blind time: the spans of a log in which a detector cannot decide.

A detector *cannot decide* at an evaluation instant when its test has nothing to test:
every statistic it outputs is NaN (or, for a detector without statistics, every residual is
NaN), e.g. ``pitch_current_static`` outside straight driving, ``standstill`` while driving,
any detector during its warm-up. An instant's state holds until the detector's next instant,
at most :data:`MAX_HOLD_NS`; time not covered by any instant (before the first, a silent
gap) is blind too. A detector that outputs neither statistics nor residuals is taken to
decide whenever it outputs an instant.

:class:`BlindTracker` builds the spans batch by batch (cut anywhere, same spans);
:func:`blind_of_combined` is the blind time of a decision that alarms when any of its
detectors alarms: blind only where all of them are.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mowerwatch.detectors.base import DetectorOutput
from mowerwatch.evaluation.spans import Span, intersect_spans
from mowerwatch.signals import BoolArray, I64Array

MAX_HOLD_NS = 1_000_000_000
"""An evaluation instant's state (decided or not) lasts at most this long, ns."""


def undecided(out: DetectorOutput) -> BoolArray:
    """Per evaluation instant: True where the detector cannot decide (see module doc)."""
    n = len(out)
    cols = list(out.statistics.values()) or list(out.residuals.values())
    if not cols:
        return np.zeros(n, dtype=bool)
    return np.asarray(np.isnan(np.vstack(cols)).all(axis=0), dtype=bool)


def _hold_spans(
    t_ns: I64Array, blind: BoolArray, t_next_ns: I64Array, max_hold_ns: int
) -> tuple[I64Array, I64Array]:
    """Blind parts of the intervals ``[t_ns[i], t_next_ns[i])`` (merged where they touch)."""
    long_gap = (t_next_ns - t_ns) > max_hold_ns
    keep = blind | long_gap
    starts = np.where(blind, t_ns, t_ns + max_hold_ns)[keep]
    ends = t_next_ns[keep]
    if starts.shape[0] == 0:
        return starts, ends
    cut = np.flatnonzero(starts[1:] > ends[:-1])
    return starts[np.concatenate([[0], cut + 1])], ends[np.concatenate([cut, [len(ends) - 1]])]


class BlindTracker:
    """Accumulates one detector's blind spans from its outputs, batch after batch.

    >>> tr = BlindTracker()
    >>> tr.update(np.array([0, 10, 20, 30]), np.array([False, True, True, False]))
    >>> tr.spans(0, 40)
    [(10, 30)]
    """

    def __init__(self, max_hold_ns: int = MAX_HOLD_NS) -> None:
        self.max_hold_ns = max_hold_ns
        self._spans: list[Span] = []
        self._last: tuple[int, bool] | None = None
        self._first_ns: int | None = None

    def _add(self, a: int, b: int) -> None:
        if b <= a:
            return
        if self._spans and a <= self._spans[-1][1]:
            self._spans[-1] = (self._spans[-1][0], max(b, self._spans[-1][1]))
        else:
            self._spans.append((a, b))

    def update(self, t_ns: I64Array, is_undecided: BoolArray) -> None:
        """Add a batch of instants (increasing, after those already seen)."""
        t = np.asarray(t_ns, dtype=np.int64)
        u = np.asarray(is_undecided, dtype=bool)
        if t.shape[0] == 0:
            return
        if self._first_ns is None:
            self._first_ns = int(t[0])
        if self._last is not None:
            t = np.concatenate([[self._last[0]], t])
            u = np.concatenate([[self._last[1]], u])
        starts, ends = _hold_spans(t[:-1], u[:-1], t[1:], self.max_hold_ns)
        for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
            self._add(int(a), int(b))
        self._last = (int(t[-1]), bool(u[-1]))

    def spans(self, t_start_ns: int, t_end_ns: int) -> list[Span]:
        """The blind spans of the log ``[t_start_ns, t_end_ns]``: from the updates, plus the
        time before the first instant and after the last one's hold (all of it without any
        instant)."""
        if self._last is None or self._first_ns is None:
            return [(t_start_ns, t_end_ns)] if t_end_ns > t_start_ns else []
        out = [(t_start_ns, self._first_ns)] if self._first_ns > t_start_ns else []
        out += self._spans
        t_last, u_last = self._last
        if t_end_ns > t_last:
            out.append((t_last if u_last else min(t_end_ns, t_last + self.max_hold_ns), t_end_ns))
        merged: list[Span] = []
        for a, b in out:
            a, b = max(a, t_start_ns), min(b, t_end_ns)
            if b <= a:
                continue
            if merged and a <= merged[-1][1]:
                merged[-1] = (merged[-1][0], max(b, merged[-1][1]))
            else:
                merged.append((a, b))
        return merged


def blind_of_combined(
    parts: Sequence[Sequence[Span]], t_start_ns: int, t_end_ns: int
) -> list[Span]:
    """Where every one of ``parts`` (each a sorted disjoint span list) is blind; with no parts
    (no detector), the whole log."""
    if not parts:
        return [(t_start_ns, t_end_ns)] if t_end_ns > t_start_ns else []
    out = list(parts[0])
    for p in parts[1:]:
        out = intersect_spans(out, list(p))
    return out
