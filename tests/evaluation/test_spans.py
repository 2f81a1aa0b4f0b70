"""Interval algebra of mowerwatch.evaluation.spans, against a brute-force count on a grid."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from mowerwatch.evaluation.spans import (
    Span,
    complement_spans,
    in_spans,
    intersect_length,
    intersect_spans,
    level_spans,
    spans_length,
    subtract_spans,
    union_spans,
)

LO, HI = 0, 60
spans_st = st.lists(
    st.tuples(st.integers(-10, 70), st.integers(0, 30)).map(lambda s: (s[0], s[0] + s[1])),
    max_size=8,
)


def _cover(spans: list[Span]) -> np.ndarray:
    """Unit cells [k, k+1) of [LO, HI) covered by the spans."""
    cells = np.zeros(HI - LO, dtype=bool)
    for a, b in spans:
        cells[max(a, LO) - LO : max(min(b, HI) - LO, 0)] = True
    return cells


def _disjoint_sorted(spans: list[Span]) -> bool:
    return all(a < b for a, b in spans) and all(
        spans[i][1] < spans[i + 1][0] for i in range(len(spans) - 1)
    )


@given(spans_st)
def test_union_is_disjoint_sorted_and_covers_the_same_cells(raw: list[Span]) -> None:
    u = union_spans(raw, LO, HI)
    assert _disjoint_sorted(u)
    np.testing.assert_array_equal(_cover(u), _cover(raw))
    assert spans_length(u) == int(_cover(raw).sum())


@given(spans_st, spans_st)
def test_intersection_and_complement_match_the_cell_count(ra: list[Span], rb: list[Span]) -> None:
    a, b = union_spans(ra, LO, HI), union_spans(rb, LO, HI)
    both = _cover(a) & _cover(b)
    inter = intersect_spans(a, b)
    assert _disjoint_sorted(inter)
    np.testing.assert_array_equal(_cover(inter), both)
    assert intersect_length(a, b) == int(both.sum())
    comp = complement_spans(a, LO, HI)
    np.testing.assert_array_equal(_cover(comp), ~_cover(a))


@given(spans_st, spans_st)
def test_subtract_removes_exactly_the_holes(ra: list[Span], rh: list[Span]) -> None:
    spans, holes = union_spans(ra, LO, HI), union_spans(rh, LO, HI)
    out = subtract_spans(spans, holes)
    np.testing.assert_array_equal(_cover(out), _cover(spans) & ~_cover(holes))


def test_in_spans_includes_both_ends() -> None:
    assert in_spans(5, [(5, 7)]) and in_spans(7, [(5, 7)]) and not in_spans(8, [(5, 7)])


def test_level_spans_hold_each_sample_until_the_next_and_end_at_t_end() -> None:
    t = np.array([0, 10, 20, 30, 40], dtype=np.int64)
    assert level_spans(t, [True, True, False, True, False]) == [(0, 20), (30, 40)]
    assert level_spans(t, [False, False, False, False, True], t_end_ns=55) == [(40, 55)]
    assert level_spans(np.empty(0, np.int64), []) == []
