"""Column comparison of `mowerwatch diff`: NaN equals NaN, floats within tolerance."""

from __future__ import annotations

import numpy as np

from mowerwatch.apps.diff import compare_columns
from mowerwatch.sinks.rerun_sink import RecordedColumn


def col(t: list[int] | None, values: list[float]) -> RecordedColumn:
    times = None if t is None else np.asarray(t, dtype=np.int64)
    n = 1 if t is None else len(t)
    lengths = np.full(n, len(values) // n, dtype=np.int64)
    return RecordedColumn(times, lengths, np.asarray(values, dtype=np.float64))


def test_nan_equals_nan_and_a_tiny_float_difference_is_within_tolerance() -> None:
    a = col([1, 2, 3], [1.0, float("nan"), 3.0])
    b = col([1, 2, 3], [1.0 + 1e-12, float("nan"), 3.0])
    assert compare_columns(a, b, rtol=1e-9, atol=0.0) is None


def test_a_value_a_time_or_a_row_count_that_differs_is_named() -> None:
    a = col([1, 2, 3], [1.0, 2.0, 3.0])
    assert "row 1" in str(compare_columns(a, col([1, 2, 3], [1.0, 2.5, 3.0]), rtol=0, atol=0))
    assert "log_time" in str(compare_columns(a, col([1, 5, 3], [1.0, 2.0, 3.0]), rtol=0, atol=0))
    assert "rows" in str(compare_columns(a, col([1, 2], [1.0, 2.0]), rtol=0, atol=0))
    assert "static" in str(compare_columns(a, col(None, [1.0]), rtol=0, atol=0))
