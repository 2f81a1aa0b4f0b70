"""``watch``: the replay engine fed live from a running robot, with alarms shown as they happen.

The live source (:class:`~mowerwatch.sources.foxglove.FoxgloveSource`) goes through the same
:func:`~mowerwatch.engine.replay.replay` as a log file: same profile mapping, order checks,
watermark merge, detectors and sink. What is live-only is here:

* :class:`AlarmPrinter`, a sink wrapped around the real one (or none), prints one line when
  the combined alarm starts (with its label), changes label, is renamed by the isolation
  step (``LABEL``), and ends, and measures the
  **latency** of each start: wall time the line is printed minus the arrival of the newest
  message at or before the alarm's sample time (:meth:`FoxgloveSource.arrival_s`).
* the raw recording (``--record``), written as messages arrive;
* stopping: ``source.stop()`` or ``source.until()`` (the command ties it to Ctrl-C / SIGTERM
  through :mod:`mowerwatch.stopping`) ends the stream; what has arrived is still processed,
  the recording is closed and the report written as for a run that reached ``--duration``;
* :func:`live_report`: the ``live`` object added to report.json (latency median/p99,
  connections, outages, stalls, left-out topics).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mowerwatch.detectors.base import Detector, DetectorOutput
from mowerwatch.engine.replay import replay
from mowerwatch.results import ReplayResult
from mowerwatch.signals import FAULT_CODES, Group, GroupChunk, I8Array, I64Array
from mowerwatch.sinks.base import DetectorInfo, Sink, StreamIssues
from mowerwatch.sinks.raw_recorder import RawRecorder
from mowerwatch.sources.foxglove import FoxgloveSource
from mowerwatch.truth import TruthEvent

LIVE_BATCH_NS = 100_000_000
"""Batch length for a live run, ns (small: fresh data in the viewer, short alarm latency)."""


@dataclass
class AlarmLine:
    """One printed alarm change: sample time ns, new label (``none`` = ended), the label it
    replaces, and the latency s (arrival of the causing message -> printed), if known."""

    t_ns: int
    label: str
    previous: str
    latency_s: float | None
    renamed: bool = False
    """The isolation step renamed the alarm (``previous`` its onset label): not a new alarm."""


class AlarmPrinter:
    """A :class:`~mowerwatch.sinks.base.Sink` that forwards to ``inner`` (may be None) and
    prints combined alarm changes as they are logged (see the module docstring)."""

    def __init__(
        self,
        inner: Sink | None,
        source: FoxgloveSource,
        print_line: Callable[[str], None],
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.inner = inner
        self.source = source
        self.print_line = print_line
        self.clock = clock
        self.lines: list[AlarmLine] = []
        self._code = 0
        self._t0: int | None = None
        self._pending: list[tuple[int, int, float | None]] = []
        """Changes of the combined level not printed yet: (t_ns, code, latency s); printed
        with the engine's event texts, which tell a rename by the isolation step."""

    @property
    def start_latencies_s(self) -> list[float]:
        """Latency of every alarm start (a new lead label included; not the isolation's
        renames), s."""
        return [
            a.latency_s
            for a in self.lines
            if a.label != "none" and not a.renamed and a.latency_s is not None
        ]

    def begin(
        self,
        properties: dict[str, str],
        groups: dict[Group, tuple[str, ...]],
        detectors: list[DetectorInfo],
    ) -> None:
        """Forward."""
        if self.inner is not None:
            self.inner.begin(properties, groups, detectors)

    def log_inputs(self, chunk: GroupChunk) -> None:
        """Forward; the first sample time becomes t = 0 of the printed lines."""
        if len(chunk) and (self._t0 is None or int(chunk.t_ns[0]) < self._t0):
            self._t0 = int(chunk.t_ns[0])
        if self.inner is not None:
            self.inner.log_inputs(chunk)

    def log_detector(self, name: str, out: DetectorOutput) -> None:
        """Forward."""
        if self.inner is not None:
            self.inner.log_detector(name, out)

    def log_combined(self, t_ns: I64Array, fault_code: I8Array) -> None:
        """Forward, measure each change's latency; printed with the event texts that
        follow (:meth:`log_events`)."""
        if self.inner is not None:
            self.inner.log_combined(t_ns, fault_code)
        self._flush({})
        for t, c in zip(t_ns.tolist(), fault_code.tolist(), strict=True):
            latency: float | None = None
            if c:
                arrived = self.source.arrival_s(int(t))
                if arrived is not None:
                    latency = max(0.0, self.clock() - arrived)
            self._pending.append((int(t), int(c), latency))

    def _flush(self, texts: dict[int, str]) -> None:
        """Print the pending changes: an alarm's start and end, or (the engine's text says
        ``(isolation)``) the isolation step renaming it."""
        for t, c, latency in self._pending:
            previous = FAULT_CODES[self._code]
            label = FAULT_CODES[c]
            self._code = c
            rel = (t - (self._t0 or t)) * 1e-9
            clock = time.strftime("%H:%M:%S")
            renamed = previous != "none" and c != 0 and texts.get(t, "").endswith("(isolation)")
            if renamed:
                self.print_line(
                    f"{clock}  LABEL  {label:<16} t = {rel:9.2f} s  (isolation; onset {previous})"
                )
            else:
                if previous != "none":
                    self.print_line(f"{clock}  END    {previous:<16} t = {rel:9.2f} s")
                if label != "none":
                    after = (
                        "" if latency is None else f"  ({latency:.2f} s after its message arrived)"
                    )
                    self.print_line(f"{clock}  ALARM  {label:<16} t = {rel:9.2f} s{after}")
            self.lines.append(AlarmLine(t, label, previous, latency, renamed))
        self._pending = []

    def log_issues(self, issues: StreamIssues) -> None:
        """Forward."""
        if self.inner is not None:
            self.inner.log_issues(issues)

    def log_events(self, t_ns: list[int], texts: list[str], levels: list[str]) -> None:
        """Forward; print the pending alarm changes with these texts."""
        if self.inner is not None:
            self.inner.log_events(t_ns, texts, levels)
        self._flush(dict(zip(t_ns, texts, strict=True)))

    def log_restart(self, t_ns: int, names: list[str], group: Group, gap_s: float) -> None:
        """Print one line: which detectors a data gap restarted (they warm up again)."""
        rel = (t_ns - (self._t0 or t_ns)) * 1e-9
        self.print_line(
            f"{time.strftime('%H:%M:%S')}  GAP    {group.value:<16} t = {rel:9.2f} s  "
            f"({gap_s:.2f} s without data; restarted {', '.join(names)})"
        )

    def log_truth(self, events: list[TruthEvent]) -> None:
        """Forward."""
        if self.inner is not None:
            self.inner.log_truth(events)

    def log_properties(self, properties: dict[str, str]) -> None:
        """Forward."""
        if self.inner is not None:
            self.inner.log_properties(properties)

    def close(self) -> None:
        """Print what is pending, forward."""
        self._flush({})
        if self.inner is not None:
            self.inner.close()


@dataclass
class WatchResult:
    """A live run: the engine's result plus what only a live run has."""

    result: ReplayResult
    source: FoxgloveSource
    alarm_lines: list[AlarmLine]
    start_latencies_s: list[float]
    wall_s: float
    stopped_by: str
    """``duration``, ``stop`` (``source.stop()``), ``until`` or the signal's name."""
    recording: Path | None = None
    recorded_messages: int = 0
    extra: dict[str, Any] = field(default_factory=dict)


def watch(
    source: FoxgloveSource,
    detectors: Sequence[Detector],
    sink: Sink | None = None,
    *,
    properties: dict[str, str] | None = None,
    skipped: dict[str, str] | None = None,
    record: Path | None = None,
    duration_s: float | None = None,
    print_line: Callable[[str], None] = print,
    max_lag_ns: int = 1_000_000_000,
    batch_ns: int = LIVE_BATCH_NS,
) -> WatchResult:
    """Run the engine on a live source until ``duration_s`` (wall clock) or ``source.stop()``.

    ``record``: write every received message to this ``.mcap``/``.bag`` (closed whatever
    happens). Alarm changes and live events (stall, outage) go to ``print_line``.
    """
    recorder: RawRecorder | None = None
    if record is not None:
        topics = {
            t: (ch.encoding, ch.schema_name, ch.schema_encoding, ch.schema)
            for t, ch in source.channels.items()
            if t in source.subscribed
        }
        recorder = RawRecorder(record, topics, source.typestore)
        source.on_message = recorder.write
    printer = AlarmPrinter(sink, source, print_line)

    def on_event(text: str) -> None:
        print_line(text)
        t_ns = source.newest_log_ns
        if sink is not None and t_ns is not None:  # on the timeline where it happened
            sink.log_events([t_ns], [text], ["WARN"])

    source.on_event = on_event
    source.duration_s = duration_s
    source.release_lag_ns = max_lag_ns
    wall0 = time.monotonic()
    try:
        result = replay(
            source,
            detectors,
            printer,
            properties=properties,
            skipped=skipped,
            max_lag_ns=max_lag_ns,
            batch_ns=batch_ns,
        )
    finally:
        source.client.close()
        if recorder is not None:
            recorder.close()
    wall = time.monotonic() - wall0
    stopped = "stop" if source.stop_requested else "duration"
    if source.until is not None and stopped != "stop" and source.until():
        stopped = "until"
    return WatchResult(
        result,
        source,
        printer.lines,
        printer.start_latencies_s,
        wall,
        stopped,
        record,
        recorder.messages if recorder is not None else 0,
    )


def _stats(values: list[float]) -> dict[str, Any]:
    if not values:
        return {"n": 0, "median": None, "p99": None, "max": None}
    arr = np.asarray(values)
    return {
        "n": int(arr.shape[0]),
        "median": round(float(np.median(arr)), 6),
        "p99": round(float(np.percentile(arr, 99)), 6),
        "max": round(float(arr.max()), 6),
    }


def live_report(run: WatchResult) -> dict[str, Any]:
    """The ``live`` object of report.json (all durations s, log times ns)."""
    src = run.source
    return {
        "url": src.url,
        "transport": "foxglove.websocket.v1",
        "wall_duration_s": round(run.wall_s, 3),
        "stopped_by": run.stopped_by,
        "subscribed": list(src.subscribed),
        "alarm_latency_s": _stats(run.start_latencies_s),
        "connections": src.connections,
        "outages": [
            {
                "reason": o.reason,
                "duration_s": round(o.duration_s, 3) if o.duration_s is not None else None,
                "after_log_ns": o.last_log_ns,
            }
            for o in src.outages
        ],
        "outage_total_s": round(sum(o.duration_s or 0.0 for o in src.outages), 3),
        "stalls": [
            {
                "topic": s.topic,
                "duration_s": round(s.duration_s, 3) if s.duration_s is not None else None,
                "after_log_ns": s.last_log_ns,
            }
            for s in src.stalls
        ],
        "unreadable_topics": dict(sorted(src.unreadable.items())),
        "recording": (
            {"path": str(run.recording), "messages": run.recorded_messages}
            if run.recording is not None
            else None
        ),
    }
