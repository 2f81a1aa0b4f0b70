"""The replay engine: source -> :mod:`~mowerwatch.engine.merge` (order checks, time-ordered
batches) -> :mod:`~mowerwatch.engine.step` (detectors, combined decision) -> sink.

The rules of each part are in its module docstring (and the README); this module only wires
them together.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from mowerwatch.detectors.base import Detector
from mowerwatch.engine.coverage import coverage_warnings
from mowerwatch.engine.isolation import IsolationSettings
from mowerwatch.engine.merge import GAP_FACTOR, GroupStream, Merger
from mowerwatch.engine.step import (
    GROUP_ORDER,
    RESTART_GAP_NS,
    Combiner,
    Stepper,
    detector_info,
    missing_inputs,
    restart_warnings,
)
from mowerwatch.results import ReplayResult, StreamCounts
from mowerwatch.signals import GROUP_FIELDS, SAMPLE_LIMITS, Batch, Group, GroupChunk
from mowerwatch.sinks.base import Sink
from mowerwatch.sources.base import Source

__all__ = [
    "GAP_FACTOR",
    "GROUP_ORDER",
    "Combiner",
    "GroupStream",
    "Merger",
    "ReplayResult",
    "StreamCounts",
    "collect",
    "detector_info",
    "file_sha256",
    "missing_inputs",
    "replay",
]


def replay(
    source: Source,
    detectors: Sequence[Detector],
    sink: Sink | None = None,
    *,
    properties: dict[str, str] | None = None,
    skipped: dict[str, str] | None = None,
    max_lag_ns: int = 1_000_000_000,
    batch_ns: int = 10_000_000_000,
    batch_rows: int = 16_384,
    progress: Callable[[int], None] | None = None,
    on_batch: Callable[[Batch], None] | None = None,
    stop: Callable[[], str | None] | None = None,
    limits: Mapping[str, float] | None = None,
    isolation: IsolationSettings | None = None,
    restart_gap_ns: int | None = RESTART_GAP_NS,
) -> ReplayResult:
    """Replay a source through detectors into a sink; return counts and alarm intervals.

    ``max_lag_ns``: how far sample stamps may lag their log time (the merge's wait for a
    silent group). ``batch_ns``/``batch_rows``: a batch is released once the watermark has
    advanced by ``batch_ns`` of log time or ``batch_rows`` rows are buffered (small values
    give a live viewer fresher data; results do not depend on them). ``progress`` is called
    with the newest sample time, ns; ``on_batch`` with every batch before the detectors.
    ``stop`` is asked after every chunk read; when it returns a reason (e.g. ``"SIGTERM"``)
    the replay ends there as if the log ended: what was read is processed, open alarms are
    closed at the last sample, and the result is marked ``interrupted``. ``limits``: per-field
    magnitude limits (default :data:`~mowerwatch.signals.SAMPLE_LIMITS`); a sample beyond
    one is rejected as ``out_of_range``. ``isolation``: settings of the combined decision's
    isolation step (default :class:`~mowerwatch.engine.isolation.IsolationSettings`).
    ``restart_gap_ns``: a wheel or IMU gap longer than this restarts the detectors that read
    the group (:mod:`mowerwatch.engine.step`); None: never.
    """
    skipped = dict(skipped or {})
    merger = Merger(
        getattr(source, "group_topics", {}),
        source.available,
        max_lag_ns=max_lag_ns,
        batch_ns=batch_ns,
        batch_rows=batch_rows,
        limits=SAMPLE_LIMITS if limits is None else limits,
    )
    stepper = Stepper(detectors, sink, isolation, restart_gap_ns)
    stepper.begin(properties or {}, source.available, skipped)

    def step(batch: Batch) -> None:
        if on_batch is not None:
            on_batch(batch)
        stepper.step(batch)

    interrupted: str | None = None
    for chunk in source.chunks():
        issues, batch = merger.push(chunk)
        stepper.log_issues(issues)
        if batch is not None:
            step(batch)
            if progress is not None:
                progress(batch.t_end_ns)
        if stop is not None and (interrupted := stop()) is not None:
            break
    last = merger.finish()
    if last is not None:
        step(last)
    t_start, t_end = merger.t_start_ns, merger.t_end_ns
    if progress is not None and t_end is not None:
        progress(t_end)

    warnings = list(source.warnings())
    warnings += [w for d in detectors for w in getattr(d, "rate_warnings", ())]
    warnings += [w for d in detectors for w in d.run_warnings()]
    warnings += restart_warnings(stepper.restarts, restart_gap_ns)
    warnings += coverage_warnings(
        {g: c.accepted for g, c in merger.counts().items()}, source.topic_stats(), detectors
    )
    if interrupted is not None:
        warnings.append(
            f"interrupted by {interrupted}: the log was replayed only up to its sample at "
            f"{t_end} ns"
        )
    truth = list(source.truth)
    detector_alarms, alarms = stepper.finish(
        t_start, t_end, warnings, truth, {"interrupted": interrupted or ""}
    )
    return ReplayResult(
        source_name=source.name,
        profile_name=source.profile_name,
        t_start_ns=t_start,
        t_end_ns=t_end,
        streams=merger.counts(),
        topic_stats=source.topic_stats(),
        detectors={d.name: d for d in detectors},
        detector_alarms=detector_alarms,
        alarms=alarms,
        skipped=skipped,
        warnings=warnings,
        truth=truth,
        n_batches=merger.n_batches,
        interrupted=interrupted,
        restarts=list(stepper.restarts),
    )


def file_sha256(path: Path) -> str:
    """sha256 of a log: the file itself, or for a bag folder, its files in name order."""
    h = hashlib.sha256()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for f in files:
        with f.open("rb") as fh:
            while block := fh.read(1 << 20):
                h.update(block)
    return h.hexdigest()


def collect(source: Source, *, max_lag_ns: int = 1_000_000_000) -> dict[Group, GroupChunk]:
    """Read a whole source into one ordered chunk per group (for calibration; not streaming)."""
    parts: dict[Group, list[GroupChunk]] = {g: [] for g in GROUP_FIELDS}

    def keep(batch: Batch) -> None:
        for g in GROUP_FIELDS:
            if len(batch[g]):
                parts[g].append(batch[g])

    replay(source, [], None, max_lag_ns=max_lag_ns, on_batch=keep)
    out: dict[Group, GroupChunk] = {}
    for g, ps in parts.items():
        t = np.concatenate([p.t_ns for p in ps]) if ps else np.empty(0, dtype=np.int64)
        v = np.concatenate([p.values for p in ps]) if ps else GroupChunk.empty(g).values
        out[g] = GroupChunk(g, t, v)
    return out
