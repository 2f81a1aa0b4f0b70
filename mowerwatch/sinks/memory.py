"""A sink that keeps everything in memory: for tests and for programmatic use."""

from __future__ import annotations

from dataclasses import dataclass, field

from mowerwatch.detectors.base import DetectorOutput
from mowerwatch.signals import Group, GroupChunk, I8Array, I64Array
from mowerwatch.sinks.base import DetectorInfo, StreamIssues
from mowerwatch.truth import TruthEvent


@dataclass
class MemorySink:
    """Records every call of the Sink protocol."""

    properties: dict[str, str] = field(default_factory=dict)
    groups: dict[Group, tuple[str, ...]] = field(default_factory=dict)
    detectors: list[DetectorInfo] = field(default_factory=list)
    inputs: dict[Group, list[GroupChunk]] = field(default_factory=dict)
    outputs: dict[str, list[DetectorOutput]] = field(default_factory=dict)
    combined: list[tuple[I64Array, I8Array]] = field(default_factory=list)
    issues: list[StreamIssues] = field(default_factory=list)
    events: list[tuple[int, str, str]] = field(default_factory=list)
    isolation: list[tuple[int, str]] = field(default_factory=list)
    truth: list[TruthEvent] = field(default_factory=list)
    final_properties: dict[str, str] = field(default_factory=dict)
    closed: bool = False

    def begin(
        self,
        properties: dict[str, str],
        groups: dict[Group, tuple[str, ...]],
        detectors: list[DetectorInfo],
    ) -> None:
        self.properties, self.groups, self.detectors = dict(properties), dict(groups), detectors

    def log_inputs(self, chunk: GroupChunk) -> None:
        self.inputs.setdefault(chunk.group, []).append(chunk)

    def log_detector(self, name: str, out: DetectorOutput) -> None:
        self.outputs.setdefault(name, []).append(out)

    def log_combined(self, t_ns: I64Array, fault_code: I8Array) -> None:
        self.combined.append((t_ns, fault_code))

    def log_issues(self, issues: StreamIssues) -> None:
        self.issues.append(issues)

    def log_events(self, t_ns: list[int], texts: list[str], levels: list[str]) -> None:
        self.events.extend(zip(t_ns, texts, levels, strict=True))

    def log_isolation(self, t_ns: int, text: str) -> None:
        self.isolation.append((t_ns, text))

    def log_truth(self, events: list[TruthEvent]) -> None:
        self.truth.extend(events)

    def log_properties(self, properties: dict[str, str]) -> None:
        self.final_properties.update(properties)

    def close(self) -> None:
        self.closed = True

    def output(self, name: str) -> DetectorOutput:
        """All of one detector's output joined."""
        return DetectorOutput.concat(self.outputs.get(name, []))

    def rows(self, group: Group) -> int:
        """Input rows logged for a group."""
        return sum(len(c) for c in self.inputs.get(group, []))
