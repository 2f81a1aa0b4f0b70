"""``mowerwatch evaluate``: score every detector against ground truth.

The work is split so that scripts can reuse it: :func:`run_log` replays one log and keeps
what scoring needs (:class:`LogRun`); :func:`tune_scales` estimates per-detector threshold
scales from recorded ratios and :func:`tune_scales_exact` finds them by re-running the
detectors at ``threshold_scale`` (:mod:`mowerwatch.tuning`); :func:`score_runs` turns runs into an
:class:`~mowerwatch.scoring.Evaluation`. The matching rule is in :mod:`mowerwatch.scoring`
and ``docs/evaluation.md``.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import typer

from mowerwatch.alarms import AlarmInterval
from mowerwatch.cli import guarded
from mowerwatch.detectors import REGISTRY
from mowerwatch.detectors.base import Detector, DetectorOutput, SettingValue
from mowerwatch.errors import ConfigError, MowerwatchError
from mowerwatch.scoring import (
    COMBINED,
    NS_PER_S,
    Evaluation,
    LogScore,
    MatchRules,
    RatioSeries,
    ScaleChoice,
    Span,
    aggregate,
    driving_spans,
    evaluation_table,
    ratio_of,
    scaled_alarms,
    score_log,
    tune_threshold_scale,
)
from mowerwatch.signals import WHEEL_RADIUS_M, Batch, Group, GroupChunk, I8Array, I64Array
from mowerwatch.sinks.base import DetectorInfo, StreamIssues
from mowerwatch.sources.base import Source
from mowerwatch.truth import TruthEvent, load_truth, sidecar_path
from mowerwatch.tuning import ExactChoice, config_with_scales, search_threshold_scales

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
    neither commands nor wheel speeds). ``series``: per detector, only when kept.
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


class _SeriesSink:
    """A Sink that keeps each detector's (t, ratio, fault code) where the detector alarmed,
    plus the first instant after each alarm run, and nothing else.

    That is all :func:`~mowerwatch.scoring.scaled_alarms` needs at scales >= 1 (an alarm at a
    higher threshold is a subset of the original one), so the result is exact while a long
    quiet log costs almost no memory.
    """

    def __init__(self) -> None:
        self.parts: dict[str, list[tuple[I64Array, np.ndarray, I8Array]]] = {}
        self._last_code: dict[str, int] = {}

    def begin(
        self,
        properties: dict[str, str],
        groups: dict[Group, tuple[str, ...]],
        detectors: list[DetectorInfo],
    ) -> None:
        self.parts = {d.name: [] for d in detectors}
        self._last_code = {d.name: 0 for d in detectors}

    def log_inputs(self, chunk: GroupChunk) -> None:
        pass

    def log_detector(self, name: str, out: DetectorOutput) -> None:
        if not len(out):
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

    def series(self, t_start_ns: int, t_end_ns: int) -> dict[str, RatioSeries]:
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
            raw = driving_spans(t, m, t_end_ns)
            # cut each held command at CMD_MAX_HOLD_NS after its own sample
            ends = np.concatenate([t[1:], [t_end_ns]])
            stale = ends - t > CMD_MAX_HOLD_NS
            if stale.any():
                cut = [
                    (int(a) + CMD_MAX_HOLD_NS, int(b))
                    for a, b in zip(t[stale & m], ends[stale & m], strict=True)
                ]
                return _subtract(raw, cut)
            return raw
        if self.wheel_t and sum(len(t) for t in self.wheel_t):
            return driving_spans(
                np.concatenate(self.wheel_t), np.concatenate(self.wheel_moving), t_end_ns
            )
        return None


def _subtract(spans: list[Span], holes: list[Span]) -> list[Span]:
    """Spans minus (sorted, disjoint) holes."""
    out: list[Span] = []
    for a, b in spans:
        cur = a
        for h0, h1 in holes:
            if h1 <= cur or h0 >= b:
                continue
            if h0 > cur:
                out.append((cur, h0))
            cur = max(cur, h1)
        if cur < b:
            out.append((cur, b))
    return out


def thesis_settings(alpha: float) -> dict[str, SettingValue]:
    """Detector settings of the thesis test: Gaussian residual evaluation at ``alpha``."""
    if not 0.0 < alpha < 1.0:
        raise ConfigError(f"--alpha must be between 0 and 1, got {alpha}")
    return {"evaluation": "gaussian", "alpha": alpha}


def build_detectors(
    available: Mapping[Group, tuple[str, ...]],
    config: Mapping[str, Any] | None,
    names: Sequence[str] | None,
    settings: Mapping[str, SettingValue] | None = None,
) -> tuple[list[Detector], dict[str, str]]:
    """The engine's detector set; with ``settings`` (e.g. :func:`thesis_settings`) given
    to every detector that has them, under its own table's settings."""
    from mowerwatch.engine.setup import make_detectors

    return make_detectors(available, config, names, overrides=settings)


def _truth_of(path: Path, from_source: list[TruthEvent], has_topic: bool) -> list[TruthEvent]:
    side = sidecar_path(path)
    if from_source or has_topic:
        return from_source
    if side.exists():
        return load_truth(side)
    raise NoTruthError(
        f"{path} has no ground truth: no /mowerwatch/truth topic and no sidecar {side.name}"
    )


def run_source(
    source: Source,
    detectors: Sequence[Detector],
    *,
    skipped: Mapping[str, str] | None = None,
    truth_path: Path | None = None,
    keep_series: bool = False,
    require_truth: bool = True,
) -> LogRun:
    """Replay a source through detectors and keep alarms, truth and motion.

    Truth: the source's own (truth topic), else the sidecar of the log file ``truth_path``;
    with ``require_truth`` a log file with neither raises :class:`NoTruthError`. Without
    ``truth_path`` (an in-memory source, e.g. the simulator) the source's truth is taken as
    complete, even when empty.
    """
    from mowerwatch.engine.replay import replay

    probe = _MotionProbe()
    sink = _SeriesSink() if keep_series else None
    result = replay(source, detectors, sink, skipped=dict(skipped or {}), on_batch=probe)
    if result.t_start_ns is None or result.t_end_ns is None:
        raise MowerwatchError(f"{source.name} holds no samples")
    truth = list(result.truth)
    if require_truth and truth_path is not None:
        has_topic = any(ts.group == "truth" for ts in result.topic_stats)
        truth = _truth_of(truth_path, truth, has_topic)
    return LogRun(
        log=truth_path.name if truth_path is not None else source.name,
        t_start_ns=result.t_start_ns,
        t_end_ns=result.t_end_ns,
        truth=truth,
        driving=probe.spans(result.t_end_ns),
        detector_alarms=dict(result.detector_alarms),
        combined=list(result.alarms),
        skipped=dict(result.skipped),
        series=sink.series(result.t_start_ns, result.t_end_ns) if sink is not None else {},
    )


def run_log(
    path: Path,
    *,
    config: Mapping[str, Any] | None = None,
    profile: str | None = None,
    names: Sequence[str] | None = None,
    settings: Mapping[str, SettingValue] | None = None,
    keep_series: bool = False,
    require_truth: bool = True,
) -> LogRun:
    """Open a log, build the detectors (see :func:`build_detectors`) and :func:`run_source`."""
    from mowerwatch.sources.rosbag_source import open_log

    source = open_log(path, profile)
    detectors, skipped = build_detectors(source.available, config, names, settings)
    return run_source(
        source,
        detectors,
        skipped=skipped,
        truth_path=path,
        keep_series=keep_series,
        require_truth=require_truth,
    )


def _with_events(s: RatioSeries, events: list[TruthEvent]) -> RatioSeries:
    return RatioSeries(s.t_ns, s.ratio, s.fault_code, s.t_start_ns, s.t_end_ns, tuple(events))


def tune_scales(
    runs: Sequence[LogRun], target_per_h: float, rules: MatchRules = MatchRules()
) -> dict[str, ScaleChoice]:
    """Per detector, the threshold scale meeting ``target_per_h`` false alarms per hour on
    the fault-free time of ``runs`` (which must have been run with ``keep_series``)."""
    names: list[str] = []
    for r in runs:
        names += [n for n in r.series if n not in names]
    return {
        n: tune_threshold_scale(
            [_with_events(r.series[n], r.truth) for r in runs if n in r.series],
            target_per_h,
            rules,
        )
        for n in names
    }


def _in_combined(name: str) -> bool:
    """Whether a detector counts in the combined decision (unregistered ones do)."""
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
    count in the combined decision (``in_combined``).
    """
    scores: list[LogScore] = []
    for r in runs:
        per_det: dict[str, list[AlarmInterval]] = dict(r.detector_alarms)
        combined = r.combined
        if scales is not None:
            per_det = {n: scaled_alarms(s, scales.get(n, 1.0)) for n, s in r.series.items()}
            combined = [a for n, alarms in per_det.items() if _in_combined(n) for a in alarms]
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
                )
            )
    return aggregate(scores, rules, settings)


def _load_config(path: Path | None) -> dict[str, Any] | None:
    if path is None:
        return None
    from mowerwatch.config import load_config

    return dict(load_config(path))


def tune_scales_exact(
    paths: Sequence[Path],
    target_per_h: float,
    rules: MatchRules = MatchRules(),
    *,
    config: Mapping[str, Any] | None = None,
    profile: str | None = None,
    names: Sequence[str] | None = None,
    settings: Mapping[str, SettingValue] | None = None,
    at_one: Sequence[LogRun] | None = None,
    echo: Callable[[str], None] = lambda _s: None,
) -> dict[str, ExactChoice]:
    """Per detector, the threshold scale meeting ``target_per_h`` false alarms per fault-free
    hour on the logs ``paths``, found by re-running every detector with ``threshold_scale``
    (:func:`mowerwatch.tuning.search_threshold_scales`). The search starts at the
    ratio-scaling estimate (:func:`tune_scales`) of the runs at scale 1 (``at_one``, which
    must have ``keep_series``; replayed here when not given)."""
    if at_one is None:
        at_one = [
            run_log(
                p,
                config=config,
                profile=profile,
                names=names,
                settings=settings,
                keep_series=True,
                require_truth=False,
            )
            for p in paths
        ]
    estimates = tune_scales(at_one, target_per_h, rules)
    base = score_runs(at_one, rules)
    dets = [n for n in estimates if n in base.detectors]
    if not dets:
        return {}
    fault_free_h = base.detectors[dets[0]].all.fault_free_h

    def false_alarms_at(trial: Mapping[str, float]) -> dict[str, int]:
        cfg = config_with_scales(config, trial)
        runs = [
            run_log(
                p, config=cfg, profile=profile, names=names, settings=settings, require_truth=False
            )
            for p in paths
        ]
        ev = score_runs(runs, rules)
        return {n: ev.detectors[n].all.false_alarms for n in dets}

    def report(k: int, trial: Mapping[str, float], fas: Mapping[str, int]) -> None:
        echo(f"[tune round {k}] " + ", ".join(f"{n} x{trial[n]:.3g}: {fas[n]} FA" for n in dets))

    return search_threshold_scales(
        false_alarms_at,
        dets,
        target_per_h,
        fault_free_h,
        at_one={n: base.detectors[n].all.false_alarms for n in dets},
        start={n: estimates[n].scale for n in dets},
        on_round=report,
    )


def evaluate_paths(
    logs: Sequence[Path],
    *,
    config_path: Path | None = None,
    profile: str | None = None,
    names: Sequence[str] | None = None,
    alpha: float | None = None,
    far_per_hour: float | None = None,
    tune_on: Sequence[Path] = (),
    rules: MatchRules = MatchRules(),
    echo: Callable[[str], None] = lambda _s: None,
) -> tuple[Evaluation, dict[str, ExactChoice]]:
    """The whole ``evaluate`` job without printing the table.

    With ``far_per_hour``: tune each detector's ``threshold_scale`` on ``tune_on`` (else on
    the logs without truth events) by re-running it (:func:`tune_scales_exact`), then replay
    ``logs`` with the tuned scales and score those runs.
    """
    if far_per_hour is not None and far_per_hour < 0:
        raise ConfigError(f"--far-per-hour must be >= 0, got {far_per_hour}")
    config = _load_config(config_path)
    det_settings = thesis_settings(alpha) if alpha is not None else None
    settings: dict[str, Any] = {
        "alpha": alpha,
        "far_per_hour": far_per_hour,
        "config": str(config_path) if config_path else None,
    }

    def replay_logs(cfg: Mapping[str, Any] | None, tag: str) -> list[LogRun]:
        out: list[LogRun] = []
        for i, p in enumerate(logs, 1):
            echo(f"[{tag}{i}/{len(logs)}] replaying {p}")
            out.append(
                run_log(
                    p,
                    config=cfg,
                    profile=profile,
                    names=names,
                    settings=det_settings,
                    keep_series=far_per_hour is not None,
                )
            )
        return out

    choices: dict[str, ExactChoice] = {}
    if far_per_hour is None:
        runs = replay_logs(config, "")
    else:
        if tune_on:
            tune_paths = list(tune_on)
            at_one = []
            for i, p in enumerate(tune_paths, 1):
                echo(f"[tune {i}/{len(tune_paths)}] replaying {p}")
                at_one.append(
                    run_log(
                        p,
                        config=config,
                        profile=profile,
                        names=names,
                        settings=det_settings,
                        keep_series=True,
                        require_truth=False,
                    )
                )
        else:
            first = replay_logs(config, "scale 1: ")
            pairs = [(p, r) for p, r in zip(logs, first, strict=True) if not r.truth]
            if not pairs:
                raise ConfigError(
                    "--far-per-hour needs fault-free logs to set thresholds on: pass "
                    "--tune-on LOG (or include logs whose truth has no events)"
                )
            tune_paths = [p for p, _ in pairs]
            at_one = [r for _, r in pairs]
        choices = tune_scales_exact(
            tune_paths,
            far_per_hour,
            rules,
            config=config,
            profile=profile,
            names=names,
            settings=det_settings,
            at_one=at_one,
            echo=echo,
        )
        settings["threshold_scales"] = {n: c.to_dict() for n, c in choices.items()}
        settings["tuned_on"] = [r.log for r in at_one]
        runs = replay_logs(
            config_with_scales(config, {n: c.scale for n, c in choices.items()}), "tuned: "
        )
    settings["skipped"] = {n: why for r in runs for n, why in r.skipped.items()}
    for name, why in settings["skipped"].items():
        echo(f"skipped detector {name}: {why}")
    return score_runs(runs, rules, settings=settings), choices


def write_tuned_config(
    path: Path,
    config_path: Path | None,
    choices: Mapping[str, ExactChoice],
    alpha: float | None = None,
) -> None:
    """Save ``config_path``'s tables (or none) with each detector's tuned ``threshold_scale``
    as a ``mower.toml`` at ``path`` (``replay --config path`` then uses them). With
    ``alpha``, the scales were tuned on the thesis's Gaussian test, and each table also gets
    ``evaluation = "gaussian"`` and ``alpha``, so the replay evaluates the same way."""
    from mowerwatch.config import write_config

    config = config_with_scales(
        _load_config(config_path) or {}, {n: c.scale for n, c in choices.items()}
    )
    if alpha is not None:
        for name in choices:
            config[name].update({"evaluation": "gaussian", "alpha": float(alpha)})
    write_config(path, config)


def register(app: typer.Typer) -> None:
    """Add the ``evaluate`` command."""

    @app.command(
        "evaluate",
        help=(
            "Score every detector against the ground truth of simulated or labelled logs: "
            "detected/missed per fault case, detection delay, false alarms per fault-free "
            "hour (matching rule: docs/evaluation.md).\n\n"
            "Truth comes from the log's /mowerwatch/truth topic or its <log>.truth.json "
            "sidecar.\n\n"
            "Examples:\n\n"
            "  mowerwatch evaluate suite/*.bag --config mower.toml --json eval.json\n\n"
            "  mowerwatch evaluate suite/*.bag --config mower.toml --alpha 0.05 "
            "--far-per-hour 0.1 --tune-on faultfree.bag"
        ),
    )
    @guarded
    def evaluate_cmd(
        logs: list[Path] = typer.Argument(..., metavar="LOG...", help="Logs with ground truth."),
        config: Path | None = typer.Option(
            None, "--config", metavar="FILE", help="Calibration file from `mowerwatch calibrate`."
        ),
        profile: str | None = typer.Option(
            None, "--profile", metavar="NAME", help="Profile name or TOML file; default: detect."
        ),
        json_out: Path | None = typer.Option(
            None, "--json", metavar="FILE", help="Write the results here."
        ),
        detector: list[str] = typer.Option(
            [], "--detector", "-d", metavar="NAME", help="Score only this detector (repeatable)."
        ),
        alpha: float | None = typer.Option(
            None,
            "--alpha",
            metavar="A",
            help="Use the thesis's Gaussian test with this false-alarm probability per sample "
            "(thesis: 0.05) in every detector that supports it.",
        ),
        far_per_hour: float | None = typer.Option(
            None,
            "--far-per-hour",
            metavar="X",
            help="Tune each detector's threshold_scale (re-running it on the tuning logs) to "
            "the smallest scale with at most this many false alarms per fault-free hour, then "
            "score at those scales (combines with --alpha).",
        ),
        write_config_out: Path | None = typer.Option(
            None,
            "--write-config",
            metavar="FILE",
            help="With --far-per-hour: save --config's tables plus the tuned threshold_scale "
            "per detector as a mower.toml (for `replay --config FILE`).",
        ),
        tune_on: list[Path] = typer.Option(
            [],
            "--tune-on",
            metavar="LOG",
            help="Fault-free log for --far-per-hour (repeatable).",
        ),
        merge_gap: float = typer.Option(
            0.5, "--merge-gap", metavar="S", help="Alarms closer than this merge, s."
        ),
        tolerance: float = typer.Option(
            0.1, "--tolerance", metavar="S", help="An alarm this early still counts, s."
        ),
        grace: float = typer.Option(
            1.0, "--grace", metavar="S", help="An alarm this late still counts, s."
        ),
        events: bool = typer.Option(
            True, "--events/--no-events", help="Per-event detail in the JSON."
        ),
    ) -> None:
        from rich.console import Console

        if write_config_out is not None and far_per_hour is None:
            raise ConfigError("--write-config needs --far-per-hour (it saves the tuned scales)")
        if min(merge_gap, tolerance, grace) < 0:
            raise ConfigError("--merge-gap, --tolerance and --grace must be >= 0")
        rules = MatchRules(
            merge_gap_ns=round(merge_gap * NS_PER_S),
            tolerance_before_ns=round(tolerance * NS_PER_S),
            grace_ns=round(grace * NS_PER_S),
        )
        ev, choices = evaluate_paths(
            logs,
            config_path=config,
            profile=profile,
            names=detector or None,
            alpha=alpha,
            far_per_hour=far_per_hour,
            tune_on=tune_on,
            rules=rules,
            echo=lambda s: typer.echo(s, err=True),
        )
        console = Console(width=None if sys.stdout.isatty() else 110)
        console.print(evaluation_table(ev, title="mowerwatch evaluate"))
        for name, c in choices.items():
            rate = c.false_alarms_per_h
            console.print(
                f"{name}: threshold_scale {c.scale:.3g} (re-run on the tuning logs: "
                f"{c.false_alarms} false alarms in {c.fault_free_h:.2f} fault-free h"
                + (f", {rate:.2f}/h" if rate is not None else "")
                + f"; x{c.lower:.3g} failed; ratio estimate x{c.estimate:.3g})"
            )
        if write_config_out is not None:
            write_tuned_config(write_config_out, config, choices, alpha)
            typer.echo(
                f"tuned config written to {write_config_out}"
                + (f" (Gaussian test, alpha {alpha:g})" if alpha is not None else "")
            )
        if json_out is not None:
            try:
                json_out.write_text(json.dumps(ev.to_dict(events=events), indent=2) + "\n")
            except OSError as err:
                raise MowerwatchError(f"cannot write {json_out}: {err}") from err
            typer.echo(f"results written to {json_out}")
