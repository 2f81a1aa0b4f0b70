"""Cutting time-ordered group data into contiguous batches.

Used by the engine (on bounded buffers) and by tests to feed a detector the same data in
different cuts (the batching-independence property).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping

import numpy as np

from mowerwatch.signals import GROUP_FIELDS, Batch, Group, GroupChunk


def slice_chunk(chunk: GroupChunk, t_lo_ns: int, t_hi_ns: int) -> GroupChunk:
    """Rows with ``t_lo_ns < t <= t_hi_ns`` (chunk must be increasing in time)."""
    lo = int(np.searchsorted(chunk.t_ns, t_lo_ns, side="right"))
    hi = int(np.searchsorted(chunk.t_ns, t_hi_ns, side="right"))
    return GroupChunk(chunk.group, chunk.t_ns[lo:hi], chunk.values[lo:hi])


def cut_batches(
    data: Mapping[Group, GroupChunk], cuts_ns: Iterable[int], *, t_start_ns: int | None = None
) -> Iterator[Batch]:
    """Yield contiguous batches of ``data`` ending at each cut and finally at the last sample.

    ``cuts_ns`` must be increasing. Batch k holds every row with ``cut[k-1] < t <= cut[k]``.
    """
    all_t = [c.t_ns for c in data.values() if len(c)]
    if not all_t:
        return
    t_first = min(int(t[0]) for t in all_t)
    t_last = max(int(t[-1]) for t in all_t)
    prev = t_first - 1 if t_start_ns is None else t_start_ns
    edges = [c for c in cuts_ns if prev < c < t_last] + [t_last]
    for edge in edges:
        groups = {
            g: slice_chunk(data.get(g) or GroupChunk.empty(g), prev, edge) for g in GROUP_FIELDS
        }
        yield Batch(t_start_ns=prev, t_end_ns=edge, groups=groups)
        prev = edge


def make_chunk(group: Group, t_ns: np.ndarray, columns: Mapping[str, np.ndarray]) -> GroupChunk:
    """Build a GroupChunk from named columns; fields not given are NaN."""
    t = np.asarray(t_ns, dtype=np.int64)
    values = np.full((t.shape[0], len(GROUP_FIELDS[group])), np.nan)
    for name, col in columns.items():
        values[:, GROUP_FIELDS[group].index(name)] = col
    return GroupChunk(group, t, values)
