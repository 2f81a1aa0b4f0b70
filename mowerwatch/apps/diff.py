"""Compare two recordings on the log clock: ``mowerwatch diff A.rrd B.rrd``.

Two replays of one log with the same settings must give the same recording. Rerun's own
``rrd compare`` cannot judge that (it ignores the ``log_time`` timeline and treats NaN as
unequal to NaN), so this compares what a reader sees: every (entity, component) column, its
row times on ``log_time`` and its values, NaN equal to NaN, floats within a tolerance.
Row ids and chunk boundaries (which differ between runs) are ignored.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from mowerwatch.sinks.rerun_sink import RecordedColumn


@dataclass(frozen=True)
class ColumnDifference:
    """One column that differs: where, and how (a sentence)."""

    entity: str
    component: str
    what: str

    def __str__(self) -> str:
        return f"{self.entity} {self.component}: {self.what}"


@dataclass(frozen=True)
class DiffResult:
    """The outcome of comparing two recordings."""

    columns_compared: int
    rows_compared: int
    differences: list[ColumnDifference]

    @property
    def equal(self) -> bool:
        """True when no column differs."""
        return not self.differences


def _values_close(a: np.ndarray, b: np.ndarray, rtol: float, atol: float) -> np.ndarray:
    """Element-wise equality: NaN equals NaN, numbers within ``atol + rtol*|b|``."""
    if a.dtype == object or b.dtype == object:
        same = [x == y for x, y in zip(a.tolist(), b.tolist(), strict=True)]
        return np.asarray(same, dtype=bool)
    close: np.ndarray = np.isclose(a, b, rtol=rtol, atol=atol, equal_nan=True)
    return close


def compare_columns(
    a: RecordedColumn, b: RecordedColumn, *, rtol: float, atol: float
) -> str | None:
    """None when the columns agree, else what differs first (a short sentence)."""
    if (a.t_ns is None) != (b.t_ns is None):
        return "static in one recording, temporal in the other"
    rows_a, rows_b = a.lengths.shape[0], b.lengths.shape[0]
    if rows_a != rows_b:
        return f"{rows_a} rows vs {rows_b}"
    if a.t_ns is not None and b.t_ns is not None and not np.array_equal(a.t_ns, b.t_ns):
        i = int(np.flatnonzero(a.t_ns != b.t_ns)[0])
        return f"row {i}: log_time {a.t_ns[i]} vs {b.t_ns[i]} ns"
    if not np.array_equal(a.lengths, b.lengths):
        i = int(np.flatnonzero(a.lengths != b.lengths)[0])
        return f"row {i}: {a.lengths[i]} values vs {b.lengths[i]}"
    if (a.values.dtype == object) != (b.values.dtype == object):
        return "numeric in one recording, not in the other"
    ok = _values_close(a.values, b.values, rtol, atol)
    if ok.all():
        return None
    k = int(np.flatnonzero(~ok)[0])
    row = int(np.searchsorted(np.cumsum(a.lengths), k, side="right"))
    at = f" (log_time {a.t_ns[row]} ns)" if a.t_ns is not None else ""
    return (
        f"{int((~ok).sum())} of {ok.shape[0]} values differ; first in row {row}{at}: "
        f"{_show(a.values[k])} vs {_show(b.values[k])}"
    )


def _show(value: object) -> str:
    """A value as a reader wants it: floats as plain numbers, text quoted."""
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    return repr(value)


def diff_recordings(
    path_a: Path, path_b: Path, *, rtol: float = 1e-9, atol: float = 0.0
) -> DiffResult:
    """Compare two ``.rrd`` files column by column (see the module docstring)."""
    from mowerwatch.sinks.rerun_sink import read_recording

    a, b = read_recording(path_a), read_recording(path_b)
    diffs: list[ColumnDifference] = []
    for key in sorted(set(a) - set(b)):
        diffs.append(ColumnDifference(key[0], key[1], f"only in {path_a.name}"))
    for key in sorted(set(b) - set(a)):
        diffs.append(ColumnDifference(key[0], key[1], f"only in {path_b.name}"))
    rows = 0
    common = sorted(set(a) & set(b))
    for key in common:
        rows += int(a[key].lengths.shape[0])
        what = compare_columns(a[key], b[key], rtol=rtol, atol=atol)
        if what is not None:
            diffs.append(ColumnDifference(key[0], key[1], what))
    return DiffResult(len(common), rows, diffs)
