"""Holes in a source: rows lost as a recorder that fell behind or a dropped bridge loses them.

For the tests and ``benchmarks/bench_gaps.py`` of the engine's restart after a data gap
(:mod:`mowerwatch.engine.step`). The lost rows never reach the engine, as messages that were
never recorded: the source's topic counters do not see them either.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import replace

import numpy as np

from mowerwatch.signals import Group
from mowerwatch.sources.base import RawChunk, Source, TopicStats
from mowerwatch.truth import TruthEvent


def random_holes(
    length_s: float, every_s: float, duration_s: float, seed: int
) -> list[tuple[float, float]]:
    """Holes of ``length_s`` s starting at exponential intervals of mean ``every_s`` s
    (seeded), up to ``duration_s``: ``[(start_s, end_s)]``, s after the first row."""
    rng = np.random.default_rng(seed)
    out: list[tuple[float, float]] = []
    t = float(rng.exponential(every_s))
    while t < duration_s:
        out.append((t, t + length_s))
        t += length_s + float(rng.exponential(every_s))
    return out


class HoledSource:
    """``source`` without the rows of ``groups`` whose log time falls in a hole
    ``[start_s, end_s)`` (s after ``origin_ns``, the log time of the source's first row when
    None); everything else is the source's. :attr:`dropped` counts the rows left out, per
    group."""

    def __init__(
        self,
        source: Source,
        groups: Sequence[Group],
        holes_s: Sequence[tuple[float, float]],
        origin_ns: int | None = None,
    ) -> None:
        self.source = source
        self.origin_ns = origin_ns
        self.groups = tuple(groups)
        self.holes_s = list(holes_s)
        self.dropped: dict[Group, int] = dict.fromkeys(self.groups, 0)
        self.name = source.name
        self.profile_name = source.profile_name
        self.available = source.available
        self.group_topics = source.group_topics

    @property
    def truth(self) -> list[TruthEvent]:
        """The source's truth."""
        return self.source.truth

    def chunks(self) -> Iterator[RawChunk]:
        """The source's chunks, with the rows in holes left out."""
        t0 = self.origin_ns
        lo = np.array([a for a, _ in self.holes_s]) * 1e9
        hi = np.array([b for _, b in self.holes_s]) * 1e9
        for chunk in self.source.chunks():
            if t0 is None and len(chunk):
                t0 = int(chunk.log_ns[0])
            if t0 is None or chunk.group not in self.groups or not len(chunk) or not lo.size:
                yield chunk
                continue
            rel = (chunk.log_ns - t0).astype(np.float64)
            i = np.searchsorted(lo, rel, side="right") - 1
            inside = (i >= 0) & (rel < hi[np.maximum(i, 0)])
            self.dropped[chunk.group] += int(inside.sum())
            keep = ~inside
            yield replace(
                chunk, t_ns=chunk.t_ns[keep], log_ns=chunk.log_ns[keep], values=chunk.values[keep]
            )

    def topic_stats(self) -> list[TopicStats]:
        """The source's counters (the lost rows were never read)."""
        return self.source.topic_stats()

    def warnings(self) -> list[str]:
        """The source's warnings."""
        return self.source.warnings()
