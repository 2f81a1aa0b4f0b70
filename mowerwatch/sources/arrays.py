"""A source over in-memory arrays: for tests, notebooks and generated data."""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Mapping

import numpy as np

from mowerwatch.signals import GROUP_FIELDS, Group, GroupChunk
from mowerwatch.sources.base import RawChunk, TopicStats
from mowerwatch.truth import TruthEvent


class ArraySource:
    """Serves per-group arrays as raw chunks, interleaved by time like a log reader would.

    ``data``: group -> chunk (rows need not be ordered: the engine's checks apply).
    ``chunk_rows``: rows per raw chunk. ``available``: fields to declare available
    (default: every column with at least one finite value).
    """

    def __init__(
        self,
        data: Mapping[Group, GroupChunk],
        *,
        name: str = "arrays",
        chunk_rows: int = 1024,
        available: Mapping[Group, tuple[str, ...]] | None = None,
        truth: list[TruthEvent] | None = None,
    ) -> None:
        self.name = name
        self.profile_name = "arrays"
        self._data = {g: c for g, c in data.items() if len(c)}
        self._chunk_rows = chunk_rows
        if available is None:
            available = {
                g: tuple(
                    f for i, f in enumerate(GROUP_FIELDS[g]) if np.isfinite(c.values[:, i]).any()
                )
                for g, c in self._data.items()
            }
        self.available = dict(available)
        self.group_topics: dict[Group, tuple[str, ...]] = {g: (f"/{g.value}",) for g in self._data}
        self.truth = list(truth or [])

    def chunks(self) -> Iterator[RawChunk]:
        """Yield every group's rows window by window (``chunk_rows`` rows of the densest
        group per window), each window closed by a ``read_upto_ns`` promise."""
        if not self._data:
            return
        t_lo = min(int(c.t_ns.min()) for c in self._data.values())
        t_hi = max(int(c.t_ns.max()) for c in self._data.values())
        densest = max(
            len(c) / max(1, int(c.t_ns.max()) - int(c.t_ns.min()) + 1) for c in self._data.values()
        )
        window = max(1, int(self._chunk_rows / densest))
        edges = [*range(t_lo, t_hi + 1, window), t_hi + 1]
        for lo, hi in itertools.pairwise(edges):
            pieces = []
            for g, c in self._data.items():
                mask = (c.t_ns >= lo) & (c.t_ns < hi)
                if mask.any():
                    pieces.append(RawChunk(g, c.t_ns[mask], c.t_ns[mask], c.values[mask]))
            if pieces:
                last = pieces[-1]
                pieces[-1] = RawChunk(last.group, last.t_ns, last.log_ns, last.values, hi)
                yield from pieces

    def topic_stats(self) -> list[TopicStats]:
        """One entry per group: everything read was decoded."""
        return [
            TopicStats(f"/{g.value}", "arrays", g.value, read=len(c), decoded=len(c))
            for g, c in self._data.items()
        ]

    def warnings(self) -> list[str]:
        """Arrays have no damage."""
        return []
