"""``mowerwatch compare``: detector variants side by side on the same logs (one pass each).

Module level stays light (see :mod:`mowerwatch.cli`); the work is in
:mod:`mowerwatch.apps.compare`.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer

from mowerwatch.cli import fail, guarded
from mowerwatch.errors import MowerwatchError

if TYPE_CHECKING:
    from mowerwatch.apps.compare import Comparison
    from mowerwatch.evaluation.matching import MatchRules


def recording_paths(save: Path | None, logs: list[Path]) -> dict[Path, Path | None]:
    """Where each log's recording goes: ``save`` itself for one log, else
    ``<save stem>.<log stem>.rrd`` beside it."""
    if save is None:
        return dict.fromkeys(logs)
    if len(logs) == 1:
        return {logs[0]: save}
    return {log: save.with_name(f"{save.stem}.{log.stem}.rrd") for log in logs}


def emit(
    result: Comparison,
    rules: MatchRules,
    report: Path | None,
    markdown_out: Path | None,
    fail_if_worse: bool,
) -> None:
    """Print the table and the differences, write compare.json / Markdown, exit 1 when a
    variant is worse and ``fail_if_worse``."""
    import json

    from rich.console import Console
    from rich.table import Table

    from mowerwatch.apps import compare as cmp
    from mowerwatch.outputs import atomic_write_text

    variants = result.variants
    console = Console(width=160)
    head, rows = cmp.table_rows(result)
    table = Table(*head, title=f"compare (baseline {variants[0].name})")
    for row in rows:
        table.add_row(*row)
    console.print(table)
    drows = cmp.diff_rows(result)
    if drows:
        dtable = Table(*cmp.DIFF_HEAD, title="differences against the baseline")
        for row in drows:
            dtable.add_row(*row)
        console.print(dtable)
    else:
        typer.echo("no alarm differs from the baseline")
    if report is not None:
        atomic_write_text(report, json.dumps(result.to_dict(rules), indent=2) + "\n")
        typer.echo(f"report written to {report}")
    if markdown_out is not None:
        atomic_write_text(markdown_out, cmp.markdown(result))
        typer.echo(f"markdown written to {markdown_out}")
    for log_name, path in result.recordings.items():
        typer.echo(f"recording of {log_name} saved to {path}")
    worse = result.worse()
    for why in worse:
        typer.echo(f"worse: {why}")
    if fail_if_worse and worse:
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    """Add the ``compare`` command."""

    @app.command(
        "compare",
        help=(
            "Compare detector variants side by side on the same logs (each log read once).\n\n"
            "SPEC is `default` or a mower.toml, optionally followed by ,DETECTOR.KEY=VALUE "
            "overrides and ,detectors=a+b. The first variant is the baseline. Exit codes: 0 "
            "same or better, 1 worse (with --fail-if-worse), 2 error.\n\n"
            "Example:\n\n"
            "  mowerwatch compare lift.bag --variant A=default "
            "--variant B=default,odometry_kf.threshold_scale=2 --save cmp.rrd --report cmp.json"
        ),
    )
    @guarded
    def compare_cmd(
        logs: list[Path] = typer.Argument(..., help="Log files/folders."),
        variant: list[str] = typer.Option(
            [], "--variant", "-V", help="NAME=SPEC (repeatable; the first is the baseline)."
        ),
        save: Path | None = typer.Option(
            None, "--save", help="Recording (.rrd); with several logs one per log beside it."
        ),
        report: Path | None = typer.Option(None, "--report", help="Write compare.json here."),
        markdown_out: Path | None = typer.Option(
            None, "--markdown", help="Write the table as Markdown here."
        ),
        profile: str | None = typer.Option(None, "--profile", help="Profile; default: detect."),
        fail_if_worse: bool = typer.Option(
            False, "--fail-if-worse", help="Exit 1 when a variant is worse than the baseline."
        ),
    ) -> None:
        from mowerwatch.apps import compare as cmp
        from mowerwatch.evaluation.matching import MatchRules
        from mowerwatch.outputs import check_outputs

        rules = MatchRules()
        kinds = {p.suffix if p.suffix in (".json", ".rrd") else "log" for p in logs}
        kinds = {k.lstrip(".") for k in kinds}
        if kinds == {"json"}:
            if variant or save is not None:
                raise fail("comparing report.json files takes no --variant and no --save")
            check_outputs(logs, {"--report": report, "--markdown": markdown_out})
            emit(cmp.compare_reports(logs, rules), rules, report, markdown_out, fail_if_worse)
            return
        if kinds == {"rrd"}:
            if variant:
                raise fail("comparing recordings takes no --variant (names: the file stems)")
            if save is None or save.suffix != ".rrd":
                raise fail("comparing recordings needs --save BOTH.rrd")
            check_outputs(logs, {"--save": save, "--report": report, "--markdown": markdown_out})
            result = cmp.compare_recordings(logs, save, rules)
            emit(result, rules, report, markdown_out, fail_if_worse)
            return
        if len(kinds) > 1:
            raise fail("give either logs, report.json files or recordings (.rrd), not a mix")
        from mowerwatch.engine.replay import file_sha256
        from mowerwatch.sources.rosbag_source import open_log
        from mowerwatch.stopping import current_stop

        stop = current_stop().defer()  # SIGINT/SIGTERM: finish what was read, then exit
        interrupted: str | None = None

        variants = cmp.parse_variants(variant)
        if save is not None and save.suffix != ".rrd":
            raise fail(f"--save expects a .rrd file name, got {save}")
        rec_paths = recording_paths(save, logs)
        configs = [v.config_path for v in variants if v.config_path is not None]
        outputs: dict[str, Path | None] = {"--report": report, "--markdown": markdown_out}
        outputs.update({f"--save ({log.name})": p for log, p in rec_paths.items()})
        check_outputs([*logs, *configs], outputs)
        result = cmp.Comparison(variants)
        for log in logs:
            source = open_log(log, profile)
            runs = cmp.build_runs(source, variants)
            sha = file_sha256(log)
            target = rec_paths[log]
            sinks: list[object] = [None] * len(runs)
            parent = None
            if target is not None:
                from mowerwatch.engine.setup import recording_id
                from mowerwatch.sinks.rerun_sink import RerunSink

                props = cmp.variant_properties(
                    runs, input_name=log.name, sha256=sha, profile=source.profile_name
                )
                try:  # the same comparison of the same log gets the same recording id
                    parent = RerunSink(
                        recording_name=f"compare {log.name}",
                        save=target,
                        recording_id=recording_id(props),
                    )
                except (OSError, ValueError, RuntimeError) as err:
                    raise MowerwatchError(f"cannot open the Rerun output: {err}") from err
                parent.begin_compare(props, source.available)
                sinks = [
                    parent.variant_view(r.variant.name, baseline=i == 0) for i, r in enumerate(runs)
                ]
            try:
                per_props = [{"variant": r.variant.name, "spec": r.variant.spec} for r in runs]
                interrupted = cmp.replay_variants(
                    source,
                    runs,
                    sinks,  # type: ignore[arg-type]
                    per_props,
                    stop=stop,
                )
                if parent is not None:
                    parent.send_compare_blueprint(source.available)
                    base = runs[0].result
                    assert base is not None
                    t0 = base.t_start_ns or 0
                    for r in runs[1:]:
                        assert r.result is not None
                        t, s = cmp.difference_lane(r.variant.name, base.alarms, r.result.alarms, t0)
                        parent.log_difference(r.variant.name, t, s)
                    parent.close()
            except BaseException:
                if parent is not None:
                    parent.abort()
                raise
            for name, why in runs[0].skipped.items():
                typer.echo(f"skipped detector {name}: {why}", err=True)
            result.add_log(log.name, runs, rules)
            if target is not None:
                result.recordings[log.name] = str(target)
            if interrupted is not None:
                typer.echo(f"interrupted by {interrupted} in {log.name}", err=True)
                result.interrupted = interrupted
                break
        emit(result, rules, report, markdown_out, fail_if_worse and interrupted is None)
        if interrupted is not None:
            raise typer.Exit(stop.exit_code)
