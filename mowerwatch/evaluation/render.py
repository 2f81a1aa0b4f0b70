"""Text forms of an :class:`~mowerwatch.evaluation.aggregate.Evaluation`: the summary table
as GitHub markdown and as a compact terminal table (rich, imported when used)."""

from __future__ import annotations

from typing import Any

from mowerwatch.evaluation.aggregate import Evaluation


def _fmt(x: float | None, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)


def table_rows(ev: Evaluation) -> list[list[str]]:
    """Rows (as text) of the summary table: one per detector and case, then ``all``."""
    rows: list[list[str]] = []
    for name, summary in ev.detectors.items():
        for cs in [*(summary.cases[c] for c in sorted(summary.cases)), summary.all]:
            d = cs.to_dict()
            sides = " ".join(
                f"{s[:1].upper()}{v['detected']}/{v['n_events']}" for s, v in d["sides"].items()
            )
            rows.append(
                [
                    name,
                    cs.case + (f" ({sides})" if sides else ""),
                    str(cs.n_events),
                    str(cs.detected),
                    str(cs.missed),
                    str(cs.label_correct),
                    _fmt(d["delay_median_s"]),
                    _fmt(d["delay_p90_s"]),
                    _fmt(d["delay_max_s"]),
                    str(cs.false_alarms),
                    _fmt(cs.fault_free_h, ".3f"),
                    _fmt(cs.false_alarms_per_h, ".1f"),
                    _fmt(
                        None if cs.alarm_on_fraction is None else 100 * cs.alarm_on_fraction, ".1f"
                    ),
                ]
            )
    return rows


TABLE_HEADER: tuple[str, ...] = (
    "detector",
    "case",
    "events",
    "detected",
    "missed",
    "label ok",
    "delay med s",
    "delay p90 s",
    "delay max s",
    "false al.",
    "fault-free h",
    "FA/h",
    "on %",
)


def evaluation_markdown(ev: Evaluation) -> str:
    """The summary table as GitHub markdown."""
    lines = ["| " + " | ".join(TABLE_HEADER) + " |", "|" + "---|" * len(TABLE_HEADER)]
    lines += ["| " + " | ".join(r) + " |" for r in table_rows(ev)]
    return "\n".join(lines) + "\n"


RICH_HEADER: tuple[str, ...] = (
    "case",
    "n",
    "det",
    "miss",
    "label",
    "med s",
    "p90 s",
    "max s",
    "FA",
    "ff h",
    "FA/h",
    "on %",
)
"""Short column names of the terminal table (same columns as :data:`TABLE_HEADER` minus
the detector, which heads each block)."""


def evaluation_table(ev: Evaluation, title: str = "") -> Any:
    """The summary table as a compact :class:`rich.table.Table`: a heading row per detector,
    then its cases and ``all``. Delays: median / 90th percentile / max of detected events, s;
    FA = false alarms, ff h = fault-free hours in the row's mode, on % = share of that time
    the detector alarmed."""
    from rich import box
    from rich.table import Table
    from rich.text import Text

    table = Table(title=title or None, box=box.SIMPLE_HEAD, padding=(0, 1), pad_edge=False)
    for i, h in enumerate(RICH_HEADER):
        table.add_column(h, justify="left" if i == 0 else "right", no_wrap=i == 0)
    prev = None
    for row in table_rows(ev):
        if row[0] != prev:
            table.add_row(Text(row[0], style="bold"), *([""] * (len(RICH_HEADER) - 1)))
            prev = row[0]
        table.add_row(Text("  " + row[1]), *row[2:])
    return table
