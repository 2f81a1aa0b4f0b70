"""What a replay produced: the types both the engine and the sinks (report.json) use.

This module sits below ``engine`` and ``sinks`` so that neither imports the other for them.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from mowerwatch.alarms import AlarmInterval
from mowerwatch.detectors.base import Detector
from mowerwatch.signals import Group
from mowerwatch.sources.base import TopicStats
from mowerwatch.truth import TruthEvent


@dataclass
class StreamCounts:
    """What happened to the rows of one group.

    ``received`` = ``accepted`` + sum(``rejected``); ``gaps`` counts kept rows that follow a
    gap; ``largest_gap_s`` is the largest step between accepted rows, s.
    """

    group: str
    topics: tuple[str, ...]
    received: int = 0
    accepted: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    gaps: int = 0
    largest_gap_s: float = 0.0
    nominal_period_s: float | None = None
    clock_jumps: int = 0
    """Header-clock jumps the source found and re-anchored (no row lost)."""

    def to_dict(self) -> dict[str, Any]:
        """The report.json form."""
        return {
            "group": self.group,
            "topics": list(self.topics),
            "received": self.received,
            "accepted": self.accepted,
            "rejected": dict(sorted(self.rejected.items())),
            "gaps": self.gaps,
            "largest_gap_s": round(self.largest_gap_s, 6),
            "nominal_rate_hz": (
                round(1.0 / self.nominal_period_s, 3) if self.nominal_period_s else None
            ),
            "clock_jumps": self.clock_jumps,
        }


@dataclass(frozen=True)
class Restart:
    """A detector restarted after a data gap: ``t_ns`` the first row after the gap (log
    clock, ns), ``group`` the gapped group, ``gap_s`` the step that ended there (s)."""

    t_ns: int
    group: Group
    gap_s: float
    detector: str

    def to_dict(self) -> dict[str, object]:
        """report.json ``detectors.<name>.restarts[]`` entry."""
        return {"t_ns": self.t_ns, "group": self.group.value, "gap_s": round(self.gap_s, 6)}


@dataclass
class ReplayResult:
    """Everything a replay produced apart from what went to the sink."""

    source_name: str
    profile_name: str
    t_start_ns: int | None
    t_end_ns: int | None
    streams: dict[Group, StreamCounts]
    topic_stats: list[TopicStats]
    detectors: dict[str, Detector]
    detector_alarms: dict[str, list[AlarmInterval]]
    alarms: list[AlarmInterval]
    skipped: dict[str, str]
    warnings: list[str]
    truth: list[TruthEvent]
    n_batches: int = 0
    interrupted: str | None = None
    """The signal that stopped the replay early (``"SIGTERM"``), None when it ran to the end."""
    restarts: list[Restart] = field(default_factory=list)
    """Detectors restarted after a data gap (:mod:`mowerwatch.engine.step`), in time order."""
