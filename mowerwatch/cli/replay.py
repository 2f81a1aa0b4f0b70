"""``mowerwatch replay``: the main job.

Module level stays light (see :mod:`mowerwatch.cli`): the engine, detectors, sources and
sinks are imported inside the command function.
"""

from __future__ import annotations

import contextlib
import shutil
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from mowerwatch.cli import fail, guarded, options

if TYPE_CHECKING:
    from mowerwatch.engine.replay import ReplayResult
    from mowerwatch.sources.base import Source

SIM_PREFIX = "sim:"


def open_input(
    log: str,
    *,
    profile: str | None,
    salvage: bool,
    seed: int,
    duration_s: float,
    realtime: bool,
) -> tuple[Source, Path | None]:
    """A log path, or ``sim:SCENARIO`` for a simulation fed straight to the engine."""
    if log.startswith(SIM_PREFIX):
        from mowerwatch.sim.source import SimSource

        return SimSource(
            log[len(SIM_PREFIX) :], duration_s=duration_s, seed=seed, realtime=realtime
        ), None
    from mowerwatch.sources.rosbag_source import open_log

    path = Path(log)
    return open_log(path, profile, salvage=salvage), path


def _rerun_command() -> str:
    """How to start the Rerun viewer from here: ``rerun`` if on PATH, else the venv's."""
    if shutil.which("rerun"):
        return "rerun"
    local = Path(sys.executable).parent / "rerun"
    return str(local) if local.exists() else "rerun"


def _format_t(t_ns: int, t0_ns: int | None) -> str:
    return f"{(t_ns - (t0_ns or 0)) * 1e-9:8.2f} s"


def summarize(result: ReplayResult, saved: list[str]) -> list[str]:
    """Lines printed after a replay: where it went and what fired."""
    lines = []
    dur = (
        (result.t_end_ns - result.t_start_ns) * 1e-9
        if result.t_start_ns is not None and result.t_end_ns is not None
        else 0.0
    )
    n_in = sum(c.accepted for c in result.streams.values())
    n_rej = sum(sum(c.rejected.values()) for c in result.streams.values())
    lines.append(
        f"replayed {result.source_name} ({result.profile_name} profile): {dur:.1f} s, "
        f"{n_in} samples, {n_rej} rejected, {len(result.detectors)} detectors"
    )
    for name, why in result.skipped.items():
        lines.append(f"skipped detector {name}: {why}")
    for st in result.topic_stats:
        if st.clock_offset_ns or st.clock_jumps:
            lines.append(
                f"clock: {st.topic} header stamps {st.clock_offset_ns * 1e-9:+.3f} s from the "
                f"recording clock (removed), {st.clock_jumps} jump(s) re-anchored, no sample lost"
            )
    for w in result.warnings:
        lines.append(f"warning: {w}")
    for name, alarms in result.detector_alarms.items():
        lines.append(f"  {name}: {len(alarms)} alarm(s)")
    if result.alarms:
        lines.append(f"alarms (combined): {len(result.alarms)}")
        for a in result.alarms[:20]:
            lines.append(
                f"  {_format_t(a.start_ns, result.t_start_ns)} .. "
                f"{_format_t(a.end_ns, result.t_start_ns)}  {a.fault}"
            )
        if len(result.alarms) > 20:
            lines.append(f"  ... {len(result.alarms) - 20} more (see the report)")
    else:
        lines.append("alarms (combined): none")
    if result.truth:
        lines.append(f"ground truth: {len(result.truth)} event(s)")
        for e in result.truth:
            lines.append(
                f"  {_format_t(e.start_ns, result.t_start_ns)} .. "
                f"{_format_t(e.end_ns, result.t_start_ns)}  {e.kind} ({e.mode})"
            )
    lines.extend(saved)
    return lines


def _progress(source: Source) -> tuple[Any, Any]:
    """A rich progress bar over log time, when stderr is a terminal and the span is known."""
    span = getattr(source, "time_range_ns", None)
    if not sys.stderr.isatty() or not span:
        return None, None
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TimeElapsedColumn

    t0, t1 = span
    bar = Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        "[progress.percentage]{task.percentage:>3.0f}%",
        TimeElapsedColumn(),
        console=Console(stderr=True),
        transient=True,
    )
    task = bar.add_task("replay", total=max(1, t1 - t0))
    return bar, lambda t: bar.update(task, completed=max(0, t - t0))


def register(app: typer.Typer) -> None:
    """Add the ``replay`` command."""

    @app.command(
        "replay",
        help=(
            "Replay a log through every detector into a Rerun recording.\n\n"
            "LOG is a ROS1 .bag, a ROS2 bag folder (sqlite3 or mcap), an .mcap file, or "
            "sim:SCENARIO for a simulation fed straight to the engine.\n\n"
            "Examples:\n\n"
            "  mowerwatch replay samples/lift_front_driving.bag --save out.rrd "
            "--report report.json\n\n"
            "  mowerwatch replay field.bag --config mower.toml --spawn\n\n"
            "  mowerwatch replay sim:lift_side_driving --duration 30 --realtime --spawn"
        ),
    )
    @guarded
    def replay_cmd(
        log: str = typer.Argument(..., help="Log file/folder, or sim:SCENARIO."),
        save: Path | None = options.save_option(),
        spawn: bool = options.spawn_option(),
        connect: str | None = options.connect_option(),
        report: Path | None = options.report_option(),
        profile: str | None = options.profile_option(),
        config: Path | None = options.config_option(),
        detector: list[str] = options.detector_option(),
        salvage: bool = typer.Option(
            False, "--salvage", help="Replay what is readable of a truncated or corrupt log."
        ),
        strict: bool = typer.Option(
            False,
            "--strict",
            help="Exit 1 when the replay has any warning (damage, lost or missing input).",
        ),
        seed: int = typer.Option(0, "--seed", help="Seed for sim:SCENARIO."),
        duration: float = typer.Option(60.0, "--duration", help="Seconds for sim:SCENARIO."),
        realtime: bool = typer.Option(
            False, "--realtime", help="Feed sim:SCENARIO at wall-clock pace (live view)."
        ),
    ) -> None:
        from mowerwatch.engine.replay import file_sha256, replay
        from mowerwatch.engine.setup import (
            make_detectors,
            rate_summary,
            recording_id,
            recording_properties,
            source_profile,
            source_rates,
        )
        from mowerwatch.sinks.report import build_report, write_report
        from mowerwatch.stopping import current_stop

        stop = current_stop().defer()  # SIGINT/SIGTERM: finish what was read, then exit
        cfg: dict[str, Any] | None = None
        if config is not None:
            from mowerwatch.config import load_config

            cfg = load_config(config)
        if save is not None and save.suffix != ".rrd":
            raise fail(f"--save expects a .rrd file name, got {save}")
        from mowerwatch.outputs import check_outputs

        inputs = [Path(log)] + ([config] if config is not None else [])
        check_outputs(inputs, {"--save": save, "--report": report})
        source, path = open_input(
            log,
            profile=profile,
            salvage=salvage,
            seed=seed,
            duration_s=duration,
            realtime=realtime,
        )
        from mowerwatch.sources.mounting import apply_config_mount

        apply_config_mount(source, cfg)
        detectors, skipped = make_detectors(
            source.available,
            cfg,
            detector or None,
            profile=source_profile(source),
            rates=source_rates(source),
        )
        sha = file_sha256(path) if path is not None else None
        props = recording_properties(
            input_name=path.name if path else log,
            sha256=sha,
            profile=source.profile_name,
            detectors=detectors,
            skipped=skipped,
            config_path=config,
        )
        orientation = str(getattr(source, "orientation_source", ""))
        if orientation:
            props["imu.orientation"] = orientation
        from mowerwatch.config import sample_limits

        limits = sample_limits(cfg)  # checked before any output is opened (one ERROR line)
        sink = options.open_rerun_sink(
            path.name if path else log,
            save=save,
            spawn=spawn,
            connect=connect,
            recording_id=recording_id(props),
        )
        bar, tick = _progress(source)
        live = realtime or spawn or connect is not None
        kwargs: dict[str, Any] = {"batch_ns": 200_000_000} if live else {}
        try:
            with bar if bar is not None else contextlib.nullcontext():
                result = replay(
                    source,
                    detectors,
                    sink,
                    properties=props,
                    skipped=skipped,
                    progress=tick if bar is not None else None,
                    stop=stop,
                    limits=limits,
                    **kwargs,
                )
        except BaseException:
            if sink is not None:
                sink.abort()  # an existing recording at --save stays as it was
            raise
        saved = []
        if orientation.startswith("estimated"):
            saved.append(f"imu orientation {orientation}")
        if save is not None:
            saved.append(f"recording saved to {save} (open with: {_rerun_command()} {save})")
        if report is not None:
            counts = getattr(source, "message_counts", None)
            doc = build_report(
                result,
                input_path=path,
                sha256=sha,
                message_counts=counts,
                recording=save,
                config=config,
            )
            doc["input"]["orientation"] = orientation or None
            write_report(report, doc)
            saved.append(f"report written to {report}")
        if sink is None:
            saved.append("no recording written (use --save FILE.rrd, --spawn or --connect URL)")
        lines = summarize(result, saved)
        if config is None and detectors:
            lines.insert(
                1,
                "uncalibrated: defaults of the simulated reference mower "
                "(fit this robot with: mowerwatch calibrate FAULT_FREE_LOGS --out mower.toml)",
            )
        lines[1:1] = rate_summary(detectors)
        for line in lines:
            typer.echo(line)
        if result.interrupted is not None:
            typer.echo(f"interrupted by {result.interrupted}", err=True)
            raise typer.Exit(stop.exit_code)
        if strict and result.warnings:
            typer.echo(
                f"ERROR: --strict: {len(result.warnings)} warning(s), first: {result.warnings[0]}",
                err=True,
            )
            raise typer.Exit(1)
