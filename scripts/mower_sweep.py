"""Mower sweep (issue 12): do the detectors hold on other mowers, and which need their own
calibration?

Run (not in CI; the full sweep takes ~15 min on one core of a quiet machine)::

    nice .venv/bin/python scripts/mower_sweep.py [--workers 1] [--md FILE] [--json FILE]
    .venv/bin/python scripts/mower_sweep.py --quick          # 2 variants, short logs (~1 min)

For each variant of the simulated mower (:data:`VARIANTS`: baseline; mass 0.7x / 1.3x; motor
constant 0.8x / 1.2x; speed-loop gains 0.5x / 2x; IMU 0.10 m ahead of the rear axle; encoder
4x coarser / finer), all simulated straight into the engine (no files):

1. **calibrate** every detector on the variant's own fault-free mowing
   (``fault_free_mowing``, ``--calibration-min`` per terrain, seeds 100+), as
   ``mowerwatch calibrate`` does (:func:`mowerwatch.calibration.calibrate_logs`, non-strict);
2. **evaluate** the fault suite ``mowing_<case>`` (every fault case on every terrain, seeds
   400+, ``--fault-s`` each) and held-out ``fault_free_mowing`` (seeds 600+,
   ``--held-out-min`` per terrain) with :mod:`mowerwatch.evaluation` (:func:`run_source` jobs
   through a :class:`concurrent.futures.Executor`, :func:`score_runs`), the combined decision;
3. evaluate the same logs with the **baseline's** calibration, to show which variants need
   their own.

Seeds: none of the held-out ``mowing`` suite (10-14, 200-204) or the tuning suite (50-54,
300-304); the same seeds for every variant, so the variants see the same plans (paired).

Then the **unseen mower** (:func:`draw_unseen`): one variant drawn from a seeded random
distribution over every knob (seed :data:`UNSEEN_SEED`, drawn once, never tuned on), mowing
with turns on ``steep_rough`` (20 deg hills, roots, tussocks; its bump heights and grass
scaled by a drawn ``terrain_scale``), calibrated on its own 15 fault-free minutes and
scored on ``mowing_<case>`` (seeds 800+) and 30 held-out fault-free minutes (seeds 900+).

Figures per row (combined decision; ``docs/evaluation.md`` matching rule): detected % of all
events; the lowest per-case (``kind/mode``) detected %; median / p95 delay of detected events
(s); first label right % (the label of the detecting onset = the event's kind, of all
events); false alarms per hour on the held-out fault-free logs (count / hours). ``targets``
lists the issue-12 targets missed (every case >= 95 %, median <= 0.3 s, p95 <= 1 s, first
label >= 90 %, <= 0.1 FA/h). A variant **needs its own calibration** when with the baseline's
calibration it misses a target its own meets, or loses more than 2 points of detection or 5
of first label, or raises more than 1.5x + 2 of its own false alarms.

Interface (stable; the one-command ``docs/results.md`` regeneration calls it)::

    import importlib.util
    spec = importlib.util.spec_from_file_location("mower_sweep", "scripts/mower_sweep.py")
    sweep = importlib.util.module_from_spec(spec); spec.loader.exec_module(sweep)

    result = sweep.run_sweep(quick=False, workers=1, executor=None, unseen=True, echo=print)
    md: str = sweep.sweep_markdown(result)          # the tables + how they were made
    md = sweep.sweep_markdown(None, quick=True)     # runs the sweep itself (same kwargs)

``run_sweep`` returns a :class:`SweepResult` (``.variants``: :class:`VariantResult` rows,
``.unseen``, ``.settings``; ``.to_dict()`` for JSON). ``sweep_markdown`` returns markdown
starting with a ``###`` heading.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections import defaultdict
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mowerwatch.sim.params import MowerParams
from mowerwatch.sim.scenarios import FAULT_CASES
from mowerwatch.sim.suites import MOWING_TERRAINS

CALIBRATION_SEED = 100
"""Fault-free calibration logs: seeds 100, 101, ... (one per terrain)."""
FAULT_SEED = 400
"""Fault logs: seeds 400, 401, ... (one per terrain, per repeat)."""
HELD_OUT_SEED = 600
"""Held-out fault-free logs: seeds 600, 601, ..."""
UNSEEN_SEED = 20261216
"""Seed of the one draw of the unseen mower (stated, drawn once, never tuned on)."""
UNSEEN_FAULT_SEED = 800
UNSEEN_HELD_OUT_SEED = 900
UNSEEN_CALIBRATION_SEED = 700
UNSEEN_TERRAIN = "steep_rough"

TARGET_CASE_DETECTED = 0.95
TARGET_MEDIAN_S = 0.3
TARGET_P95_S = 1.0
TARGET_FIRST_LABEL = 0.90
TARGET_FA_PER_H = 0.1

_BASE = MowerParams()


@dataclass(frozen=True)
class Variant:
    """A simulated mower: a name, what differs, and its :class:`MowerParams` overrides."""

    name: str
    description: str
    overrides: dict[str, Any] = field(default_factory=dict)
    terrain: str | None = None
    """Only for the unseen mower: every log on this terrain."""


def _gains(factor: float) -> dict[str, Any]:
    return {
        "pid_kp_a_s_rad": round(_BASE.pid_kp_a_s_rad * factor, 6),
        "pid_ki_a_rad": round(_BASE.pid_ki_a_rad * factor, 6),
    }


VARIANTS: tuple[Variant, ...] = (
    Variant("baseline", "the thesis mower (11 kg, kt 4.68 N m/A, IMU on the axle)"),
    Variant("mass_0.7x", "mass 7.7 kg", {"mass_kg": round(0.7 * _BASE.mass_kg, 6)}),
    Variant("mass_1.3x", "mass 14.3 kg", {"mass_kg": round(1.3 * _BASE.mass_kg, 6)}),
    Variant(
        "kt_0.8x",
        "motor constant 3.74 N m/A (more current per newton)",
        {"torque_constant_nm_a": round(0.8 * _BASE.torque_constant_nm_a, 6)},
    ),
    Variant(
        "kt_1.2x",
        "motor constant 5.61 N m/A (less current per newton)",
        {"torque_constant_nm_a": round(1.2 * _BASE.torque_constant_nm_a, 6)},
    ),
    Variant("gains_0.5x", "speed-loop Kp, Ki halved", _gains(0.5)),
    Variant("gains_2x", "speed-loop Kp, Ki doubled", _gains(2.0)),
    Variant("imu_x+0.10", "IMU 0.10 m ahead of the rear axle", {"imu_offset_x_m": 0.10}),
    Variant("ticks_512", "encoder 512 ticks/rev (4x coarser)", {"wheel_ticks_per_rev": 512}),
    Variant("ticks_8192", "encoder 8192 ticks/rev (4x finer)", {"wheel_ticks_per_rev": 8192}),
)
"""The swept variants (the first is the baseline)."""

QUICK_VARIANTS = ("baseline", "imu_x+0.10")


@dataclass(frozen=True)
class Durations:
    """How much is simulated per variant."""

    terrains: tuple[str, ...] = MOWING_TERRAINS
    cases: tuple[str, ...] = tuple(k.value for k in FAULT_CASES)
    fault_s: float = 150.0
    """Length of each fault log, s (one per case and terrain)."""
    calibration_min: float = 10.0
    """Fault-free calibration per terrain, min."""
    held_out_min: float = 10.0
    """Held-out fault-free per terrain, min."""
    unseen_fault_repeats: int = 3
    """Fault logs per case for the unseen mower (each ``fault_s``)."""
    unseen_calibration_min: float = 15.0
    unseen_held_out_min: float = 30.0


QUICK = Durations(
    terrains=("gentle",),
    cases=("lift_front", "collision"),
    fault_s=45.0,
    calibration_min=2.0,
    held_out_min=1.0,
    unseen_fault_repeats=1,
    unseen_calibration_min=2.0,
    unseen_held_out_min=1.0,
)


@dataclass
class Figures:
    """The combined decision's figures on one set of logs."""

    n_events: int
    detected: int
    first_label_right: int
    case_detected: dict[str, tuple[int, int]]
    """case -> (detected, events)."""
    delay_median_s: float | None
    delay_p95_s: float | None
    false_alarms: int
    fault_free_h: float
    skipped: dict[str, str] = field(default_factory=dict)
    """Detectors that could not run, with the reason."""

    @property
    def detected_rate(self) -> float | None:
        """Share of events detected."""
        return self.detected / self.n_events if self.n_events else None

    @property
    def first_label_rate(self) -> float | None:
        """Share of events whose first (detecting) label is their kind."""
        return self.first_label_right / self.n_events if self.n_events else None

    @property
    def worst_case(self) -> tuple[str, float] | None:
        """The case with the lowest detected share, and that share."""
        rates = [(d / n, c) for c, (d, n) in self.case_detected.items() if n]
        if not rates:
            return None
        rate, case = min(rates)
        return case, rate

    @property
    def fa_per_h(self) -> float | None:
        """False alarms per held-out fault-free hour."""
        return self.false_alarms / self.fault_free_h if self.fault_free_h > 0 else None

    def missed_targets(self) -> list[str]:
        """The issue-12 targets these figures miss (short names)."""
        out = []
        worst = self.worst_case
        if worst is None or worst[1] < TARGET_CASE_DETECTED:
            out.append("cases")
        if self.delay_median_s is None or self.delay_median_s > TARGET_MEDIAN_S:
            out.append("median")
        if self.delay_p95_s is None or self.delay_p95_s > TARGET_P95_S:
            out.append("p95")
        rate = self.first_label_rate
        if rate is None or rate < TARGET_FIRST_LABEL:
            out.append("label")
        fa = self.fa_per_h
        if fa is None or fa > TARGET_FA_PER_H:
            out.append("FA/h")
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON form (with the derived rates)."""
        d = asdict(self)
        d["case_detected"] = {c: list(v) for c, v in self.case_detected.items()}
        d.update(
            detected_rate=self.detected_rate,
            first_label_rate=self.first_label_rate,
            worst_case=list(self.worst_case) if self.worst_case else None,
            fa_per_h=self.fa_per_h,
            missed_targets=self.missed_targets(),
        )
        return d


@dataclass
class VariantResult:
    """One variant: figures with its own calibration and with the baseline's."""

    variant: Variant
    own: Figures
    baseline_cal: Figures | None
    """None for the baseline itself."""
    not_calibrated: dict[str, str] = field(default_factory=dict)
    """Detectors its own calibration could not fit, with the reason."""

    def needs_own_calibration(self) -> tuple[bool, list[str]] | None:
        """(needs it, why) by the rule in the module docstring; None for the baseline."""
        b, o = self.baseline_cal, self.own
        if b is None:
            return None
        why = [f"{t} missed" for t in b.missed_targets() if t not in o.missed_targets()]
        if (o.detected_rate or 0.0) - (b.detected_rate or 0.0) > 0.02:
            why.append("detection lower")
        if (o.first_label_rate or 0.0) - (b.first_label_rate or 0.0) > 0.05:
            why.append("first label lower")
        if b.false_alarms > 1.5 * o.false_alarms + 2:
            why.append(f"FA {b.false_alarms} vs {o.false_alarms}")
        return bool(why), why

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        need = self.needs_own_calibration()
        return {
            "variant": asdict(self.variant),
            "own": self.own.to_dict(),
            "baseline_calibration": self.baseline_cal.to_dict() if self.baseline_cal else None,
            "not_calibrated": self.not_calibrated,
            "needs_own_calibration": None if need is None else {"needs": need[0], "why": need[1]},
        }


@dataclass
class SweepResult:
    """Everything :func:`sweep_markdown` prints."""

    variants: list[VariantResult]
    unseen: VariantResult | None
    settings: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {
            "variants": [v.to_dict() for v in self.variants],
            "unseen": self.unseen.to_dict() if self.unseen else None,
            "settings": self.settings,
        }


# ----------------------------------------------------------------------------- the draw
def draw_unseen(seed: int = UNSEEN_SEED) -> Variant:
    """The unseen mower: every knob drawn from a seeded distribution (wide enough to leave
    the swept ranges), on :data:`UNSEEN_TERRAIN` with a drawn ``terrain_scale``.

    Mass 7.7-14.3 kg (uniform) with the yaw inertia following it; motor constant, Kp and Ki
    each 0.6-1.7x (log-uniform, independently); the IMU anywhere in a box 0.15 m ahead/behind,
    0.08 m to the sides, 0-0.12 m up; encoder 256-8192 ticks/rev (log-uniform); sensor noise
    0.6-1.6x; tyre grip 0.6-0.9; rolling resistance 0.08-0.13; grass fluctuation 0.7-1.4x;
    terrain_scale 0.8-1.3.
    """
    rng = np.random.default_rng(seed)

    def logu(lo: float, hi: float) -> float:
        return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))

    mass = float(rng.uniform(7.7, 14.3))
    o: dict[str, Any] = {
        "mass_kg": round(mass, 3),
        "yaw_inertia_kg_m2": round(_BASE.yaw_inertia_kg_m2 * mass / _BASE.mass_kg, 4),
        "torque_constant_nm_a": round(_BASE.torque_constant_nm_a * logu(0.6, 1.7), 4),
        "pid_kp_a_s_rad": round(_BASE.pid_kp_a_s_rad * logu(0.6, 1.7), 4),
        "pid_ki_a_rad": round(_BASE.pid_ki_a_rad * logu(0.6, 1.7), 4),
        "imu_offset_x_m": round(float(rng.uniform(-0.15, 0.15)), 3),
        "imu_offset_y_m": round(float(rng.uniform(-0.08, 0.08)), 3),
        "imu_offset_z_m": round(float(rng.uniform(0.0, 0.12)), 3),
        "wheel_ticks_per_rev": round(logu(256, 8192)),
        "noise_scale": round(logu(0.6, 1.6), 3),
        "friction_coefficient": round(float(rng.uniform(0.6, 0.9)), 3),
        "rolling_resistance_coeff": round(float(rng.uniform(0.08, 0.13)), 4),
        "grass_drag_sigma_n": round(_BASE.grass_drag_sigma_n * logu(0.7, 1.4), 3),
        "terrain_scale": round(float(rng.uniform(0.8, 1.3)), 3),
    }
    MowerParams().with_overrides(**o)  # inside the model
    return Variant("unseen", f"drawn with seed {seed}", o, terrain=UNSEEN_TERRAIN)


# ----------------------------------------------------------------------------- jobs
Job = tuple[str, int, str, float, dict[str, Any], dict[str, Any]]
"""(scenario, seed, terrain, duration s, MowerParams overrides, detector config)."""


def calibrate_job(
    job: tuple[dict[str, Any], tuple[tuple[str, int], ...], float],
) -> tuple[dict[str, Any], dict[str, str]]:
    """Fit every detector (non-strict, as ``mowerwatch calibrate``) on fault-free mowing of
    one variant: ``(overrides, ((terrain, seed), ...), minutes each)`` -> (tables, not fitted)."""
    from mowerwatch.calibration import calibrate_logs
    from mowerwatch.engine.replay import collect
    from mowerwatch.sim.source import SimSource

    overrides, logs_at, minutes = job
    logs = [
        collect(SimSource("fault_free_mowing", 60.0 * minutes, seed, terrain=t, **overrides))
        for t, seed in logs_at
    ]
    reasons: dict[str, str] = {}
    tables = calibrate_logs(
        logs,
        names=[f"fault_free_mowing/{t}/s{s}" for t, s in logs_at],
        strict=False,
        not_fitted=reasons,
    )
    return tables, reasons


def run_job(job: Job) -> Any:
    """Replay one simulated log through the detectors of ``config`` -> a ``LogRun``."""
    from mowerwatch.evaluation.runs import RunSpec, build_detectors, run_source
    from mowerwatch.sim.source import SimSource

    scenario, seed, terrain, duration_s, overrides, config = job
    src = SimSource(scenario, duration_s, seed, terrain=terrain, **overrides)
    src.name = f"sim:{scenario}/{terrain}/s{seed}"
    detectors, skipped = build_detectors(src.available, RunSpec(config=config))
    return run_source(src, detectors, skipped=skipped)


def figures(runs: Sequence[Any]) -> Figures:
    """Score runs (:func:`mowerwatch.evaluation.runs.score_runs`) and pool the combined
    decision: events of every run, false alarms of the fault-free (event-less) runs."""
    from mowerwatch.evaluation.aggregate import COMBINED
    from mowerwatch.evaluation.runs import score_runs

    ev = score_runs(runs)
    n = det = right = 0
    cases: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    delays: list[float] = []
    fas = 0
    ff_ns = 0
    for s in ev.scores:
        if s.detector != COMBINED:
            continue
        for m in s.matches:
            n += 1
            cases[m.case][1] += 1
            if m.detected:
                det += 1
                cases[m.case][0] += 1
                delays.append((m.delay_ns or 0) / 1e9)
                right += m.alarm_fault == m.event.kind
        if not s.matches:
            fas += len(s.false_alarms)
            ff_ns += s.fault_free_ns
    skipped = {k: v for r in runs for k, v in r.skipped.items()}
    return Figures(
        n_events=n,
        detected=det,
        first_label_right=right,
        case_detected={c: (v[0], v[1]) for c, v in sorted(cases.items())},
        delay_median_s=float(np.median(delays)) if delays else None,
        delay_p95_s=float(np.percentile(delays, 95)) if delays else None,
        false_alarms=fas,
        fault_free_h=ff_ns / 3.6e12,
        skipped=skipped,
    )


def _map(executor: Executor | None, fn: Callable[[Any], Any], jobs: Iterable[Any]) -> list[Any]:
    jobs = list(jobs)
    if executor is None:
        return [fn(j) for j in jobs]
    return list(executor.map(fn, jobs))


def _eval_jobs(v: Variant, d: Durations, *, unseen: bool) -> list[tuple[str, int, str, float]]:
    """(scenario, seed, terrain, duration) of the fault and held-out logs of a variant."""
    if unseen:
        t = v.terrain or UNSEEN_TERRAIN
        out = [
            (f"mowing_{c}", UNSEEN_FAULT_SEED + k, t, d.fault_s)
            for c in d.cases
            for k in range(d.unseen_fault_repeats)
        ]
        n_ho = max(1, round(d.unseen_held_out_min / 15.0))
        out += [
            ("fault_free_mowing", UNSEEN_HELD_OUT_SEED + k, t, 60.0 * d.unseen_held_out_min / n_ho)
            for k in range(n_ho)
        ]
        return out
    out = [
        (f"mowing_{c}", FAULT_SEED + i, t, d.fault_s)
        for c in d.cases
        for i, t in enumerate(d.terrains)
    ]
    out += [
        ("fault_free_mowing", HELD_OUT_SEED + i, t, 60.0 * d.held_out_min)
        for i, t in enumerate(d.terrains)
    ]
    return out


def run_sweep(
    *,
    quick: bool = False,
    workers: int = 1,
    executor: Executor | None = None,
    variants: Sequence[str] | None = None,
    unseen: bool = True,
    durations: Durations | None = None,
    echo: Callable[[str], None] = lambda _s: None,
) -> SweepResult:
    """Calibrate and evaluate every variant (``variants``: names from :data:`VARIANTS`,
    default all, or :data:`QUICK_VARIANTS` with ``quick``), and the unseen mower.

    ``executor`` runs the calibrations and replays (e.g. a ProcessPoolExecutor); without one,
    ``workers > 1`` makes a process pool of that size and ``workers == 1`` runs everything in
    this process. ``echo`` gets progress lines.
    """
    d = durations or (QUICK if quick else Durations())
    names = list(variants or (QUICK_VARIANTS if quick else [v.name for v in VARIANTS]))
    by_name = {v.name: v for v in VARIANTS}
    unknown = [n for n in names if n not in by_name]
    if unknown:
        raise ValueError(f"unknown variant(s) {', '.join(unknown)}; known: {', '.join(by_name)}")
    if "baseline" not in names:
        names.insert(0, "baseline")
    chosen = [by_name[n] for n in names]
    for v in chosen:  # fail now, not after minutes of simulation
        MowerParams().with_overrides(**v.overrides)
    t0 = time.perf_counter()
    own_pool = executor is None and workers > 1
    pool: Executor | None = ProcessPoolExecutor(max_workers=workers) if own_pool else executor
    try:
        cal_logs = tuple((t, CALIBRATION_SEED + i) for i, t in enumerate(d.terrains))
        cal_jobs = [(v.overrides, cal_logs, d.calibration_min) for v in chosen]
        drawn = draw_unseen() if unseen else None
        if drawn is not None:
            cal_jobs.append(
                (
                    drawn.overrides,
                    ((UNSEEN_TERRAIN, UNSEEN_CALIBRATION_SEED),),
                    d.unseen_calibration_min,
                )
            )
        echo(f"calibrating {len(cal_jobs)} mowers ...")
        cals = _map(pool, calibrate_job, cal_jobs)
        base_cfg = cals[0][0]
        echo(f"  done in {time.perf_counter() - t0:.0f} s")
        jobs: list[Job] = []
        spans: list[tuple[str, str, int, int]] = []  # (variant, calibration, lo, hi)
        everyone = [*chosen, *([drawn] if drawn is not None else [])]
        for k, v in enumerate(everyone):
            logs = _eval_jobs(v, d, unseen=v is drawn)
            cfgs = [("own", cals[k][0])] + ([] if k == 0 else [("baseline", base_cfg)])
            for tag, cfg in cfgs:
                lo = len(jobs)
                jobs += [(s, seed, t, dur, v.overrides, cfg) for s, seed, t, dur in logs]
                spans.append((v.name, tag, lo, len(jobs)))
        echo(f"replaying {len(jobs)} logs ...")
        runs = _map(pool, run_job, jobs)
    finally:
        if own_pool and pool is not None:
            pool.shutdown(wait=True)
    figs: dict[tuple[str, str], Figures] = {
        (name, tag): figures(runs[lo:hi]) for name, tag, lo, hi in spans
    }
    results = [
        VariantResult(v, figs[(v.name, "own")], figs.get((v.name, "baseline")), cals[k][1])
        for k, v in enumerate(chosen)
    ]
    unseen_res = None
    if drawn is not None:
        unseen_res = VariantResult(
            drawn, figs[("unseen", "own")], figs[("unseen", "baseline")], cals[-1][1]
        )
    wall = time.perf_counter() - t0
    echo(f"swept in {wall:.0f} s")
    settings = {
        "quick": quick,
        "durations": asdict(d),
        "seeds": {
            "calibration": CALIBRATION_SEED,
            "fault": FAULT_SEED,
            "held_out": HELD_OUT_SEED,
            "unseen_draw": UNSEEN_SEED,
            "unseen_calibration": UNSEEN_CALIBRATION_SEED,
            "unseen_fault": UNSEEN_FAULT_SEED,
            "unseen_held_out": UNSEEN_HELD_OUT_SEED,
        },
        "workers": workers,
        "wall_s": round(wall, 1),
    }
    return SweepResult(results, unseen_res, settings)


# ----------------------------------------------------------------------------- markdown
def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100.0 * x:.1f}"


def _s(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


TABLE_HEAD = (
    "| variant | calibration | events | detected % | min case % (case) | median / p95 delay s "
    "| first label right % | FA/h held out (n / h) | targets missed |"
)


def _row(name: str, tag: str, f: Figures) -> str:
    worst = f.worst_case
    worst_s = "-" if worst is None else f"{100.0 * worst[1]:.0f} ({worst[0]})"
    fa = (
        "-" if f.fa_per_h is None else f"{f.fa_per_h:.2f} ({f.false_alarms} / {f.fault_free_h:.2f})"
    )
    missed = ", ".join(f.missed_targets()) or "none"
    return (
        f"| {name} | {tag} | {f.n_events} | {_pct(f.detected_rate)} | {worst_s} | "
        f"{_s(f.delay_median_s)} / {_s(f.delay_p95_s)} | {_pct(f.first_label_rate)} | {fa} | "
        f"{missed} |"
    )


def _verdict(r: VariantResult) -> str:
    need = r.needs_own_calibration()
    if need is None:
        return "(reference)"
    return ("yes: " + "; ".join(need[1])) if need[0] else "no"


def sweep_markdown(result: SweepResult | None = None, **run_kwargs: Any) -> str:
    """The sweep as markdown: one table of every variant with its own and the baseline's
    calibration, which variants need their own calibration, and the unseen mower. Without
    ``result`` it runs :func:`run_sweep` with ``run_kwargs`` first."""
    if result is None:
        result = run_sweep(**run_kwargs)
    d = result.settings["durations"]
    seeds = result.settings["seeds"]
    lines = [
        "### Mower sweep (issue 12)",
        "",
        f"`scripts/mower_sweep.py{' --quick' if result.settings['quick'] else ''}`: every "
        f"variant calibrated on its own fault-free mowing ({d['calibration_min']:g} min on each "
        f"of {', '.join(d['terrains'])}; seeds {seeds['calibration']}+), scored on "
        f"`mowing_<case>` ({', '.join(d['cases'])}; {d['fault_s']:g} s per case and terrain, "
        f"seeds {seeds['fault']}+) and held-out fault-free mowing ({d['held_out_min']:g} min per "
        f"terrain, seeds {seeds['held_out']}+); `combined` decision. `baseline` calibration = "
        "the same logs scored with the baseline mower's calibration. Targets: every case "
        ">= 95 %, median <= 0.3 s, p95 <= 1 s, first label >= 90 %, <= 0.1 FA/h. "
        f"Wall time {result.settings['wall_s']:.0f} s with {result.settings['workers']} "
        "worker(s).",
        "",
        TABLE_HEAD,
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result.variants:
        lines.append(_row(r.variant.name, "own", r.own))
        if r.baseline_cal is not None:
            lines.append(_row(r.variant.name, "baseline", r.baseline_cal))
    lines += [
        "",
        "Needs its own calibration (with the baseline's it misses a target its own meets, "
        "loses > 2 points of detection or > 5 of first label, or raises > 1.5x + 2 of its "
        "false alarms):",
        "",
        "| variant | what differs | needs own calibration | not calibrated |",
        "|---|---|---|---|",
    ]
    for r in result.variants:
        nc = ", ".join(sorted(r.not_calibrated)) or "-"
        lines.append(f"| {r.variant.name} | {r.variant.description} | {_verdict(r)} | {nc} |")
    u = result.unseen
    if u is not None:
        knobs = ", ".join(f"`{k} = {v}`" for k, v in u.variant.overrides.items())
        lines += [
            "",
            f"**Unseen mower** (drawn once with seed {seeds['unseen_draw']}, never tuned on): "
            f"{knobs}; mowing with turns on `{u.variant.terrain}`, calibrated on its own "
            f"{d['unseen_calibration_min']:g} fault-free minutes (seed "
            f"{seeds['unseen_calibration']}), scored on {d['unseen_fault_repeats']} "
            f"`mowing_<case>` log(s) per case (seeds {seeds['unseen_fault']}+) and "
            f"{d['unseen_held_out_min']:g} held-out fault-free minutes (seeds "
            f"{seeds['unseen_held_out']}+):",
            "",
            TABLE_HEAD,
            "|---|---|---|---|---|---|---|---|---|",
            _row("unseen", "own", u.own),
        ]
        if u.baseline_cal is not None:
            lines.append(_row("unseen", "baseline", u.baseline_cal))
        per_case = ", ".join(f"{c} {det}/{n}" for c, (det, n) in u.own.case_detected.items())
        lines += ["", f"Unseen mower, own calibration, detected per case: {per_case}."]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter
    )
    ap.add_argument("--quick", action="store_true", help="2 variants, short logs (for tests)")
    ap.add_argument("--workers", type=int, default=1, help="process-pool size (1: no pool)")
    ap.add_argument("--variant", action="append", help="variant name (repeatable); default all")
    ap.add_argument("--no-unseen", action="store_true", help="skip the unseen mower")
    ap.add_argument("--fault-s", type=float, help="length of each fault log, s (default 150)")
    ap.add_argument("--calibration-min", type=float, help="calibration per terrain, min (10)")
    ap.add_argument("--held-out-min", type=float, help="held-out per terrain, min (10)")
    ap.add_argument("--md", type=Path, help="write the markdown here too")
    ap.add_argument("--json", type=Path, help="write every figure as JSON")
    args = ap.parse_args(argv)
    if args.workers < 1:
        print("ERROR: --workers must be >= 1", file=sys.stderr)
        return 2
    d = QUICK if args.quick else Durations()
    changes: Mapping[str, float | None] = {
        "fault_s": args.fault_s,
        "calibration_min": args.calibration_min,
        "held_out_min": args.held_out_min,
    }
    for key, value in changes.items():
        if value is not None:
            if not value > 0:
                print(f"ERROR: --{key.replace('_', '-')} must be > 0", file=sys.stderr)
                return 2
            d = Durations(**{**asdict(d), key: value})
    try:
        result = run_sweep(
            quick=args.quick,
            workers=args.workers,
            variants=args.variant,
            unseen=not args.no_unseen,
            durations=d,
            echo=lambda s: print(s, file=sys.stderr, flush=True),
        )
    except ValueError as err:
        print(f"ERROR: {err}", file=sys.stderr)
        return 2
    result.settings["command"] = " ".join(["scripts/mower_sweep.py", *(argv or sys.argv[1:])])
    md = sweep_markdown(result)
    print(md)
    if args.md:
        args.md.write_text(md)
    if args.json:
        args.json.write_text(json.dumps(result.to_dict(), indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
