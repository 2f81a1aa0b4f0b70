"""What the engine hands to a sink (the Rerun recording; a test probe)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from mowerwatch.detectors.base import DetectorOutput
from mowerwatch.signals import Group, GroupChunk, I8Array, I64Array
from mowerwatch.truth import TruthEvent


@dataclass(frozen=True)
class DetectorInfo:
    """Static description of one active detector, known before the first batch."""

    name: str
    title: str
    residuals: tuple[str, ...]
    statistics: tuple[str, ...]


@dataclass(frozen=True)
class StreamIssues:
    """Samples of one group that the engine rejected or flagged, for the recording.

    ``kind``: ``out_of_order``, ``duplicate``, ``late`` (rejected) or ``gap`` (kept; the
    time is that of the first sample after the gap).
    """

    group: Group
    kind: str
    t_ns: I64Array


class Sink(Protocol):
    """Receives everything the replay produced, in time order per entity."""

    def begin(
        self,
        properties: dict[str, str],
        groups: dict[Group, tuple[str, ...]],
        detectors: list[DetectorInfo],
    ) -> None:
        """Called once before any data: recording properties and what will be logged."""
        ...

    def log_inputs(self, chunk: GroupChunk) -> None:
        """Accepted input rows of one group (only available fields are logged)."""
        ...

    def log_detector(self, name: str, out: DetectorOutput) -> None:
        """One detector's residuals, statistics, thresholds and fault state for a batch."""
        ...

    def log_combined(self, t_ns: I64Array, fault_code: I8Array) -> None:
        """The combined decision of all detectors at the given instants (a level)."""
        ...

    def log_issues(self, issues: StreamIssues) -> None:
        """Rejected / flagged samples of a group."""
        ...

    def log_events(self, t_ns: list[int], texts: list[str], levels: list[str]) -> None:
        """Human-readable events (alarm on/off, skipped detectors, damage); level is
        ``INFO``, ``WARN`` or ``ERROR``."""
        ...

    def log_truth(self, events: list[TruthEvent]) -> None:
        """Ground truth, shown next to the flags."""
        ...

    def log_properties(self, properties: dict[str, str]) -> None:
        """Properties known only at the end of a run (e.g. ``interrupted``), added to the
        recording's general properties."""
        ...

    def close(self) -> None:
        """Flush and finish (writes the .rrd, waits for the viewer connection)."""
        ...
