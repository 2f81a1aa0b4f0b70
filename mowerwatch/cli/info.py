"""``mowerwatch info``: what is in a log and which signals a profile finds in it."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer

from mowerwatch.cli import guarded
from mowerwatch.errors import ProfileError

if TYPE_CHECKING:  # imported when the command runs (keeps --help fast)
    from mowerwatch.sources.rosbag_source import LogInfo

HELP = """List a log's topics (type, message count, rate in Hz), its duration, and which
signals the chosen profile maps (and which are missing).

Without --profile the first fitting built-in profile is used (default, openmower), else
topics are auto-detected from their message types.

Example: mowerwatch info field_run.bag --profile openmower
"""


def format_info(info: LogInfo) -> str:
    """The human-readable report printed by ``mowerwatch info``."""
    from mowerwatch.signals import GROUP_FIELDS

    lines = [
        f"log:      {info.path} ({info.kind})",
        f"duration: {info.duration_s:.3f} s  (log time {info.start_ns} .. {info.end_ns} ns)",
        "",
        f"{'topic':<40} {'type':<34} {'count':>9} {'rate Hz':>9}",
    ]
    for t in info.topics:
        lines.append(f"{t.topic:<40} {t.msgtype:<34} {t.count:>9} {t.rate_hz:>9.2f}")
    lines.append("")
    if not info.profile_error:
        src = "" if info.profile_source in ("built-in", "auto", "") else f" ({info.profile_source})"
        lines.append(f"profile: {info.profile_name}{src}")
        for group in GROUP_FIELDS:
            topics = ", ".join(info.group_topics.get(group, ())) or "-"
            found = info.available.get(group, ())
            missing = info.missing.get(group, ())
            derived = set(info.derived.get(group, ()))
            shown = [f"{f} (derived)" if f in derived else f for f in found]
            lines.append(f"  {group.value:<7} from {topics}")
            lines.append(f"          found:   {', '.join(shown) or 'none'}")
            if missing:
                lines.append(f"          missing: {', '.join(missing)}")
        for note in info.notes:
            lines.append(f"  note: {note}")
    for warn in info.warnings:
        lines.append(f"WARNING: {warn}")
    return "\n".join(lines)


def register(app: typer.Typer) -> None:
    """Add the ``info`` command to the CLI."""

    @app.command("info", help=HELP)
    @guarded
    def info_cmd(
        log: Path = typer.Argument(..., help="ROS1 .bag, ROS2 bag folder, or .mcap file."),
        profile: str | None = typer.Option(
            None,
            "--profile",
            "-p",
            help="Built-in profile (default, openmower, auto) or a .toml profile file.",
        ),
        salvage: bool = typer.Option(
            False, "--salvage", help="List the readable part of a truncated/corrupt log."
        ),
    ) -> None:
        from mowerwatch.sources.rosbag_source import log_info

        info = log_info(log, profile, salvage=salvage)
        typer.echo(format_info(info))
        if info.profile_error:
            raise ProfileError(info.profile_error)
