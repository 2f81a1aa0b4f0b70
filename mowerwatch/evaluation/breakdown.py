"""Event matches broken down two ways: by first label (a confusion matrix) and by event size.

*First label* = the label of the earliest alarm onset in the event's window
(:attr:`~mowerwatch.evaluation.matching.EventMatch.alarm_fault`), what a blade controller
acts on; :data:`MISSED` when no onset fell in the window.

*Size*: :attr:`~mowerwatch.truth.TruthEvent.size` in its ``size_unit``, binned by
:data:`SIZE_BINS` (per unit; the simulator's lifts start at 5 deg / 3 cm). Per bin: events,
detected within 0.5 s and within 1 s of the onset (delay <= that, counted from the labelled
start), and detected at all (inside the event window).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from mowerwatch.evaluation.matching import NS_PER_S, EventMatch

MISSED = "missed"
"""Confusion-matrix column of events without any alarm onset in their window."""

SIZE_BINS: dict[str, tuple[float, ...]] = {
    "deg": (0.0, 8.0, 12.0, 20.0),
    "m": (0.0, 0.06, 0.12, 0.2),
    "m_s": (0.0, 0.3, 0.5, 0.8),
    "ratio": (0.0, 0.05, 0.1, 0.2),
}
"""Lower bin edges per ``size_unit`` (the last bin is open above); another unit: one bin."""

WITHIN_S: tuple[float, ...] = (0.5, 1.0)
"""Delays (s from the labelled onset) for which the detection probability is given."""


def confusion(matches: Iterable[EventMatch]) -> dict[str, dict[str, int]]:
    """Truth kind -> first label (or :data:`MISSED`) -> events, both sorted by name."""
    out: dict[str, dict[str, int]] = {}
    for m in matches:
        row = out.setdefault(m.event.kind, {})
        label = m.alarm_fault if m.alarm_fault is not None else MISSED
        row[label] = row.get(label, 0) + 1
    return {k: dict(sorted(out[k].items())) for k in sorted(out)}


def confusion_columns(matrix: dict[str, dict[str, int]]) -> list[str]:
    """Columns of a matrix: every truth kind and every first label (sorted), then missed."""
    labels = set(matrix) | {c for row in matrix.values() for c in row}
    return [*sorted(labels - {MISSED}), MISSED]


def size_bin(unit: str, size: float) -> tuple[float, float | None]:
    """``(lo, hi)`` of the bin holding ``size`` (hi None: open above)."""
    edges = SIZE_BINS.get(unit, (0.0,))
    lo_i = max((i for i, e in enumerate(edges) if size >= e), default=0)
    hi = edges[lo_i + 1] if lo_i + 1 < len(edges) else None
    return edges[lo_i], hi


def bin_label(unit: str, lo: float, hi: float | None) -> str:
    """``"8-12 deg"``, ``">= 20 deg"``, ``"< 0.06 m"``."""
    u = f" {unit}" if unit else ""
    if hi is None:
        return f">= {lo:g}{u}" if lo > 0 else f"any{u}"
    return f"< {hi:g}{u}" if lo == 0 else f"{lo:g}-{hi:g}{u}"


@dataclass
class SizeRow:
    """Detection of one kind's events in one size bin."""

    kind: str
    size_unit: str
    lo: float
    hi: float | None
    n_events: int = 0
    within: tuple[int, ...] = (0,) * len(WITHIN_S)
    """Detected with delay <= each of :data:`WITHIN_S`."""
    detected: int = 0

    @property
    def label(self) -> str:
        """The bin as text (:func:`bin_label`)."""
        return bin_label(self.size_unit, self.lo, self.hi)

    def to_dict(self) -> dict[str, Any]:
        """JSON form: counts and probabilities (None without events)."""
        n = self.n_events
        d: dict[str, Any] = {
            "kind": self.kind,
            "size_unit": self.size_unit,
            "size_from": self.lo,
            "size_to": self.hi,
            "bin": self.label,
            "n_events": n,
            "detected": self.detected,
            "detection_rate": round(self.detected / n, 6) if n else None,
        }
        for w, k in zip(WITHIN_S, self.within, strict=True):
            key = f"{w:g}".replace(".", "_")
            d[f"within_{key}_s"] = k
            d[f"p_within_{key}_s"] = round(k / n, 6) if n else None
        return d


def by_size(matches: Sequence[EventMatch]) -> list[SizeRow]:
    """One row per (kind, size unit, bin) that holds events, sorted by kind then size."""
    rows: dict[tuple[str, str, float], SizeRow] = {}
    for m in matches:
        e = m.event
        lo, hi = size_bin(e.size_unit, e.size)
        row = rows.setdefault((e.kind, e.size_unit, lo), SizeRow(e.kind, e.size_unit, lo, hi))
        row.n_events += 1
        row.detected += m.detected
        if m.delay_ns is not None:
            row.within = tuple(
                k + (m.delay_ns <= w * NS_PER_S) for k, w in zip(row.within, WITHIN_S, strict=True)
            )
    return [rows[k] for k in sorted(rows)]
