"""Text forms of an :class:`~mowerwatch.evaluation.aggregate.Evaluation`: the summary table
as GitHub markdown and as a compact terminal table (rich, imported when used); the first-label
table and confusion matrix, detection by event size and blind time as rows for either."""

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


# ---------------------------------------------------------------- first labels, size, blind


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


FIRST_LABEL_HEADER: tuple[str, ...] = (
    "case",
    "events",
    "detected",
    "first label right",
    "delay med s",
    "delay p95 s",
)


def first_label_rows(ev: Evaluation, detector: str) -> list[list[str]]:
    """Per case, then ``all``: events, detected, first label right, median / p95 delay."""
    summary = ev.detectors[detector]
    rows = []
    for cs in [*(summary.cases[c] for c in sorted(summary.cases)), summary.all]:
        d = cs.to_dict()
        rows.append(
            [
                cs.case,
                str(cs.n_events),
                str(cs.detected),
                str(cs.first_label_correct),
                _fmt(d["delay_median_s"]),
                _fmt(d["delay_p95_s"]),
            ]
        )
    return rows


def confusion_header(ev: Evaluation, detector: str) -> tuple[str, ...]:
    """``truth`` then the first-label columns of a detector's confusion matrix."""
    from mowerwatch.evaluation.breakdown import confusion_columns

    return ("truth", *confusion_columns(ev.detectors[detector].confusion))


def confusion_rows(ev: Evaluation, detector: str) -> list[list[str]]:
    """One row per truth kind: events per first label (columns of :func:`confusion_header`)."""
    matrix = ev.detectors[detector].confusion
    cols = confusion_header(ev, detector)[1:]
    return [[kind, *(str(row.get(c, 0)) for c in cols)] for kind, row in matrix.items()]


SIZE_HEADER: tuple[str, ...] = (
    "kind",
    "size",
    "events",
    "within 0.5 s",
    "within 1 s",
    "detected",
)


def size_rows(
    ev: Evaluation, detector: str, kinds: tuple[str, ...] | None = None
) -> list[list[str]]:
    """Per kind and size bin: events, detected within 0.5 s / 1 s of the onset and at all,
    as ``count (percent)``; only ``kinds`` when given."""

    def cell(k: int, n: int) -> str:
        return f"{k} ({100 * k / n:.0f} %)" if n else "-"

    rows = []
    for r in ev.detectors[detector].by_size:
        if kinds is not None and r.kind not in kinds:
            continue
        rows.append(
            [
                r.kind,
                r.label,
                str(r.n_events),
                *(cell(k, r.n_events) for k in r.within),
                cell(r.detected, r.n_events),
            ]
        )
    return rows


BLIND_HEADER: tuple[str, ...] = (
    "detector",
    "blind % of fault-free time",
    "driving %",
    "standing %",
)


def blind_rows(ev: Evaluation) -> list[list[str]]:
    """Per detector: share of fault-free time (all, driving, standing) it could not decide."""
    return [
        [name, *(_pct(s.blind_fraction(m)) for m in ("all", "driving", "standing"))]
        for name, s in ev.detectors.items()
    ]


SITUATION_HEADER: tuple[str, ...] = (
    "detector",
    "FA",
    "ff h",
    "FA/h",
    "drive FA",
    "drive h",
    "drive FA/h",
    "stand FA",
    "stand h",
    "stand FA/h",
)
"""FA = false alarms, ff h = fault-free hours: in all, while driving, while standing."""


def situation_rows(ev: Evaluation) -> list[list[str]]:
    """Per detector: false alarms, fault-free hours and false alarms per hour over all
    fault-free time, while driving and while standing (``-`` where the motion is unknown)."""
    rows = []
    for name, s in ev.detectors.items():
        row = [name]
        for mode in ("all", "driving", "standing"):
            v = s.situation(mode)
            row += ["-", "-", "-"] if v is None else [str(v[0]), f"{v[1]:.3f}", _fmt(v[2])]
        rows.append(row)
    return rows


def assumed_fault_free_line(ev: Evaluation) -> str | None:
    """The line naming the logs scored as fault-free for want of ground truth (None: none)."""
    logs = ev.settings.get("fault_free_assumed") or []
    if not logs:
        return None
    return f"taken as fault-free (no ground truth; --fault-free): {len(logs)} log(s): " + ", ".join(
        logs
    )


def log_warning_lines(ev: Evaluation) -> list[str]:
    """One line per warning of a scored log's replay (``warning: LOG: text``), as a replay
    of that log prints them: a score means little for a log replayed with damage, an IMU
    read as mounted otherwise, or far outside what the calibration covered."""
    return [f"warning: {e['log']}: {w}" for e in ev.logs for w in e.get("warnings") or []]


def markdown_table(header: tuple[str, ...] | list[str], rows: list[list[str]]) -> str:
    """A GitHub markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def rich_table(header: tuple[str, ...] | list[str], rows: list[list[str]], title: str) -> Any:
    """A compact :class:`rich.table.Table` (first column left, the others right)."""
    from rich import box
    from rich.table import Table

    table = Table(title=title or None, box=box.SIMPLE_HEAD, padding=(0, 1), pad_edge=False)
    for i, h in enumerate(header):
        table.add_column(h, justify="left" if i == 0 else "right", no_wrap=i == 0)
    for r in rows:
        table.add_row(*r)
    return table


def breakdown_tables(
    ev: Evaluation, detector: str
) -> list[tuple[str, tuple[str, ...], list[list[str]]]]:
    """``(title, header, rows)`` of the views beyond the summary table: first labels per
    case and the confusion matrix of ``detector``, its detection by event size (these three
    only when some log has truth events), every detector's false alarms by situation and its
    blind time."""
    situations = ("false alarms by situation", SITUATION_HEADER, situation_rows(ev))
    blind = ("blind time (could not decide)", BLIND_HEADER, blind_rows(ev))
    if not any(s.all.n_events for s in ev.detectors.values()):
        return [situations, blind]
    return [
        (f"{detector}: first label per case", FIRST_LABEL_HEADER, first_label_rows(ev, detector)),
        (
            f"{detector}: first label (rows: truth)",
            confusion_header(ev, detector),
            confusion_rows(ev, detector),
        ),
        (f"{detector}: detection by event size", SIZE_HEADER, size_rows(ev, detector)),
        situations,
        blind,
    ]
