"""Command-line interface: a thin typer shell over the library.

Each subcommand lives in its own module with a ``register(app)`` function. Errors raised on
purpose (:class:`~mowerwatch.errors.MowerwatchError`) become one ``ERROR: ...`` line on
stderr and exit code 2; nothing else is caught here, so a bug still shows its traceback.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from functools import wraps
from typing import ParamSpec, TypeVar

import typer

from mowerwatch import __version__
from mowerwatch.errors import MowerwatchError

P = ParamSpec("P")
R = TypeVar("R")

app = typer.Typer(
    name="mowerwatch",
    help=(
        "Replay robot-mower logs through online external-force detectors into Rerun "
        "recordings.\n\nExample: mowerwatch replay samples/lift_front_driving.bag --save out.rrd"
    ),
    no_args_is_help=True,
    add_completion=False,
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


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """mowerwatch: detect lifts, collisions and wheel slip from IMU + wheel signals."""


_REGISTERED: list[str] = []


def get_app() -> typer.Typer:
    """The app with every subcommand registered (idempotent; used by main and tests)."""
    import importlib

    if _REGISTERED:
        return app
    for mod in ("replay", "info", "simulate", "calibrate", "evaluate", "diff"):
        try:
            module = importlib.import_module(f"mowerwatch.cli.{mod}")
        except ModuleNotFoundError as err:  # a subcommand not written yet
            if err.name != f"mowerwatch.cli.{mod}":
                raise
            continue
        module.register(app)
        _REGISTERED.append(mod)
    return app


_register_all = get_app  # older name, used by some tests


def main() -> None:
    """Console-script entry point."""
    try:
        get_app()(prog_name="mowerwatch")  # typer exits the process itself
    except KeyboardInterrupt:  # Ctrl-C before a command took over its signals
        sys.stderr.write("ERROR: interrupted\n")
        sys.exit(130)


if __name__ == "__main__":  # pragma: no cover
    main()
