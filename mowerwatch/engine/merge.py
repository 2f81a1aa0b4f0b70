"""Merging the source's raw chunks into time-ordered batches, with the order checks.

Rules (documented in the README, tested in tests/engine/):

* **Sample time** is the source's ``t_ns`` (header stamp where set, else log time).
* **Header clocks** are re-anchored per topic by the source before these checks (an offset
  from the recording clock beyond 1 s, jumps: :mod:`mowerwatch.sources.clocks`); each jump
  the source reports in ``RawChunk.clock_jumps_ns`` is counted (``clock_jumps``) and shown
  under ``/streams/<group>/issues``.
* **Order checks, per group** (:class:`GroupStream`). A row whose time equals the last
  accepted time of its group is rejected as ``duplicate``; one whose time is earlier is
  rejected as ``out_of_order``. In the ``cmd`` group a row at the same time as the previous
  one is a newer command: the newest of the rows at one instant is kept, the older ones are
  counted as ``superseded`` (a still buffered older row takes the newer values). A step
  larger than ``GAP_FACTOR`` times the group's nominal period (median of its first
  intervals) is counted as a ``gap``; the row is kept. Every rejection and gap is counted,
  shown in the recording (``/streams/<group>/issues``) and reported.
* **Merge** (:class:`Merger`). Groups are merged on a watermark: all rows with ``t <= W``
  are released, ``W = max(min_g last_g, read_upto - max_lag_ns)``, the minimum taken once
  every group the source declares has been seen, where ``read_upto`` is the log time up to
  which the source has delivered everything. A silent group (e.g. a command topic that only
  publishes while driving) thus holds the others back by at most ``max_lag_ns``; sample
  stamps are assumed to lag their log time by less than that. A row that arrives at or
  before an already released watermark is rejected as ``late``. A row with a field beyond
  its physical limit (:data:`~mowerwatch.signals.SAMPLE_LIMITS`, e.g. 16 g, 35 rad/s, 50 A)
  is rejected as ``out_of_range``; it does not advance the group's time.
* **Batches** are contiguous time windows ``(t_start, t_end]`` holding every released row of
  every group; detectors must not depend on where they are cut (tested per detector).
"""

from __future__ import annotations

from collections.abc import Collection, Mapping

import numpy as np

from mowerwatch.results import StreamCounts
from mowerwatch.signals import (
    GROUP_FIELDS,
    SAMPLE_LIMITS,
    Batch,
    BoolArray,
    F64Array,
    Group,
    GroupChunk,
    I64Array,
)
from mowerwatch.sinks.base import StreamIssues
from mowerwatch.sources.base import RawChunk

GAP_FACTOR = 5.0
"""A step between accepted rows larger than this many nominal periods is a gap."""

_PERIOD_SAMPLES = 32
"""Intervals whose median is a group's nominal period."""

_REJECT_KINDS = ("duplicate", "out_of_order", "late", "superseded")


def _limit_row(group: Group, limits: Mapping[str, float]) -> F64Array:
    """Per-column magnitude limits of a group (inf where a field has none)."""
    return np.asarray([limits.get(f, np.inf) for f in GROUP_FIELDS[group]], dtype=np.float64)


class GroupStream:
    """One group's order checks, gap detection and release buffer.

    :meth:`push` takes a raw chunk in read order: :meth:`sample_times` gives each row's time
    (the hook for any clock correction), :meth:`_check_order` rejects what breaks the order,
    :meth:`_gaps` flags gaps among the kept rows, which are then buffered until
    :meth:`release`.
    """

    def __init__(
        self,
        group: Group,
        topics: tuple[str, ...],
        limits: Mapping[str, float] = SAMPLE_LIMITS,
    ) -> None:
        self.group = group
        self._limits = _limit_row(group, limits)
        self.counts = StreamCounts(group.value, topics)
        self.first_t: int | None = None
        """First accepted sample time, ns (None until one is accepted)."""
        self.last_t: int | None = None
        """Last accepted sample time, ns."""
        self.period_ns: int | None = None
        """Nominal sample period, ns, once ``_PERIOD_SAMPLES`` intervals are seen."""
        self.buffered = 0
        """Accepted rows not yet released."""
        self._t: list[I64Array] = []
        self._v: list[F64Array] = []
        self._period_probe: list[int] = []

    def sample_times(self, chunk: RawChunk) -> I64Array:
        """Each row's sample time, ns, in the log's clock (the source's ``t_ns``)."""
        return chunk.t_ns.astype(np.int64, copy=False)

    def push(self, chunk: RawChunk, released_ns: int | None) -> list[StreamIssues]:
        """Check the order of a raw chunk and buffer its accepted rows.

        ``released_ns``: the watermark already released (rows at or before it are late).
        Returns the rejected rows and the rows following a gap, by kind.
        """
        t = self.sample_times(chunk)
        n = int(t.shape[0])
        self.counts.received += n
        if n == 0:
            return []
        jumps = chunk.clock_jumps_ns
        clock: list[StreamIssues] = []
        if jumps is not None and jumps.shape[0]:
            self.counts.clock_jumps += int(jumps.shape[0])
            clock.append(StreamIssues(self.group, "clock_jump", jumps))
        ok, issues = self._check_order(t, released_ns, chunk.values)
        issues = clock + issues
        bad = ok & (np.abs(chunk.values) > self._limits).any(axis=1)  # inf too; NaN passes
        if bad.any():
            ok &= ~bad
            self.counts.rejected["out_of_range"] += int(bad.sum())
            issues.append(StreamIssues(self.group, "out_of_range", t[bad]))
        t_ok = t[ok]
        if t_ok.shape[0]:
            gaps = self._gaps(t_ok)
            if gaps.shape[0]:
                issues.append(StreamIssues(self.group, "gap", gaps))
            if self.first_t is None:
                self.first_t = int(t_ok[0])
            self.last_t = int(t_ok[-1])
            self._t.append(t_ok)
            self._v.append(chunk.values[ok])
            self.buffered += int(t_ok.shape[0])
            self.counts.accepted += int(t_ok.shape[0])
        return issues

    def _check_order(
        self, t: I64Array, released_ns: int | None, values: F64Array
    ) -> tuple[BoolArray, list[StreamIssues]]:
        """Mask of the rows kept, and the rejected ones by kind (counted here)."""
        n = int(t.shape[0])
        start = np.iinfo(np.int64).min if self.last_t is None else self.last_t
        prev_max = np.maximum.accumulate(np.concatenate([[start], t[:-1]]))
        dup = t == prev_max
        ooo = t < prev_max
        superseded = np.zeros(n, dtype=np.bool_)
        if self.group is Group.CMD and dup.any():
            superseded = self._supersede(t, ooo, values)
            dup &= ~superseded & (t == start)  # only a repeat of an already released row
        ok = ~(dup | ooo | superseded)
        late = np.zeros(n, dtype=bool)
        if released_ns is not None:
            late = ok & (t <= released_ns)
            ok &= ~late
        issues: list[StreamIssues] = []
        for kind, mask in zip(_REJECT_KINDS, (dup, ooo, late, superseded), strict=True):
            k = int(mask.sum())
            if k:
                self.counts.rejected[kind] += k
                issues.append(StreamIssues(self.group, kind, t[mask]))
        return ok, issues

    def _supersede(self, t: I64Array, ooo: BoolArray, values: F64Array) -> BoolArray:
        """cmd group: among rows at one instant the newest command wins. Returns the mask of
        rows superseded by a newer one at the same time in this chunk; when this chunk's
        first instant is that of the last buffered (unreleased) row, that row takes the
        newest values and the newest row is in the mask too (its values live on in the
        buffer). Each masked row stands for one superseded command."""
        n = int(t.shape[0])
        out = np.zeros(n, dtype=np.bool_)
        ci = np.flatnonzero(~ooo)
        if not ci.shape[0]:
            return out
        tc = t[ci]
        newest = np.append(tc[1:] != tc[:-1], True)
        out[ci[~newest]] = True
        first = int(ci[newest][0])
        if (
            self.last_t is not None
            and int(t[first]) == self.last_t
            and self._t
            and int(self._t[-1][-1]) == self.last_t
        ):
            self._v[-1][-1] = values[first]
            out[first] = True
        return out

    def _gaps(self, t_ok: I64Array) -> I64Array:
        """Times of kept rows that follow a gap (counted here); learns the nominal period."""
        prev = np.concatenate([[self.last_t if self.last_t is not None else t_ok[0]], t_ok[:-1]])
        dt = t_ok - prev
        if self.period_ns is None:
            room = _PERIOD_SAMPLES - len(self._period_probe)  # exactly the first ones,
            self._period_probe.extend(int(x) for x in dt[dt > 0][:room])  # however cut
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


class Merger:
    """Raw chunks of all groups in, contiguous time-ordered batches out (module docstring).

    ``declared``: the groups the source says it has (the per-group minimum of the watermark
    waits for all of them). ``batch_ns``/``batch_rows``: a batch is released once the
    watermark has advanced by ``batch_ns`` of log time or ``batch_rows`` rows are buffered.
    """

    def __init__(
        self,
        topics: Mapping[Group, tuple[str, ...]],
        declared: Collection[Group],
        *,
        max_lag_ns: int,
        batch_ns: int,
        batch_rows: int,
        limits: Mapping[str, float] = SAMPLE_LIMITS,
    ) -> None:
        self.streams = {g: GroupStream(g, tuple(topics.get(g, ())), limits) for g in GROUP_FIELDS}
        self.released_ns: int | None = None
        """End of the last released batch, ns."""
        self.n_batches = 0
        self._declared = set(declared)
        self._read_upto: int | None = None
        self._max_lag_ns = max_lag_ns
        self._batch_ns = batch_ns
        self._batch_rows = batch_rows

    def push(self, chunk: RawChunk) -> tuple[list[StreamIssues], Batch | None]:
        """Take one raw chunk; return its issues and the batch it completes, if any."""
        if chunk.read_upto_ns is not None:
            self._read_upto = chunk.read_upto_ns
        issues = self.streams[chunk.group].push(chunk, self.released_ns)
        watermark = self.watermark()
        if watermark is None:
            return issues, None
        buffered = sum(s.buffered for s in self.streams.values())
        ref = self.released_ns if self.released_ns is not None else self.t_start_ns
        if ref is None:
            return issues, None  # nothing accepted yet: nothing to release
        due = watermark - ref >= self._batch_ns or buffered >= self._batch_rows
        if due and (self.released_ns is None or watermark > self.released_ns):
            return issues, self._release(watermark)
        return issues, None

    def finish(self) -> Batch | None:
        """The last batch: everything still buffered (None if nothing is)."""
        t_end = self.t_end_ns
        if t_end is not None and (self.released_ns is None or t_end > self.released_ns):
            return self._release(t_end)
        return None

    def watermark(self) -> int | None:
        """Time up to which every group is complete (see the module docstring), or None.

        The per-group minimum only counts once every group the source declares has been
        seen: an unseen group could still deliver earlier rows.
        """
        candidates = []
        lasts = {g: s.last_t for g, s in self.streams.items() if s.last_t is not None}
        if lasts and self._declared <= lasts.keys():
            candidates.append(min(lasts.values()))
        if self._read_upto is not None:
            candidates.append(self._read_upto - self._max_lag_ns)
        return max(candidates) if candidates else None

    @property
    def t_start_ns(self) -> int | None:
        """First accepted sample time over all groups, ns."""
        firsts = [s.first_t for s in self.streams.values() if s.first_t is not None]
        return min(firsts) if firsts else None

    @property
    def t_end_ns(self) -> int | None:
        """Last accepted sample time over all groups, ns."""
        lasts = [s.last_t for s in self.streams.values() if s.last_t is not None]
        return max(lasts) if lasts else None

    def counts(self) -> dict[Group, StreamCounts]:
        """Counts of every group that received rows."""
        return {g: s.counts for g, s in self.streams.items() if s.counts.received}

    def _release(self, upto_ns: int) -> Batch:
        groups = {g: s.release(upto_ns) for g, s in self.streams.items()}
        if self.released_ns is not None:
            start = self.released_ns
        else:
            firsts = [int(c.t_ns[0]) for c in groups.values() if len(c)]
            start = (min(firsts) - 1) if firsts else upto_ns
        self.released_ns = upto_ns
        self.n_batches += 1
        return Batch(start, upto_ns, groups)
