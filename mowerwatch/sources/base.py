"""What every source (a log file reader, the simulator feed) gives the engine."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Protocol

from mowerwatch.signals import F64Array, Group, I64Array
from mowerwatch.truth import TruthEvent


@dataclass(frozen=True)
class RawChunk:
    """Rows of one group in the order the source read them (not yet checked for order).

    ``t_ns``: (n,) int64 sample time (header stamp where set and non-zero, else log time).
    ``log_ns``: (n,) int64 time the message was recorded (bag/receive time).
    ``values``: (n, len(GROUP_FIELDS[group])) float64 in SI units, NaN where unavailable.
    ``read_upto_ns``: optional promise that every message with log time < this value has
    now been yielded (in this or an earlier chunk). A reader that buffers per group sets it
    on the last chunk of a flush of ALL its group buffers. The engine uses it to release
    rows while some group is silent; without it, the engine waits for every group.
    """

    group: Group
    t_ns: I64Array
    log_ns: I64Array
    values: F64Array
    read_upto_ns: int | None = None
    clock_jumps_ns: I64Array | None = None
    """Corrected times (ns) of the header-clock jumps found in this chunk's rows (see
    :mod:`mowerwatch.sources.clocks`); None when there were none."""

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])


@dataclass
class TopicStats:
    """Per-topic counters kept by a source. Every message read is either decoded into a
    row (``decoded``) or rejected with a reason (``rejected[reason] += 1``)."""

    topic: str
    msgtype: str
    group: str
    read: int = 0
    decoded: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    clock_offset_ns: int = 0
    """Offset of the topic's header clock from the recording clock removed by the clock rule,
    ns (0: within 1 s, stamps used as they are)."""
    clock_jumps: int = 0
    """Header-clock jumps found and re-anchored (see :mod:`mowerwatch.sources.clocks`)."""


class Source(Protocol):
    """A stream of raw rows plus what the source knows about itself."""

    name: str
    """Display name (file name, or ``sim:<scenario>``)."""

    profile_name: str
    """Profile used to map topics to signals."""

    available: dict[Group, tuple[str, ...]]
    """Fields actually found per group (others are NaN)."""

    group_topics: dict[Group, tuple[str, ...]]
    """Topics feeding each group."""

    truth: list[TruthEvent]
    """Ground-truth events (from the log's truth topic or sidecar); empty when none. Valid
    after :meth:`chunks` is exhausted (a log's truth topic is read with everything else)."""

    def chunks(self) -> Iterator[RawChunk]:
        """Yield raw rows, roughly in log-time order, in chunks of bounded size."""
        ...

    def topic_stats(self) -> list[TopicStats]:
        """Per-topic counters; complete after :meth:`chunks` is exhausted."""
        ...

    def warnings(self) -> list[str]:
        """One-line messages about damage found while reading (e.g. truncation)."""
        ...
