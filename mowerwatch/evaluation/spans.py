"""Interval algebra on time spans: ``(start_ns, end_ns)`` pairs in the log's clock.

A *span list* is sorted and disjoint (what :func:`union_spans` returns); the functions that
take two span lists assume that form. Lengths are nanoseconds.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from mowerwatch.signals import I64Array

Span = tuple[int, int]
"""``(start_ns, end_ns)``, end >= start."""


def union_spans(spans: Iterable[Span], lo: int, hi: int) -> list[Span]:
    """Disjoint, sorted union of spans clipped to ``[lo, hi]`` (empty ones dropped)."""
    clipped = sorted((max(a, lo), min(b, hi)) for a, b in spans)
    out: list[Span] = []
    for a, b in clipped:
        if b <= a:
            continue
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


def spans_length(spans: Iterable[Span]) -> int:
    """Total length of disjoint spans, ns."""
    return sum(b - a for a, b in spans)


def intersect_spans(a: Sequence[Span], b: Sequence[Span]) -> list[Span]:
    """Intersection of two disjoint sorted span lists (disjoint, sorted)."""
    out: list[Span] = []
    i = j = 0
    while i < len(a) and j < len(b):
        lo, hi = max(a[i][0], b[j][0]), min(a[i][1], b[j][1])
        if hi > lo:
            out.append((lo, hi))
        if a[i][1] < b[j][1]:
            i += 1
        else:
            j += 1
    return out


def intersect_length(a: Sequence[Span], b: Sequence[Span]) -> int:
    """Length of the intersection of two disjoint sorted span lists, ns."""
    return spans_length(intersect_spans(a, b))


def complement_spans(spans: Sequence[Span], lo: int, hi: int) -> list[Span]:
    """``[lo, hi]`` minus disjoint sorted spans inside it."""
    out: list[Span] = []
    cur = lo
    for a, b in spans:
        if a > cur:
            out.append((cur, a))
        cur = max(cur, b)
    if cur < hi:
        out.append((cur, hi))
    return out


def subtract_spans(spans: Sequence[Span], holes: Sequence[Span]) -> list[Span]:
    """Each span minus (sorted, disjoint) holes; spans keep their order."""
    out: list[Span] = []
    for a, b in spans:
        cur = a
        for h0, h1 in holes:
            if h1 <= cur or h0 >= b:
                continue
            if h0 > cur:
                out.append((cur, h0))
            cur = max(cur, h1)
        if cur < b:
            out.append((cur, b))
    return out


def in_spans(t_ns: int, spans: Sequence[Span]) -> bool:
    """Whether ``t_ns`` lies in some span (ends included)."""
    return any(a <= t_ns <= b for a, b in spans)


def level_spans(
    t_ns: I64Array, level: Sequence[bool] | np.ndarray, t_end_ns: int | None = None
) -> list[Span]:
    """Spans where a level series (held from each sample to the next) is True.

    The last run ends at ``t_end_ns`` (default: the last sample time).
    """
    t = np.asarray(t_ns, dtype=np.int64)
    m = np.asarray(level, dtype=bool)
    if t.shape[0] == 0:
        return []
    end = int(t[-1]) if t_end_ns is None else t_end_ns
    edges = np.flatnonzero(np.diff(np.concatenate([[False], m, [False]]).astype(np.int8)))
    starts, stops = edges[0::2], edges[1::2]
    t_ext = np.concatenate([t, [end]])
    return [(int(t_ext[a]), int(t_ext[b])) for a, b in zip(starts, stops, strict=True)]
