"""Command-line interface: a thin typer shell over the library.

Each subcommand lives in its own module ``mowerwatch/cli/<name>.py`` with a ``register(app)``
function, and is listed once in :data:`COMMANDS` below with its one-line summary. A module is
imported only when its command runs or shows its ``--help``: ``mowerwatch --help`` and
``--version`` import no subcommand at all. So a command module keeps its module level light
(typer, the standard library, ``mowerwatch.errors``); whatever the command needs to *run*
(the engine, detectors, sources, sinks; numpy, scipy, rosbags, rerun) is imported inside the
command function. ``tests/test_startup_imports.py`` checks this for every entry of COMMANDS.

Errors raised on purpose (:class:`~mowerwatch.errors.MowerwatchError`) become one
``ERROR: ...`` line on stderr and exit code 2; nothing else is caught here, so a bug still
shows its traceback.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable
from difflib import get_close_matches
from functools import wraps
from typing import Any, ParamSpec, TypeVar

import typer
from typer.core import TyperGroup
from typer.main import get_group

from mowerwatch import __version__
from mowerwatch.errors import MowerwatchError

P = ParamSpec("P")
R = TypeVar("R")

#: Every subcommand: name -> (module under ``mowerwatch.cli``, one-line summary shown by
#: ``mowerwatch --help``). To add a command, write ``mowerwatch/cli/<module>.py`` with a
#: ``register(app)`` that adds exactly the command ``name``, and add one line here.
COMMANDS: dict[str, tuple[str, str]] = {
    "replay": ("replay", "Replay a log through every detector into a Rerun recording."),
    "info": ("info", "List a log's topics, duration and the signals a profile maps."),
    "simulate": ("simulate", "Simulate the thesis mower and write a log with ground truth."),
    "calibrate": ("calibrate", "Fit every detector's parameters from fault-free logs."),
    "evaluate": ("evaluate", "Score every detector against the ground truth of labelled logs."),
    "diff": ("diff", "Compare two recordings (.rrd) column by column on the log clock."),
    "compare": ("compare", "Compare detector variants side by side on the same logs."),
    "clip": ("clip", "Cut one alarm or moment of a log into a bundle for a bug report."),
    "watch": ("watch", "Run the detectors live on a robot's Foxglove bridge; print alarms."),
    "scan": ("scan", "Scan many logs in parallel into a Parquet index of every alarm."),
}


def _load_command(name: str) -> Any:
    """Import the module of command ``name`` and build its click command (typer's own)."""
    module = importlib.import_module(f"mowerwatch.cli.{COMMANDS[name][0]}")
    sub = typer.Typer(add_completion=False, pretty_exceptions_enable=False, rich_markup_mode=None)
    module.register(sub)
    command = get_group(sub).commands.get(name)
    if command is None:
        raise RuntimeError(f"mowerwatch.cli.{COMMANDS[name][0]}.register added no {name!r}")
    return command


class LazyCommands(TyperGroup):
    """The root group: lists :data:`COMMANDS` from their summaries, imports one when used."""

    def list_commands(self, ctx: Any) -> list[str]:
        eager = super().list_commands(ctx)
        return eager + [name for name in COMMANDS if name not in eager]

    def get_command(self, ctx: Any, cmd_name: str) -> Any:
        if cmd_name not in self.commands and cmd_name in COMMANDS:
            self.commands[cmd_name] = _load_command(cmd_name)
        return super().get_command(ctx, cmd_name)

    def format_commands(self, ctx: Any, formatter: Any) -> None:
        """The commands table of ``--help``, without importing any command module."""
        rows = []
        for name in self.list_commands(ctx):
            loaded = self.commands.get(name)
            if loaded is None:
                rows.append((name, COMMANDS[name][1]))
            elif not loaded.hidden:
                rows.append((name, loaded.get_short_help_str(formatter.width - 6 - len(name))))
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)

    def resolve_command(self, ctx: Any, args: list[str]) -> Any:
        try:
            return super().resolve_command(ctx, args)
        except Exception as err:  # a UsageError: suggest among the lazy names too
            message = getattr(err, "message", None)
            if message is None or "Did you mean" in message or not args:
                raise
            matches = get_close_matches(args[0], self.list_commands(ctx))
            if matches:
                hint = ", ".join(repr(m) for m in matches)
                err.message = f"{message.rstrip('.')}. Did you mean {hint}?"  # type: ignore[attr-defined]
            raise


app = typer.Typer(
    name="mowerwatch",
    cls=LazyCommands,
    help=(
        "Replay robot-mower logs through online external-force detectors into Rerun "
        "recordings.\n\nExample: mowerwatch replay samples/lift_front_driving.bag --save out.rrd"
    ),
    no_args_is_help=True,
    add_completion=False,
    add_help_option=False,  # declared in _root: typer's own would import pydantic when unused
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)


def fail(message: str, code: int = 2) -> typer.Exit:
    """Print one ``ERROR:`` line to stderr and return the Exit to raise."""
    typer.echo(f"ERROR: {message}", err=True)
    return typer.Exit(code)


def guarded(func: Callable[P, R]) -> Callable[P, R]:
    """Decorator for command functions: MowerwatchError -> one line + exit 2."""

    @wraps(func)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        from mowerwatch.stopping import StopRequest

        try:
            with StopRequest():  # SIGINT/SIGTERM: a stop request the command may honour
                return func(*args, **kwargs)
        except MowerwatchError as err:
            raise fail(str(err).splitlines()[0] if str(err) else type(err).__name__) from None
        except KeyboardInterrupt as err:
            raise fail("interrupted", getattr(err, "exit_code", 130)) from None

    return wrapper


def _version(value: bool) -> None:
    if value:
        typer.echo(f"mowerwatch {__version__}")
        raise typer.Exit()


def _help(ctx: typer.Context, value: bool) -> None:
    if value:
        typer.echo(ctx.get_help())
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
    show_help: bool = typer.Option(
        False, "--help", callback=_help, is_eager=True, help="Show this message and exit."
    ),
) -> None:
    """mowerwatch: detect lifts, collisions and wheel slip from IMU + wheel signals."""


def get_app() -> typer.Typer:
    """The app; its subcommands are imported when first used (see :data:`COMMANDS`)."""
    return app


_register_all = get_app  # older name, used by some tests


def main() -> None:
    """Console-script entry point."""
    try:
        app(prog_name="mowerwatch")  # typer exits the process itself
    except KeyboardInterrupt:  # Ctrl-C before a command took over its signals
        sys.stderr.write("ERROR: interrupted\n")
        sys.exit(130)


if __name__ == "__main__":  # pragma: no cover
    main()
