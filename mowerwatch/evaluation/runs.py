"""Replay logs and keep what scoring needs: alarms, truth, motion, blind spans and
(optionally) the statistic/threshold ratio series; then score the runs.

:func:`run_source` replays one source, :func:`run_log` one log file, and :func:`run_logs` a
set of log files through any :class:`concurrent.futures.Executor` (a process pool by
default, a thread pool, or e.g. a Dask client's executor): the work item is the module-level
:func:`run_log` and a picklable :class:`RunSpec`, and results come back in input order.
:func:`score_runs` turns runs into an :class:`~mowerwatch.evaluation.aggregate.Evaluation`.
"""

from __future__ import annotations

import copy
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mowerwatch.alarms import AlarmInterval
from mowerwatch.detectors import REGISTRY
from mowerwatch.detectors.base import Detector, DetectorOutput, SettingValue
from mowerwatch.engine.step import RESTART_GAP_NS
from mowerwatch.errors import ConfigError, MowerwatchError
from mowerwatch.evaluation.aggregate import COMBINED, Evaluation, aggregate
from mowerwatch.evaluation.blind import BlindTracker, blind_of_combined, undecided
from mowerwatch.evaluation.matching import LogScore, MatchRules, score_log
from mowerwatch.evaluation.ratios import RatioSeries, ratio_of, scaled_alarms
from mowerwatch.evaluation.spans import Span, level_spans, subtract_spans
from mowerwatch.signals import WHEEL_RADIUS_M, Batch, Group, GroupChunk, I8Array, I64Array
from mowerwatch.sinks.base import DetectorInfo, StreamIssues
from mowerwatch.sources.base import Source
from mowerwatch.truth import TruthEvent, load_truth, sidecar_path

MOVING_SPEED_M_S = 0.02
"""Commanded (or measured) forward speed above which the mower counts as driving, m/s."""
MOVING_YAW_RATE_RAD_S = 0.05
"""Commanded yaw rate above which the mower counts as driving (turning), rad/s."""
CMD_MAX_HOLD_NS = 1_000_000_000
"""A command is held at most this long after its sample (command topics go silent), ns."""


class NoTruthError(MowerwatchError):
    """A log to be scored has neither a truth topic nor a sidecar truth file."""


@dataclass
class LogRun:
    """What one replay of one log leaves for scoring.

    ``driving``: spans (ns) in which the mower was commanded to move (None when the log has
    neither commands nor wheel speeds). ``series``: per detector, only when kept. ``blind``:
    per detector, the spans (ns) in which it could not decide
    (:mod:`mowerwatch.evaluation.blind`; empty for a run made without tracking them).
    ``in_combined``: the detectors of the run that counted in its combined decision (each
    instance's ``in_combined``, i.e. its setting or its class default); None: not recorded
    (each class's default is used).
    """

    log: str
    t_start_ns: int
    t_end_ns: int
    truth: list[TruthEvent]
    driving: list[Span] | None
    detector_alarms: dict[str, list[AlarmInterval]]
    combined: list[AlarmInterval]
    skipped: dict[str, str] = field(default_factory=dict)
    series: dict[str, RatioSeries] = field(default_factory=dict)
    blind: dict[str, list[Span]] = field(default_factory=dict)
    fault_free_assumed: bool = False
    """The log has no ground truth (no truth topic, no sidecar) and is scored as fault-free
    because the run asked for it (:attr:`RunSpec.fault_free_without_truth`)."""
    time_range_s: tuple[float | None, float | None] | None = None
    """The part of the log replayed, s after its first message (None: all of it)."""
    in_combined: tuple[str, ...] | None = None
    warnings: list[str] = field(default_factory=list)
    """The replay's warnings, as report.json has them (damage, rejected topics, an IMU not
    mounted z-up, time outside what the calibration covered, ...)."""


@dataclass(frozen=True)
class RunSpec:
    """How to replay a log for scoring (picklable, so that a process pool can take it).

    ``config``: ``mower.toml`` tables (detector name -> table), ``profile``: profile name or
    TOML file (None: detect), ``names``: detectors to run (None: all registered),
    ``settings``: detector settings for every detector that lacks them in its table (e.g.
    :func:`thesis_settings`), ``keep_series``: keep each detector's ratio series (needed by
    the ratio estimate and by rescaled scoring), ``require_truth``: a log file with neither a
    truth topic nor a sidecar raises :class:`NoTruthError`, unless
    ``fault_free_without_truth``: then it is scored as fault-free (no events) and its run says
    so (:attr:`LogRun.fault_free_assumed`); ``time_range_s``: replay only ``(start, end)``
    seconds after each log's first message (either None: open-ended).
    """

    config: Mapping[str, Any] | None = None
    profile: str | None = None
    names: tuple[str, ...] | None = None
    settings: Mapping[str, SettingValue] | None = None
    keep_series: bool = False
    require_truth: bool = True
    fault_free_without_truth: bool = False
    time_range_s: tuple[float | None, float | None] | None = None


FAULT_FREE_FLAG = "--fault-free"
"""The ``evaluate`` option that scores logs without ground truth as fault-free."""


class _RunSink:
    """A Sink that tracks each detector's blind spans (:class:`BlindTracker`) and, with
    ``keep_series``, keeps its (t, ratio, fault code) where the detector alarmed, plus the
    first instant after each alarm run, and nothing else.

    That is all :func:`~mowerwatch.evaluation.ratios.scaled_alarms` needs at scales >= 1 (an
    alarm at a higher threshold is a subset of the original one), so the result is exact
    while a long quiet log costs almost no memory.
    """

    def __init__(self, keep_series: bool = False) -> None:
        self.keep_series = keep_series
        self.parts: dict[str, list[tuple[I64Array, np.ndarray, I8Array]]] = {}
        self._last_code: dict[str, int] = {}
        self.blind: dict[str, BlindTracker] = {}

    def begin(
        self,
        properties: dict[str, str],
        groups: dict[Group, tuple[str, ...]],
        detectors: list[DetectorInfo],
    ) -> None:
        self.parts = {d.name: [] for d in detectors}
        self._last_code = {d.name: 0 for d in detectors}
        self.blind = {d.name: BlindTracker() for d in detectors}

    def log_inputs(self, chunk: GroupChunk) -> None:
        pass

    def log_detector(self, name: str, out: DetectorOutput) -> None:
        if not len(out):
            return
        self.blind.setdefault(name, BlindTracker()).update(out.t_ns, undecided(out))
        if not self.keep_series:
            return
        codes = out.fault_code
        prev = np.concatenate([[self._last_code.get(name, 0)], codes[:-1]])
        keep = (codes > 0) | (prev > 0)
        self._last_code[name] = int(codes[-1])
        if keep.any():
            self.parts.setdefault(name, []).append(
                (out.t_ns[keep], ratio_of(out)[keep], codes[keep])
            )

    def log_combined(self, t_ns: I64Array, fault_code: I8Array) -> None:
        pass

    def log_issues(self, issues: StreamIssues) -> None:
        pass

    def log_events(self, t_ns: list[int], texts: list[str], levels: list[str]) -> None:
        pass

    def log_truth(self, events: list[TruthEvent]) -> None:
        pass

    def log_properties(self, properties: dict[str, str]) -> None:
        pass

    def close(self) -> None:
        pass

    def blind_spans(self, t_start_ns: int, t_end_ns: int) -> dict[str, list[Span]]:
        """Per detector, its blind spans in the log (:meth:`BlindTracker.spans`)."""
        return {n: tr.spans(t_start_ns, t_end_ns) for n, tr in self.blind.items()}

    def series(self, t_start_ns: int, t_end_ns: int) -> dict[str, RatioSeries]:
        if not self.keep_series:
            return {}
        out: dict[str, RatioSeries] = {}
        for name, parts in self.parts.items():
            if parts:
                t = np.concatenate([p[0] for p in parts])
                r = np.concatenate([p[1] for p in parts])
                c = np.concatenate([p[2] for p in parts]).astype(np.int8)
            else:
                t, r, c = np.empty(0, np.int64), np.empty(0), np.empty(0, np.int8)
            out[name] = RatioSeries(t, r, c, t_start_ns, t_end_ns)
        return out


class _MotionProbe:
    """Collects the moving/standing level from the command group (else the wheel speeds)."""

    def __init__(self) -> None:
        self.cmd_t: list[I64Array] = []
        self.cmd_moving: list[np.ndarray] = []
        self.wheel_t: list[I64Array] = []
        self.wheel_moving: list[np.ndarray] = []

    def __call__(self, batch: Batch) -> None:
        cmd = batch[Group.CMD]
        if len(cmd):
            lin, ang = cmd.col("linear_m_s"), cmd.col("angular_rad_s")
            ok = np.isfinite(lin) | np.isfinite(ang)
            moving = (np.abs(np.nan_to_num(lin)) > MOVING_SPEED_M_S) | (
                np.abs(np.nan_to_num(ang)) > MOVING_YAW_RATE_RAD_S
            )
            self.cmd_t.append(cmd.t_ns[ok])
            self.cmd_moving.append(moving[ok])
        wheels = batch[Group.WHEELS]
        if len(wheels):
            w = wheels.cols("speed_left_rad_s", "speed_right_rad_s")
            valid = np.asarray(np.isfinite(w).all(axis=1), dtype=bool)
            speed = np.abs(w[valid].mean(axis=1)) * WHEEL_RADIUS_M
            self.wheel_t.append(wheels.t_ns[valid])
            self.wheel_moving.append(np.asarray(speed > MOVING_SPEED_M_S, dtype=bool))

    def spans(self, t_end_ns: int) -> list[Span] | None:
        """Driving spans: commands held up to :data:`CMD_MAX_HOLD_NS`, else wheel speeds."""
        if self.cmd_t and sum(len(t) for t in self.cmd_t):
            t = np.concatenate(self.cmd_t)
            m = np.concatenate(self.cmd_moving)
            raw = level_spans(t, m, t_end_ns)
            # cut each held command at CMD_MAX_HOLD_NS after its own sample
            ends = np.concatenate([t[1:], [t_end_ns]])
            stale = ends - t > CMD_MAX_HOLD_NS
            if stale.any():
                cut = [
                    (int(a) + CMD_MAX_HOLD_NS, int(b))
                    for a, b in zip(t[stale & m], ends[stale & m], strict=True)
                ]
                return subtract_spans(raw, cut)
            return raw
        if self.wheel_t and sum(len(t) for t in self.wheel_t):
            return level_spans(
                np.concatenate(self.wheel_t), np.concatenate(self.wheel_moving), t_end_ns
            )
        return None


def thesis_settings(alpha: float) -> dict[str, SettingValue]:
    """Detector settings of the thesis test: Gaussian residual evaluation at ``alpha``."""
    if not 0.0 < alpha < 1.0:
        raise ConfigError(f"--alpha must be between 0 and 1, got {alpha}")
    return {"evaluation": "gaussian", "alpha": alpha}


def config_with_settings(
    config: Mapping[str, Any] | None,
    settings: Mapping[str, SettingValue] | None,
    names: Sequence[str] | None = None,
) -> dict[str, Any]:
    """A copy of a ``mower.toml`` mapping in which each detector table of ``names`` (default:
    every registered detector) holds ``settings`` where it does not set them itself (a
    setting in the file wins; a table is created for a detector that has none)."""
    out: dict[str, Any] = copy.deepcopy(dict(config or {}))
    if not settings:
        return out
    for name in names or list(REGISTRY):
        table = out.get(name)
        table = dict(table) if isinstance(table, Mapping) else {}
        for key, value in settings.items():
            table.setdefault(key, value)
        out[name] = table
    return out


def build_detectors(
    available: Mapping[Group, tuple[str, ...]],
    spec: RunSpec = RunSpec(),
    source: Source | None = None,
) -> tuple[list[Detector], dict[str, str]]:
    """The detectors of a run (:func:`mowerwatch.engine.setup.make_detectors` on the spec's
    config with its settings filled in, at the ``source``'s sample rates) and those
    skipped, with the reason."""
    from mowerwatch.engine.setup import make_detectors, source_rates

    config = config_with_settings(spec.config, spec.settings, spec.names)
    rates = source_rates(source) if source is not None else None
    return make_detectors(available, config, spec.names, rates=rates)


def _truth_of(
    path: Path, from_source: list[TruthEvent], has_topic: bool
) -> list[TruthEvent] | None:
    """The log's truth: the source's (truth topic), else its sidecar; None when it has
    neither."""
    side = sidecar_path(path)
    if from_source or has_topic:
        return from_source
    if side.exists():
        return load_truth(side)
    return None


def no_truth_error(path: Path) -> NoTruthError:
    """The one-line error for a log without ground truth, naming :data:`FAULT_FREE_FLAG`."""
    return NoTruthError(
        f"{path} has no ground truth (no /mowerwatch/truth topic, no sidecar "
        f"{sidecar_path(path).name}); to score it as fault-free, pass {FAULT_FREE_FLAG}"
    )


def run_source(
    source: Source,
    detectors: Sequence[Detector],
    *,
    skipped: Mapping[str, str] | None = None,
    truth_path: Path | None = None,
    keep_series: bool = False,
    require_truth: bool = True,
    fault_free_without_truth: bool = False,
    restart_gap_ns: int | None = RESTART_GAP_NS,
) -> LogRun:
    """Replay a source through detectors and keep alarms, truth and motion.

    Truth: the source's own (truth topic), else the sidecar of the log file ``truth_path``;
    a log file with neither raises :class:`NoTruthError` with ``require_truth``, unless
    ``fault_free_without_truth``: then it is scored as fault-free and the run is marked
    ``fault_free_assumed``. Without ``truth_path`` (an in-memory source, e.g. the simulator)
    the source's truth is taken as complete, even when empty. ``restart_gap_ns``: as for
    :func:`~mowerwatch.engine.replay.replay`.
    """
    from mowerwatch.engine.replay import replay

    probe = _MotionProbe()
    sink = _RunSink(keep_series)
    result = replay(
        source,
        detectors,
        sink,
        skipped=dict(skipped or {}),
        on_batch=probe,
        restart_gap_ns=restart_gap_ns,
    )
    if result.t_start_ns is None or result.t_end_ns is None:
        raise MowerwatchError(f"{source.name} holds no samples")
    truth = list(result.truth)
    assumed = False
    if truth_path is not None:
        has_topic = any(ts.group == "truth" for ts in result.topic_stats)
        found = _truth_of(truth_path, truth, has_topic)
        if found is None and require_truth and not fault_free_without_truth:
            raise no_truth_error(truth_path)
        assumed = found is None
        truth = found or []
    return LogRun(
        log=truth_path.name if truth_path is not None else source.name,
        t_start_ns=result.t_start_ns,
        t_end_ns=result.t_end_ns,
        truth=truth,
        driving=probe.spans(result.t_end_ns),
        detector_alarms=dict(result.detector_alarms),
        combined=list(result.alarms),
        skipped=dict(result.skipped),
        series=sink.series(result.t_start_ns, result.t_end_ns),
        blind=sink.blind_spans(result.t_start_ns, result.t_end_ns),
        fault_free_assumed=assumed,
        in_combined=tuple(d.name for d in detectors if d.in_combined),
        warnings=list(result.warnings),
    )


def run_log(path: Path, spec: RunSpec = RunSpec()) -> LogRun:
    """Open a log, build the detectors (:func:`build_detectors`) and :func:`run_source`."""
    from mowerwatch.sources.mounting import apply_config_mount
    from mowerwatch.sources.rosbag_source import open_log

    source = open_log(path, spec.profile, time_range_s=spec.time_range_s)
    apply_config_mount(source, spec.config)  # as replay does
    detectors, skipped = build_detectors(source.available, spec, source)
    run = run_source(
        source,
        detectors,
        skipped=skipped,
        truth_path=path,
        keep_series=spec.keep_series,
        require_truth=spec.require_truth,
        fault_free_without_truth=spec.fault_free_without_truth,
    )
    if source.window_ns is not None:
        run.time_range_s = spec.time_range_s
    return run


def default_executor(max_workers: int | None = None) -> ProcessPoolExecutor:
    """A process pool with ``max_workers`` processes (default: ``os.cpu_count()``)."""
    return ProcessPoolExecutor(max_workers=max_workers or os.cpu_count() or 1)


@contextmanager
def executor_scope(executor: Executor | None, n_tasks: int) -> Iterator[Executor | None]:
    """``executor`` itself (left running), or for ``None`` a :func:`default_executor` with
    ``min(os.cpu_count(), n_tasks)`` processes, shut down on exit (without waiting for
    queued work when the body raises); ``None`` (run in this process) when that would be a
    single worker."""
    if executor is not None:
        yield executor
        return
    workers = min(os.cpu_count() or 1, n_tasks)
    if workers <= 1:
        yield None
        return
    pool = default_executor(workers)
    try:
        yield pool
    except BaseException:  # an error or Ctrl-C: do not wait for the queued replays
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


LogProgress = Callable[[int, int, Path], None]
"""``(i, n, path)``: log ``i`` of ``n`` (from 1) is handed to the executor."""
RunProgress = Callable[[int, int, LogRun], None]
"""``(i, n, run)``: run ``i`` of ``n`` is back (called in input order)."""


def run_logs(
    paths: Sequence[Path],
    spec: RunSpec = RunSpec(),
    *,
    executor: Executor | None = None,
    on_submit: LogProgress | None = None,
    on_done: RunProgress | None = None,
) -> list[LogRun]:
    """:func:`run_log` of every path with ``spec``, run by ``executor`` (see
    :func:`executor_scope` for the default), in the order of ``paths``. The first error
    (e.g. :class:`NoTruthError`) is raised here and cancels the replays not yet started."""
    paths = list(paths)
    n = len(paths)
    out: list[LogRun] = []
    with executor_scope(executor, n) as pool:
        if pool is None:
            for i, p in enumerate(paths, 1):
                if on_submit is not None:
                    on_submit(i, n, p)
                out.append(run_log(p, spec))
                if on_done is not None:
                    on_done(i, n, out[-1])
            return out
        futures: list[Future[LogRun]] = []
        for i, p in enumerate(paths, 1):
            if on_submit is not None:
                on_submit(i, n, p)
            futures.append(pool.submit(run_log, p, spec))
        try:
            for i, fut in enumerate(futures, 1):
                out.append(fut.result())
                if on_done is not None:
                    on_done(i, n, out[-1])
        finally:
            for fut in futures:
                fut.cancel()
    return out


def _in_combined(name: str, members: Sequence[str] | None = None) -> bool:
    """Whether a detector counts in the combined decision: in ``members`` (a run's
    :attr:`LogRun.in_combined`) when given, else its class's default (unregistered ones
    do)."""
    if members is not None:
        return name in members
    cls = REGISTRY.get(name)
    return cls.in_combined if cls is not None else True


def score_runs(
    runs: Sequence[LogRun],
    rules: MatchRules = MatchRules(),
    *,
    scales: Mapping[str, float] | None = None,
    settings: dict[str, Any] | None = None,
) -> Evaluation:
    """Score every detector (and ``combined``) of every run.

    With ``scales``, each detector's alarms are recomputed at its threshold scale from the
    kept series, and ``combined`` is the union of the scaled alarms of the detectors that
    count in the combined decision (``in_combined``). Blind time: each detector's from the
    run (a threshold scale does not change it); ``combined`` is blind where every detector
    that counts in it is (:func:`~mowerwatch.evaluation.blind.blind_of_combined`). Runs
    without blind spans (``LogRun.blind`` empty) score without blind time.
    """
    scores: list[LogScore] = []
    for r in runs:
        blind: dict[str, list[Span] | None] = {}
        if r.blind:
            blind = dict(r.blind)
            blind[COMBINED] = blind_of_combined(
                [s for n, s in r.blind.items() if _in_combined(n, r.in_combined)],
                r.t_start_ns,
                r.t_end_ns,
            )
        per_det: dict[str, list[AlarmInterval]] = dict(r.detector_alarms)
        combined = r.combined
        if scales is not None:
            per_det = {n: scaled_alarms(s, scales.get(n, 1.0)) for n, s in r.series.items()}
            combined = [
                a for n, alarms in per_det.items() if _in_combined(n, r.in_combined) for a in alarms
            ]
        for name, alarms in [*per_det.items(), (COMBINED, combined)]:
            scores.append(
                score_log(
                    alarms,
                    r.truth,
                    r.t_start_ns,
                    r.t_end_ns,
                    rules=rules,
                    driving=r.driving,
                    log=r.log,
                    detector=name,
                    blind=blind.get(name),
                )
            )
    ev = aggregate(scores, rules, settings)
    assumed = [r.log for r in runs if r.fault_free_assumed]
    if assumed:
        ev.settings["fault_free_assumed"] = assumed
    by_log = {r.log: r for r in runs}
    for entry in ev.logs:
        run = by_log.get(entry["log"])
        if run is None:
            continue
        entry["truth"] = "assumed fault-free" if run.fault_free_assumed else "given"
        if run.time_range_s is not None:
            entry["time_range_s"] = list(run.time_range_s)
        entry["warnings"] = list(run.warnings)
    return ev
