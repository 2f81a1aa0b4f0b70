"""``mowerwatch clip``: one moment of a log as a bundle for a bug report (thin shell over
:mod:`mowerwatch.apps.clip`)."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

import typer

from mowerwatch.cli import fail, guarded


def register(app: typer.Typer) -> None:
    """Add the ``clip`` command."""

    @app.command(
        "clip",
        help=(
            "Cut one alarm or moment of a log into a small bundle to attach to a bug report: "
            "clip.mcap (mapped topics, with the detectors' warm-up), clip.rrd, config.toml, "
            "report.json, README.md and alarm.png.\n\n"
            "TIME is seconds from the log's first sample (83.5, or 83:20 for [H:]MM:SS), "
            "an ISO time (2023-11-14T22:13:29Z) or ns in the log's clock (1700000009111111111ns). "
            "N counts from 1: the N-th combined alarm, or DETECTOR:N.\n\n"
            "Examples:\n\n"
            "  mowerwatch clip field.bag --alarm 3 --config mower.toml --out bug-42\n\n"
            "  mowerwatch clip field.bag --at 4980 --before 30 --out bug-43 --zip\n\n"
            "  mowerwatch clip --report field.json --alarm odometry_kf:2 --out bug-44"
        ),
    )
    @guarded
    def clip_cmd(
        log: Path | None = typer.Argument(
            None, help="Log file/folder (default with --report: the report's input)."
        ),
        out: Path = typer.Option(..., "--out", help="Bundle folder (with --zip: DIR.zip)."),
        alarm: str | None = typer.Option(
            None, "--alarm", help="N-th combined alarm (from 1), or DETECTOR:N."
        ),
        at: str | None = typer.Option(
            None, "--at", help="A moment: seconds from the start, ISO time, or ...ns."
        ),
        before: float = typer.Option(20.0, "--before", help="Seconds shown before the moment."),
        after: float = typer.Option(10.0, "--after", help="Seconds shown after the moment."),
        config: Path | None = typer.Option(
            None, "--config", help="Calibration file from `mowerwatch calibrate`."
        ),
        profile: str | None = typer.Option(
            None, "--profile", help="Profile name or TOML file; default: as the replay."
        ),
        report: Path | None = typer.Option(
            None, "--report", help="report.json of a replay already done (no second replay)."
        ),
        include_topic: list[str] = typer.Option(
            [], "--include-topic", help="Also copy this unmapped topic (repeatable)."
        ),
        zip_: bool = typer.Option(False, "--zip", help="Write one DIR.zip instead of a folder."),
        force: bool = typer.Option(False, "--force", help="Replace an existing bundle."),
    ) -> None:
        from mowerwatch.apps.clip import ClipRequest, make_clip

        if (alarm is None) == (at is None):
            raise fail("give exactly one of --alarm N and --at TIME")
        if log is None and report is None:
            raise fail("give the LOG to clip (or --report report.json)")
        result = make_clip(
            ClipRequest(
                out=out,
                log=log,
                alarm=alarm,
                at=at,
                before_s=before,
                after_s=after,
                config=config,
                profile=profile,
                report=report,
                include_topics=tuple(include_topic),
                zip=zip_,
                force=force,
                command_line=shlex.join(["mowerwatch", *sys.argv[1:]]),
            )
        )
        t0 = int(result.clip_ns[0])
        span = (result.window_ns[1] - result.window_ns[0]) / 1e9
        typer.echo(
            f"clipped {result.moment.title}: {span:.1f} s window, clip.mcap starts "
            f"{(result.window_ns[0] - t0) / 1e9:.1f} s earlier (warm-up)"
        )
        if result.reproduced is not None:
            typer.echo(
                "replay of clip.mcap reproduces it"
                if result.reproduced
                else "replay of clip.mcap does NOT reproduce it (see README.md)"
            )
        for w in result.warnings:
            typer.echo(f"warning: {w}", err=True)
        if result.left_out:
            typer.echo(
                "left out: " + ", ".join(f"{t} ({n})" for t, n in sorted(result.left_out.items()))
            )
        typer.echo(f"bundle written to {result.out} ({result.bundle_bytes / 1e6:.2f} MB)")
