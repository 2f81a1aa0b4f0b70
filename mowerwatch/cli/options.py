"""Options shared by the commands that run the detectors on one input (``replay``,
``watch``): one definition each, so that their names and help texts stay the same, plus the
Rerun output both open.

Each function returns a fresh typer option to use as a parameter default. Module level stays
light (typer only; see :mod:`mowerwatch.cli`).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

if TYPE_CHECKING:
    from mowerwatch.sinks.rerun_sink import RerunSink


def profile_option() -> Any:
    """``--profile NAME|FILE``."""
    return typer.Option(
        None,
        "--profile",
        help="Profile name (default, openmower) or a TOML file; default: detect.",
    )


def config_option() -> Any:
    """``--config FILE``."""
    return typer.Option(None, "--config", help="Calibration file from `mowerwatch calibrate`.")


def detector_option() -> Any:
    """``--detector/-d NAME`` (repeatable)."""
    return typer.Option([], "--detector", "-d", help="Run only this detector (repeatable).")


def spawn_option() -> Any:
    """``--spawn``."""
    return typer.Option(False, "--spawn", help="Open a Rerun viewer and stream to it.")


def connect_option() -> Any:
    """``--connect URL``."""
    return typer.Option(
        None,
        "--connect",
        help="Stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy.",
    )


def save_option() -> Any:
    """``--save FILE.rrd``."""
    return typer.Option(None, "--save", help="Write the recording to this .rrd.")


def report_option() -> Any:
    """``--report FILE``."""
    return typer.Option(None, "--report", help="Write report.json here.")


def open_rerun_sink(
    name: str,
    *,
    save: Path | None,
    spawn: bool,
    connect: str | None,
    recording_id: str,
) -> RerunSink | None:
    """The Rerun output asked for by ``--save``/``--spawn``/``--connect`` (None: none), or
    :class:`~mowerwatch.errors.MowerwatchError` with one line when it cannot be opened."""
    if save is None and not spawn and connect is None:
        return None
    from mowerwatch.errors import MowerwatchError
    from mowerwatch.sinks.rerun_sink import RerunSink

    try:
        return RerunSink(
            recording_name=name,
            save=save,
            spawn=spawn,
            connect=connect,
            recording_id=recording_id,
        )
    except (OSError, ValueError, RuntimeError) as err:
        raise MowerwatchError(f"cannot open the Rerun output: {err}") from err
