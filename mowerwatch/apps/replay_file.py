"""Replay one log file into a result and its report.json dict, as ``mowerwatch replay`` does.

The same library calls as the ``replay`` command's file path (open the log, detectors with
their calibration, recording properties, :func:`~mowerwatch.engine.replay.replay`,
:func:`~mowerwatch.sinks.report.build_report`), so that a use that replays many files
(``scan``) produces exactly what ``replay --report`` writes for each of them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mowerwatch.detectors.base import DetectorOutput
from mowerwatch.engine.replay import ReplayResult, file_sha256, replay
from mowerwatch.engine.setup import (
    make_detectors,
    recording_id,
    recording_properties,
    source_rates,
)
from mowerwatch.errors import MowerwatchError
from mowerwatch.signals import Group, GroupChunk, I8Array, I64Array
from mowerwatch.sinks.base import DetectorInfo, Sink, StreamIssues
from mowerwatch.sinks.report import build_report
from mowerwatch.truth import TruthEvent


@dataclass(frozen=True)
class FileReplay:
    """One replayed log: the engine's result, the report dict and the file's sha256."""

    result: ReplayResult
    report: dict[str, Any]
    sha256: str
    message_counts: dict[str, int]


def replay_file(
    path: Path,
    *,
    config: Mapping[str, Any] | None = None,
    config_path: Path | None = None,
    profile: str | None = None,
    sha256: str | None = None,
    save: Path | None = None,
    sink: Sink | None = None,
    salvage: bool = False,
) -> FileReplay:
    """Replay the log at ``path`` through every detector (calibrated by ``config``).

    ``save``: also write the Rerun recording there (.rrd). ``sink``: an extra sink that sees
    everything the engine logs (alongside the recording, if any). ``sha256``: the file's
    hash when the caller has it already. ``salvage``: replay the readable part of a
    truncated or corrupt log (the damage is in the result's warnings). Raises
    :class:`~mowerwatch.errors.MowerwatchError` (LogReadError, ProfileError, ConfigError)
    with one-line messages.
    """
    from mowerwatch.sources.mounting import apply_config_mount
    from mowerwatch.sources.rosbag_source import open_log

    source = open_log(path, profile, salvage=salvage)
    apply_config_mount(source, config)  # as ``replay --config`` does
    detectors, skipped = make_detectors(
        source.available, dict(config) if config else None, rates=source_rates(source)
    )
    sha = sha256 or file_sha256(path)
    props = recording_properties(
        input_name=path.name,
        sha256=sha,
        profile=source.profile_name,
        detectors=detectors,
        skipped=skipped,
        config_path=config_path,
    )
    sinks: list[Sink] = [sink] if sink is not None else []
    rerun_sink = None
    if save is not None:
        from mowerwatch.sinks.rerun_sink import RerunSink

        try:
            rerun_sink = RerunSink(
                recording_name=path.name, save=save, recording_id=recording_id(props)
            )
        except (OSError, ValueError, RuntimeError) as err:
            raise MowerwatchError(f"cannot open the Rerun output: {err}") from err
        sinks.append(rerun_sink)
    out: Sink | None = sinks[0] if len(sinks) == 1 else (FanOutSink(sinks) if sinks else None)
    try:
        result = replay(source, detectors, out, properties=props, skipped=skipped)
    except BaseException:
        if rerun_sink is not None:
            rerun_sink.abort()  # no half-written recording at ``save``
        raise
    counts = source.message_counts
    report = build_report(
        result, input_path=path, sha256=sha, message_counts=counts, recording=save
    )
    return FileReplay(result, report, sha, counts)


class FanOutSink:
    """A Sink that hands every call on to several sinks, in order."""

    def __init__(self, sinks: list[Sink]) -> None:
        self.sinks = sinks

    def begin(
        self,
        properties: dict[str, str],
        groups: dict[Group, tuple[str, ...]],
        detectors: list[DetectorInfo],
    ) -> None:
        """See :meth:`mowerwatch.sinks.base.Sink.begin`."""
        for s in self.sinks:
            s.begin(properties, groups, detectors)

    def log_inputs(self, chunk: GroupChunk) -> None:
        """See :meth:`mowerwatch.sinks.base.Sink.log_inputs`."""
        for s in self.sinks:
            s.log_inputs(chunk)

    def log_detector(self, name: str, out: DetectorOutput) -> None:
        """See :meth:`mowerwatch.sinks.base.Sink.log_detector`."""
        for s in self.sinks:
            s.log_detector(name, out)

    def log_combined(self, t_ns: I64Array, fault_code: I8Array) -> None:
        """See :meth:`mowerwatch.sinks.base.Sink.log_combined`."""
        for s in self.sinks:
            s.log_combined(t_ns, fault_code)

    def log_issues(self, issues: StreamIssues) -> None:
        """See :meth:`mowerwatch.sinks.base.Sink.log_issues`."""
        for s in self.sinks:
            s.log_issues(issues)

    def log_events(self, t_ns: list[int], texts: list[str], levels: list[str]) -> None:
        """See :meth:`mowerwatch.sinks.base.Sink.log_events`."""
        for s in self.sinks:
            s.log_events(t_ns, texts, levels)

    def log_truth(self, events: list[TruthEvent]) -> None:
        """See :meth:`mowerwatch.sinks.base.Sink.log_truth`."""
        for s in self.sinks:
            s.log_truth(events)

    def log_properties(self, properties: dict[str, str]) -> None:
        """See :meth:`mowerwatch.sinks.base.Sink.log_properties`."""
        for s in self.sinks:
            s.log_properties(properties)

    def close(self) -> None:
        """Close every sink (all of them, even if one fails; the first error is raised)."""
        first: BaseException | None = None
        for s in self.sinks:
            try:
                s.close()
            except Exception as err:  # close the others before reporting
                first = first or err
        if first is not None:
            raise first
