"""``mowerwatch scan``: many logs -> a Parquet index of every alarm (library: apps/scan.py)."""

from __future__ import annotations

import os
import sys
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from mowerwatch.cli import fail, guarded

if TYPE_CHECKING:
    from mowerwatch.apps.scan import IndexSummary, ScanStats


def _hours(seconds: float) -> str:
    return f"{seconds / 3600.0:.2f} h"


def summary_lines(s: IndexSummary, *, top: int = 10) -> list[str]:
    """What ``scan --summary`` prints."""
    lines = [
        f"logs: {s.logs_ok} scanned, {s.logs_failed} failed; {s.log_h:.2f} h of log; "
        f"{s.alarms} alarm(s)" + (f", {s.alarms / s.log_h:.2f}/h" if s.log_h > 0 else ""),
        f"tool version(s): {', '.join(s.tool_versions) or '-'}; "
        f"config hash(es): {', '.join(s.config_hashes) or '-'}",
        "",
        "alarms per hour by fault:",
    ]
    if not s.by_fault:
        lines.append("  (none)")
    for fault, n, per_h in s.by_fault:
        lines.append(f"  {fault:<16} {n:>7}  {per_h:8.2f}/h")
    lines += ["", f"alarms per hour by log (worst {min(top, len(s.by_log))} of {len(s.by_log)}):"]
    if not s.by_log:
        lines.append("  (none)")
    for path, h, n, per_h in s.by_log[:top]:
        lines.append(f"  {per_h:8.2f}/h  {n:>5} in {h:6.3f} h  {path}")
    lines += ["", f"failed logs: {len(s.failed)}"]
    for path, err in s.failed:
        lines.append(f"  {path}: {err}")
    return lines


def _result_lines(st: ScanStats, out: Path) -> list[str]:
    rate = st.log_s / st.wall_s if st.wall_s > 0 else 0.0
    lines = [
        f"scanned {st.ok} log(s) ({_hours(st.log_s)} of log, {st.alarms} alarm(s)), "
        f"{st.failed} failed, {st.skipped} already in the index, in {st.wall_s:.1f} s"
        + (f" ({rate:.0f}x real time)" if st.ok else ""),
    ]
    if st.to_scan == 0 and st.found:
        lines.append(f"nothing to do: all {st.found} log(s) are in the index already")
    for path, why in st.lost:
        lines.append(f"not scanned (worker lost): {path}: {why}")
    lines.append(f"index: {out} (read with `mowerwatch scan --summary {out}`)")
    return lines


class _Progress:
    """A rich progress display over logs and hours of log time, with rate and time left
    (the bar and the time left go by bytes of log, known before any log is read)."""

    def __init__(self, console: Any = None) -> None:
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

        self.bar = Progress(
            TextColumn("scan"),
            BarColumn(),
            TextColumn("{task.fields[logs]} | {task.fields[hours]} | {task.fields[rate]} | left"),
            TimeRemainingColumn(),
            console=console or Console(stderr=True),
            transient=True,
        )
        self.task: Any = None

    def __call__(self, st: ScanStats) -> None:
        """Show the stats of a scan in progress."""
        done = st.ok + st.failed + len(st.lost) + st.skipped - (st.found - st.to_scan)
        rate = st.log_s / st.wall_s if st.wall_s > 0 else 0.0
        fields: dict[str, Any] = {
            "logs": f"{done}/{st.to_scan} logs" + (f" ({st.failed} failed)" if st.failed else ""),
            "hours": f"{st.log_s / 3600.0:.2f} h of log",
            "rate": f"{rate:.0f} h of log/h",
        }
        if self.task is None:
            self.task = self.bar.add_task("scan", total=max(1, st.bytes_to_scan), **fields)
        self.bar.update(self.task, completed=st.bytes_done, **fields)


def register(app: typer.Typer) -> None:
    """Add the ``scan`` command."""

    @app.command(
        "scan",
        help=(
            "Replay every log under PATH... into a Parquet index of every alarm, in "
            "parallel on local cores, a Dask cluster or Ray.\n\n"
            "PATH is a log file, a folder (searched for .bag, .mcap and ROS 2 bag folders) or "
            "a glob. Logs already in the index with the same content, config and tool "
            "version are skipped, so a scan can be stopped (Ctrl-C) and run again.\n\n"
            "Examples:\n\n"
            "  mowerwatch scan /data/night --config mower.toml --out index/\n\n"
            "  mowerwatch scan '/data/**/*.mcap' --out index/ --executor dask://sched:8786\n\n"
            "  mowerwatch scan --summary index/"
        ),
    )
    @guarded
    def scan_cmd(
        paths: list[str] = typer.Argument(None, help="Log files, folders or globs."),
        out: Path | None = typer.Option(None, "--out", "-o", help="Index folder (created)."),
        config: Path | None = typer.Option(
            None, "--config", help="Calibration file from `mowerwatch calibrate`."
        ),
        profile: str | None = typer.Option(
            None, "--profile", help="Profile name or TOML file; default: detect per log."
        ),
        jobs: int | None = typer.Option(
            None, "--jobs", "-j", help="Worker processes for --executor process (default: cores)."
        ),
        executor: str = typer.Option(
            "process", "--executor", help="process, dask://HOST:PORT, ray or ray://HOST:PORT."
        ),
        save_recordings: bool = typer.Option(
            False,
            "--save-recordings",
            help="Also write each log's .rrd and report .json into INDEX_DIR/recordings/.",
        ),
        salvage: bool = typer.Option(
            False, "--salvage", help="Replay what is readable of truncated or corrupt logs."
        ),
        retry_errors: bool = typer.Option(
            False, "--retry-errors", help="Scan logs that failed before again."
        ),
        summary: Path | None = typer.Option(
            None, "--summary", help="Print the summary of this index and exit."
        ),
        top: int = typer.Option(10, "--top", help="Worst logs shown by --summary."),
    ) -> None:
        from mowerwatch.apps import scan as app_scan

        if summary is not None:
            for line in summary_lines(app_scan.summarize_index(summary), top=top):
                typer.echo(line)
            return
        if not paths:
            raise fail("give at least one PATH to scan (or --summary INDEX_DIR)")
        if out is None:
            raise fail("--out INDEX_DIR is required")
        if jobs is not None and jobs < 1:
            raise fail(f"--jobs must be >= 1, got {jobs}")
        from mowerwatch.outputs import check_writable

        if out.exists() and not out.is_dir():
            raise fail(f"--out {out} is a file; give an index folder")
        check_writable("--out", out)  # before any log is replayed
        cfg: dict[str, Any] | None = None
        if config is not None:
            from mowerwatch.config import load_config
            from mowerwatch.engine.setup import make_detectors
            from mowerwatch.signals import GROUP_FIELDS

            cfg = load_config(config)
            make_detectors(dict(GROUP_FIELDS), cfg)  # bad settings fail here, not per log
        if profile is not None and profile.endswith(".toml") and not Path(profile).is_file():
            raise fail(f"profile file {profile} not found")
        settings = app_scan.ScanSettings(
            config=cfg,
            config_path=str(config.resolve()) if config is not None else None,
            profile=str(Path(profile).resolve())
            if profile and Path(profile).is_file()
            else profile,
            recordings_dir=str((out / "recordings").resolve()) if save_recordings else None,
            salvage=salvage,
        )
        from mowerwatch.stopping import current_stop

        stop = current_stop().defer()  # Ctrl-C/SIGTERM: finish the running logs, then exit
        bar = _Progress() if sys.stderr.isatty() else None
        announced: list[bool] = []

        def on_progress(st: app_scan.ScanStats) -> None:
            if bar is not None:
                bar(st)
            if st.stop_reason and not announced:
                announced.append(True)
                typer.echo(
                    f"{st.stop_reason}: starting no more logs; finishing the running ones and "
                    "writing the index (again to stop at once)",
                    err=True,
                )

        with app_scan.open_executor(executor, jobs or os.cpu_count()) as ex:
            run = partial(
                app_scan.scan,
                paths,
                out,
                ex,
                settings,
                retry_errors=retry_errors,
                progress=on_progress,
                stop=stop,
            )
            if bar is not None:
                with bar.bar:
                    stats = run()
            else:
                stats = run()
            if stats.interrupted:
                for line in _result_lines(stats, out):
                    typer.echo(line)
                raise fail(
                    f"interrupted: the index holds every log finished ({stats.ok + stats.failed} "
                    "this run); run the same command again to go on",
                    stats.exit_code or stop.exit_code or 130,
                )
        for line in _result_lines(stats, out):
            typer.echo(line)
        if stats.lost:
            raise typer.Exit(1)
