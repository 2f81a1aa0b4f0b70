"""Scenario suites for evaluation: many logs plus one truth file (``suite.json``).

``suite.json`` lists every log with its scenario, seed, duration, fault-free duration and
events, so an evaluator can score detection (per event) and false alarms (per fault-free
hour) without opening the logs.

Seeds are split by role so that no two logs share random draws and calibration data never
doubles as test data: fault logs use seeds 0..n-1, fault-free calibration logs 100+, held-out
fault-free logs 200+ (the highest seed of a fault-free scenario is the held-out one). The
random streams are also keyed by the scenario name (:mod:`mowerwatch.sim.seeding`).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from mowerwatch.errors import SimulationError
from mowerwatch.sim.layouts import get_layout
from mowerwatch.sim.scenarios import FAULT_CASES, MODES
from mowerwatch.sim.writer import WriteSummary, write_log

SUITE_FILE = "suite.json"


@dataclass(frozen=True)
class SuiteEntry:
    """One log of a suite."""

    scenario: str
    seed: int
    duration_s: float
    terrain: str | None = None

    def file_name(self, fmt: str) -> str:
        """``<scenario>_s<seed>.<fmt>``, or ``<scenario>_<terrain>_s<seed>.<fmt>``."""
        if self.terrain:
            return f"{self.scenario}_{self.terrain}_s{self.seed}.{fmt}"
        return f"{self.scenario}_s{self.seed}.{fmt}"


FAULT_SEEDS_FROM = 0
"""Fault logs use seeds 0, 1, 2, ..."""
CALIBRATION_SEEDS_FROM = 100
"""Fault-free logs meant for calibration and threshold tuning use seeds 100, 101, ..."""
HELD_OUT_SEEDS_FROM = 200
"""Fault-free logs held out for false-alarm counting use seeds 200, 201, ... (the highest seed
of a fault-free scenario, which is how ``scripts/reproduce_thesis.py`` picks them)."""


MOWING_SEEDS_FROM = 10
"""Fault logs of the ``mowing`` suite use seeds 10, 11, ... (held out: no other suite uses
them, and nothing is tuned on fault logs)."""

MOWING_TERRAINS = ("gentle", "slopes", "rough", "bumpy", "steep_rough")
"""Terrains of the ``mowing`` suite: each fault case and the fault-free mowing on each."""


MOWING_TUNE_SEEDS_FROM = 50
"""Fault logs of the ``mowing_tune`` suite use seeds 50, 51, ...: the suite to tune detectors
and labels on, so that the ``mowing`` suite's seeds stay held out."""
MOWING_TUNE_HELD_OUT_FROM = 300
"""Fault-free held-out logs of the ``mowing_tune`` suite use seeds 300, 301, ..."""

MOWING_REPLICATE_SEEDS_FROM = 80
"""Fault logs of the ``mowing_replicate`` suite use seeds 80, 81, ...: a second held-out draw
of the ``mowing`` suite, to see how much its figures move with the seeds."""
MOWING_REPLICATE_HELD_OUT_FROM = 400
"""Fault-free held-out logs of the ``mowing_replicate`` suite use seeds 400, 401, ..."""

MOWING_REPLICATE2_SEEDS_FROM = 90
"""Fault logs of the ``mowing_replicate2`` suite use seeds 90, 91, ...: a third held-out draw
(added when the second one missed the detection target, to tell chance from a shortfall)."""
MOWING_REPLICATE2_HELD_OUT_FROM = 500
"""Fault-free held-out logs of the ``mowing_replicate2`` suite use seeds 500, 501, ..."""


def _mowing(
    duration_s: float,
    fault_free_s: float,
    fault_from: int = MOWING_SEEDS_FROM,
    held_out_from: int = HELD_OUT_SEEDS_FROM,
) -> list[SuiteEntry]:
    """Each ``mowing_<case>`` on each of :data:`MOWING_TERRAINS` (one seed each from
    ``fault_from``), and ``fault_free_mowing`` on each terrain twice: calibration (100+) and
    held out (``held_out_from``+)."""
    out = [
        SuiteEntry(f"mowing_{kind.value}", fault_from + i, duration_s, terrain)
        for kind in FAULT_CASES
        for i, terrain in enumerate(MOWING_TERRAINS)
    ]
    for i, terrain in enumerate(MOWING_TERRAINS):
        out.append(
            SuiteEntry("fault_free_mowing", CALIBRATION_SEEDS_FROM + i, fault_free_s, terrain)
        )
        out.append(SuiteEntry("fault_free_mowing", held_out_from + i, fault_free_s, terrain))
    return out


def _cases(n_seeds: int, duration_s: float) -> list[SuiteEntry]:
    return [
        SuiteEntry(f"{kind.value}_{mode}", FAULT_SEEDS_FROM + i, duration_s)
        for kind in FAULT_CASES
        for mode in MODES
        for i in range(n_seeds)
    ]


def _calibration(scenario: str, duration_s: float, i: int = 0) -> SuiteEntry:
    return SuiteEntry(scenario, CALIBRATION_SEEDS_FROM + i, duration_s)


def _held_out(scenario: str, duration_s: float, i: int = 0) -> SuiteEntry:
    return SuiteEntry(scenario, HELD_OUT_SEEDS_FROM + i, duration_s)


SUITES: dict[str, tuple[str, list[SuiteEntry]]] = {
    "smoke": (
        "1 seed of each of the 12 cases (20 s) + 60 s fault-free; for tests",
        [*_cases(1, 20.0), _calibration("fault_free_flat", 60.0)],
    ),
    "quick": (
        "2 seeds of each of the 12 cases (40 s) + a 10-minute realistic fault-free run",
        [*_cases(2, 40.0), _calibration("fault_free_mixed", 600.0)],
    ),
    "mowing": (
        "each fault case while mowing (turns, arcs, start, stop, pauses; lifts from 5 deg / "
        "3 cm; 150 s, held-out seeds 10+) on gentle, slopes, rough, bumpy and steep_rough "
        "ground + 10 min of fault-free mowing per terrain to calibrate (100+) and 10 min held "
        "out (200+)",
        _mowing(150.0, 600.0),
    ),
    "mowing_tune": (
        "the mowing suite with other seeds (fault logs 50+, held-out fault-free 300+): tune "
        "detectors and labels on it, report on `mowing`",
        _mowing(150.0, 600.0, MOWING_TUNE_SEEDS_FROM, MOWING_TUNE_HELD_OUT_FROM),
    ),
    "mowing_replicate": (
        "the mowing suite with a second set of held-out seeds (fault logs 80+, held-out "
        "fault-free 400+): nothing is tuned on it; it shows how far the mowing figures move "
        "with the draw",
        _mowing(150.0, 600.0, MOWING_REPLICATE_SEEDS_FROM, MOWING_REPLICATE_HELD_OUT_FROM),
    ),
    "mowing_replicate2": (
        "the mowing suite with a third set of held-out seeds (fault logs 90+, held-out "
        "fault-free 500+): nothing is tuned on it either",
        _mowing(150.0, 600.0, MOWING_REPLICATE2_SEEDS_FROM, MOWING_REPLICATE2_HELD_OUT_FROM),
    ),
    "thesis": (
        "5 seeds of each case (120 s) + 2 h mixed (1 h calibration, 1 h held out), "
        "30 min slopes, 30 min rough, 10 min standing",
        [
            *_cases(5, 120.0),
            _calibration("fault_free_mixed", 3600.0),
            _held_out("fault_free_mixed", 3600.0),
            _calibration("fault_free_slopes", 1800.0),
            _calibration("fault_free_rough", 1800.0),
            _calibration("fault_free_standing", 600.0),
        ],
    ),
}
"""Suite name -> (description, logs)."""


def write_suite(
    name: str,
    out_dir: Path,
    *,
    fmt: str = "bag",
    overwrite: bool = False,
    compression: str | None = "lz4",
    progress: Callable[[int, int, WriteSummary], None] | None = None,
    layout: str = "default",
    **overrides: Any,
) -> Path:
    """Write every log of suite ``name`` into ``out_dir`` and its ``suite.json``; returns
    the path of ``suite.json``. ROS1 bags are LZ4-compressed by default (``thesis`` is about
    5 h of logs: ~0.4 GB compressed, ~1.3 GB not). ``layout``: the topics of every log
    (:mod:`mowerwatch.sim.layouts`), recorded in ``suite.json``. Raises SimulationError for
    an unknown suite or layout."""
    if name not in SUITES:
        raise SimulationError(f"unknown suite {name!r}; known: {', '.join(sorted(SUITES))}")
    get_layout(layout)  # an unknown layout fails before any write
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise SimulationError(f"--out {out_dir} is a file; a suite needs a folder")
    out_dir.mkdir(parents=True, exist_ok=True)
    _, entries = SUITES[name]
    logs: list[dict[str, Any]] = []
    for i, entry in enumerate(entries):
        path = out_dir / entry.file_name(fmt)
        comp = compression if fmt == "bag" else None
        summary = write_log(
            path,
            entry.scenario,
            entry.duration_s,
            entry.seed,
            fmt=fmt,
            terrain=entry.terrain,
            overwrite=overwrite,
            compression=comp,
            layout=layout,
            **overrides,
        )
        logs.append(
            {
                "path": path.name,
                "scenario": entry.scenario,
                "terrain": entry.terrain or "",
                "seed": entry.seed,
                "duration_s": entry.duration_s,
                "fault_free_s": round(summary.fault_free_s, 3),
                "events": [asdict(e) for e in summary.truth],
            }
        )
        if progress is not None:
            progress(i + 1, len(entries), summary)
    doc = {
        "schema_version": 1,
        "suite": name,
        "format": fmt,
        "compression": compression if fmt == "bag" else None,
        "overrides": overrides,
        "layout": layout,
        "logs": logs,
        "total_duration_s": sum(log["duration_s"] for log in logs),
        "total_fault_free_s": round(sum(log["fault_free_s"] for log in logs), 3),
        "total_events": sum(len(log["events"]) for log in logs),
    }
    suite_path = out_dir / SUITE_FILE
    suite_path.write_text(json.dumps(doc, indent=2, sort_keys=True) + "\n")
    return suite_path
