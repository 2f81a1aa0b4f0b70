"""The whole ``mowerwatch evaluate`` job without printing: replay, tune, replay, score; and
the tuned ``mower.toml`` of ``--write-config``."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import replace
from pathlib import Path
from typing import Any

from mowerwatch.errors import ConfigError
from mowerwatch.evaluation.aggregate import Evaluation
from mowerwatch.evaluation.matching import MatchRules
from mowerwatch.evaluation.runs import (
    LogRun,
    RunSpec,
    executor_scope,
    run_logs,
    score_runs,
    thesis_settings,
)
from mowerwatch.evaluation.tuning import ExactChoice, config_with_scales, tune_scales_exact


def load_config_file(path: Path | None) -> dict[str, Any] | None:
    """The tables of a ``mower.toml`` (None without a path)."""
    if path is None:
        return None
    from mowerwatch.config import load_config

    return dict(load_config(path))


def evaluate_logs(
    logs: Sequence[Path],
    *,
    config_path: Path | None = None,
    profile: str | None = None,
    names: Sequence[str] | None = None,
    alpha: float | None = None,
    far_per_hour: float | None = None,
    tune_on: Sequence[Path] = (),
    rules: MatchRules = MatchRules(),
    executor: Executor | None = None,
    echo: Callable[[str], None] = lambda _s: None,
    fault_free_without_truth: bool = False,
    time_range_s: tuple[float | None, float | None] | None = None,
) -> tuple[Evaluation, dict[str, ExactChoice]]:
    """Score ``logs`` (what ``mowerwatch evaluate`` prints and writes).

    ``alpha``: run the thesis's Gaussian test at that per-sample false-alarm probability
    (:func:`~mowerwatch.evaluation.runs.thesis_settings`). With ``far_per_hour``: tune each
    detector's ``threshold_scale`` on ``tune_on`` (else on the logs without truth events) by
    re-running it (:func:`~mowerwatch.evaluation.tuning.tune_scales_exact`), then replay
    ``logs`` with the tuned scales and score those runs. ``executor`` runs the replays
    (default: a process pool, see :func:`~mowerwatch.evaluation.runs.executor_scope`);
    ``echo`` gets one progress line per replay and per tuning round.
    ``fault_free_without_truth``: a log without ground truth is scored as fault-free (the
    result lists it under ``settings["fault_free_assumed"]``) instead of raising
    :class:`~mowerwatch.evaluation.runs.NoTruthError`. ``time_range_s``: replay only
    ``(start, end)`` seconds after each log's first message (either None: open-ended).
    """
    if far_per_hour is not None and far_per_hour < 0:
        raise ConfigError(f"--far-per-hour must be >= 0, got {far_per_hour}")
    config = load_config_file(config_path)
    spec = RunSpec(
        config=config,
        profile=profile,
        names=tuple(names) if names else None,
        settings=thesis_settings(alpha) if alpha is not None else None,
        keep_series=far_per_hour is not None,
        fault_free_without_truth=fault_free_without_truth,
        time_range_s=time_range_s,
    )
    settings: dict[str, Any] = {
        "alpha": alpha,
        "far_per_hour": far_per_hour,
        "config": str(config_path) if config_path else None,
        "fault_free_without_truth": fault_free_without_truth,
    }
    if time_range_s is not None and time_range_s != (None, None):
        settings["time_range_s"] = list(time_range_s)

    def progress(tag: str) -> Callable[[int, int, Path], None]:
        return lambda i, n, p: echo(f"[{tag}{i}/{n}] replaying {p}")

    def report(k: int, trial: Mapping[str, float], fas: Mapping[str, int]) -> None:
        echo(f"[tune round {k}] " + ", ".join(f"{n} x{trial[n]:.3g}: {fas[n]} FA" for n in fas))

    choices: dict[str, ExactChoice] = {}
    with executor_scope(executor, max(len(logs), len(tune_on))) as pool:
        if far_per_hour is None:
            runs = run_logs(logs, spec, executor=pool, on_submit=progress(""))
        else:
            at_one: list[LogRun]
            if tune_on:
                tune_paths = list(tune_on)
                at_one = run_logs(
                    tune_paths,
                    replace(spec, require_truth=False),
                    executor=pool,
                    on_submit=progress("tune "),
                )
            else:
                first = run_logs(logs, spec, executor=pool, on_submit=progress("scale 1: "))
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
                spec=spec,
                at_one=at_one,
                executor=pool,
                on_round=report,
            )
            settings["threshold_scales"] = {n: c.to_dict() for n, c in choices.items()}
            settings["tuned_on"] = [r.log for r in at_one]
            tuned = replace(
                spec, config=config_with_scales(config, {n: c.scale for n, c in choices.items()})
            )
            runs = run_logs(logs, tuned, executor=pool, on_submit=progress("tuned: "))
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
        load_config_file(config_path) or {}, {n: c.scale for n, c in choices.items()}
    )
    if alpha is not None:
        for name in choices:
            config[name].update({"evaluation": "gaussian", "alpha": float(alpha)})
    write_config(path, config)
