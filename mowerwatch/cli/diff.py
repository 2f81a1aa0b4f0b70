"""``mowerwatch diff``: are two recordings the same on the log clock?"""

from __future__ import annotations

from pathlib import Path

import typer

from mowerwatch.cli import guarded

HELP = """Compare two recordings (.rrd) column by column on the log clock: every entity and
component, its row times and values, NaN equal to NaN, floats within --rtol/--atol. Row ids
and chunking (which differ between runs) are ignored.

Exit codes: 0 equal, 1 different, 2 error (a file missing or not a recording).

Example: mowerwatch diff before.rrd after.rrd
"""


def register(app: typer.Typer) -> None:
    """Add the ``diff`` command to ``app``."""

    @app.command("diff", help=HELP)
    @guarded
    def diff_command(
        a: Path = typer.Argument(..., help="First recording (.rrd)."),
        b: Path = typer.Argument(..., help="Second recording (.rrd)."),
        rtol: float = typer.Option(1e-9, "--rtol", help="Relative float tolerance."),
        atol: float = typer.Option(0.0, "--atol", help="Absolute float tolerance."),
        most: int = typer.Option(20, "--most", help="Print at most this many differences."),
    ) -> None:
        from mowerwatch.apps.diff import diff_recordings
        from mowerwatch.errors import MowerwatchError

        for p in (a, b):
            if not p.is_file():
                raise MowerwatchError(f"{p}: no such recording")
        if not (rtol >= 0 and atol >= 0):
            raise MowerwatchError("--rtol and --atol must be >= 0")
        result = diff_recordings(a, b, rtol=rtol, atol=atol)
        if result.equal:
            typer.echo(
                f"equal: {result.columns_compared} columns, {result.rows_compared} rows "
                f"(rtol {rtol:g}, atol {atol:g})"
            )
            return
        typer.echo(
            f"different: {len(result.differences)} of {result.columns_compared} columns differ"
        )
        for d in result.differences[:most]:
            typer.echo(f"  {d}")
        if len(result.differences) > most:
            typer.echo(f"  ... {len(result.differences) - most} more (use --most)")
        raise typer.Exit(1)
