"""``mowerwatch evaluate``: score every detector against ground truth.

Options, printing and exit codes only; the work is :func:`mowerwatch.evaluation.job.evaluate_logs`
(runs, matching, tuning in :mod:`mowerwatch.evaluation`; the matching rule in
``docs/evaluation.md``). Heavy imports happen when the command runs.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer

from mowerwatch.cli import guarded
from mowerwatch.errors import ConfigError, MowerwatchError


def register(app: typer.Typer) -> None:
    """Add the ``evaluate`` command."""

    @app.command(
        "evaluate",
        help=(
            "Score every detector against the ground truth of simulated or labelled logs: "
            "detected/missed per fault case, detection delay, false alarms per fault-free "
            "hour (matching rule: docs/evaluation.md); then, for the combined decision (or "
            "each --breakdown detector), first labels per case, the confusion matrix of first "
            "labels, detection within 0.5 s / 1 s by event size; and each detector's blind "
            "time.\n\n"
            "Truth comes from the log's /mowerwatch/truth topic or its <log>.truth.json "
            "sidecar; a log with neither is an error, unless --fault-free: then it is scored "
            "as fault-free (false alarms per hour, by situation, and blind time), and the "
            "output names it.\n\n"
            "Examples:\n\n"
            "  mowerwatch evaluate suite/*.bag --config mower.toml --json eval.json\n\n"
            "  mowerwatch calibrate field.bag --end 300 --out mower.toml\n"
            "  mowerwatch evaluate field.bag --start 300 --config mower.toml --fault-free\n\n"
            "  mowerwatch evaluate suite/*.bag --config mower.toml --alpha 0.05 "
            "--far-per-hour 0.1 --tune-on faultfree.bag"
        ),
    )
    @guarded
    def evaluate_cmd(
        logs: list[Path] = typer.Argument(
            ..., metavar="LOG...", help="Logs with ground truth (or fault-free: --fault-free)."
        ),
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
        breakdown: list[str] = typer.Option(
            [],
            "--breakdown",
            metavar="NAME",
            help="Print first labels, confusion matrix and detection by size for this "
            "detector (repeatable; default: combined).",
        ),
        fault_free: bool = typer.Option(
            False,
            "--fault-free",
            help="Score a log without ground truth (no truth topic, no sidecar) as fault-free "
            "instead of refusing it; the output lists the logs so taken.",
        ),
        start: float | None = typer.Option(
            None,
            "--start",
            metavar="S",
            help="Score each log only from this many seconds after its first message.",
        ),
        end: float | None = typer.Option(
            None,
            "--end",
            metavar="S",
            help="Score each log only up to this many seconds after its first message.",
        ),
    ) -> None:
        from rich.console import Console

        from mowerwatch.evaluation.job import evaluate_logs, write_tuned_config
        from mowerwatch.evaluation.matching import NS_PER_S, MatchRules
        from mowerwatch.evaluation.render import (
            assumed_fault_free_line,
            breakdown_tables,
            evaluation_table,
            log_warning_lines,
            rich_table,
        )

        if write_config_out is not None and far_per_hour is None:
            raise ConfigError("--write-config needs --far-per-hour (it saves the tuned scales)")
        if min(merge_gap, tolerance, grace) < 0:
            raise ConfigError("--merge-gap, --tolerance and --grace must be >= 0")
        from mowerwatch.outputs import check_outputs

        inputs = [*logs, *tune_on, *([config] if config is not None else [])]
        check_outputs(inputs, {"--json": json_out, "--write-config": write_config_out})
        rules = MatchRules(
            merge_gap_ns=round(merge_gap * NS_PER_S),
            tolerance_before_ns=round(tolerance * NS_PER_S),
            grace_ns=round(grace * NS_PER_S),
        )
        from mowerwatch.detectors import REGISTRY
        from mowerwatch.evaluation.aggregate import COMBINED

        shown = list(dict.fromkeys(breakdown or [COMBINED]))
        unknown = [n for n in shown if n != COMBINED and n not in REGISTRY]
        if unknown:
            raise ConfigError(
                f"--breakdown {', '.join(unknown)}: unknown detector; known: "
                f"{', '.join([COMBINED, *REGISTRY])}"
            )
        ev, choices = evaluate_logs(
            logs,
            config_path=config,
            profile=profile,
            names=detector or None,
            alpha=alpha,
            far_per_hour=far_per_hour,
            tune_on=tune_on,
            rules=rules,
            echo=lambda s: typer.echo(s, err=True),
            fault_free_without_truth=fault_free,
            time_range_s=(start, end) if start is not None or end is not None else None,
        )
        unknown = [n for n in shown if n not in ev.detectors]
        if unknown:
            raise ConfigError(
                f"--breakdown {', '.join(unknown)}: not scored; scored: {', '.join(ev.detectors)}"
            )
        console = Console(width=None if sys.stdout.isatty() else 110)
        console.print(evaluation_table(ev, title="mowerwatch evaluate"))
        assumed = assumed_fault_free_line(ev)
        if assumed is not None:
            console.print(assumed, highlight=False)
        for line in log_warning_lines(ev):
            console.print(line, highlight=False, soft_wrap=True)
        for i, name in enumerate(shown):
            tables = breakdown_tables(ev, name)  # the last two are every detector's
            for title, header, rows in tables if i == len(shown) - 1 else tables[:-2]:
                console.print(f"\n[bold]{title}[/bold]", highlight=False)
                console.print(rich_table(header, rows, ""))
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
