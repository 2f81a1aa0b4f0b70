#!/usr/bin/env python3
"""Reproduce the thesis's comparison on a simulator suite and write docs/results.md.

One command::

    .venv/bin/python scripts/reproduce_thesis.py            # full suite
    .venv/bin/python scripts/reproduce_thesis.py --quick    # small suite, a few minutes

Steps (each prints progress and its wall time):

1. ``mowerwatch simulate --suite NAME --out DIR`` (skipped with ``--reuse`` when DIR holds logs).
2. Split the suite by its truth sidecars: fault-free logs (no events) and fault logs. Of each
   fault-free scenario with several seeds the highest seed is *held out*; the other fault-free
   logs are the *calibration* logs. When nothing is held out (e.g. ``quick``), one more
   fault-free log of the first calibration scenario is simulated with a new seed.
3. ``mowerwatch calibrate CALIBRATION... --out DIR/mower.toml``.
4. Replay every log once with every detector at the thesis's alpha = 5 %, keeping each
   detector's statistic/threshold ratio (``mowerwatch.evaluation.runs.run_logs``).
5. Score at alpha = 5 % (the thesis setting).
6. Tune one ``threshold_scale`` per detector on the calibration logs for at most 0.1 false
   alarms per fault-free hour (one per 10 h): the ratio-rescaling estimate
   starts the exact re-run search (``mowerwatch.evaluation.tuning.tune_scales_exact``, the
   one ``mowerwatch evaluate --far-per-hour`` runs; rule in docs/evaluation.md); then replay and
   score again with those scales. False alarms in the tables come
   from the fault logs' fault-free time and the held-out fault-free logs, never from the
   calibration logs.
7. Write the ``thesis`` section (sections 1-4) of docs/results.md (tables, the scales, checks
   against the thesis's claims, the command; the other sections stay as they are:
   ``scripts/reproduce_results.py`` regenerates every section) and the two evaluations as
   JSON next to the suite.
"""

from __future__ import annotations

import argparse
import json
import re
import shlex
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "scripts"))  # results_sections

from mowerwatch.evaluation.aggregate import COMBINED, CaseStats, Evaluation  # noqa: E402
from mowerwatch.evaluation.matching import MatchRules  # noqa: E402
from mowerwatch.evaluation.runs import (  # noqa: E402
    LogRun,
    RunSpec,
    default_executor,
    run_logs,
    score_runs,
    thesis_settings,
)
from mowerwatch.evaluation.tuning import (  # noqa: E402
    ExactChoice,
    TuningError,
    config_with_scales,
    tune_scales_exact,
)
from mowerwatch.truth import load_truth, sidecar_path  # noqa: E402

THESIS_ALPHA = 0.05
TARGET_FA_PER_H = 0.1
LOG_SUFFIXES = (".bag", ".mcap", ".db3")
CASE_ORDER = [
    f"{k}/{m}"
    for m in ("standing", "driving")
    for k in ("lift_front", "lift_back", "lift_whole", "lift_side", "collision", "wheel_slip")
]


def say(msg: str) -> None:
    """Progress line with wall-clock time."""
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def mowerwatch_cmd() -> list[str]:
    """How to call the CLI with this interpreter."""
    return [sys.executable, "-c", "from mowerwatch.cli import main; main()"]


def run_cli(args: Sequence[str]) -> None:
    """Run a mowerwatch subcommand; stop with its message when it fails."""
    cmd = [*mowerwatch_cmd(), *args]
    say("$ mowerwatch " + " ".join(shlex.quote(a) for a in args))
    proc = subprocess.run(cmd, cwd=REPO, check=False)  # its own progress goes to the terminal
    if proc.returncode != 0:
        raise SystemExit(f"mowerwatch {args[0]} failed (exit {proc.returncode})")


def find_logs(folder: Path) -> list[Path]:
    """The suite's logs: those ``suite.json`` lists when the folder has one (files left over
    from an earlier suite in the same folder are not part of it), else every log file (or
    ROS2 bag folder) directly inside ``folder`` that has a truth sidecar; none when there is
    no such folder."""
    if not folder.is_dir():
        return []
    doc_path = folder / "suite.json"
    if doc_path.exists():
        listed = [folder / entry["path"] for entry in json.loads(doc_path.read_text())["logs"]]
        return sorted(p for p in listed if p.exists() and sidecar_path(p).exists())
    logs = []
    for p in sorted(folder.iterdir()):
        is_log = p.suffix in LOG_SUFFIXES or (p.is_dir() and (p / "metadata.yaml").exists())
        if is_log and sidecar_path(p).exists():
            logs.append(p)
    return logs


@dataclass
class Suite:
    """A simulator suite split by role."""

    fault: list[Path]
    calibration: list[Path]
    held_out: list[Path]
    shared_fault_free: bool


def _scenario_seed(path: Path) -> tuple[str, int]:
    """``fault_free_mixed_s1.bag`` -> (``fault_free_mixed``, 1) (the simulator's file names)."""
    stem, _, seed = path.name.split(".")[0].rpartition("_s")
    return (stem, int(seed)) if seed.isdigit() else (path.stem, 0)


def split_suite(logs: list[Path]) -> Suite:
    """Fault logs vs fault-free logs. Of each fault-free scenario with several seeds, the
    highest seed is held out; every other fault-free log calibrates (and tunes thresholds).
    With nothing held out, ``held_out`` is empty and ``shared_fault_free`` True."""
    free = [p for p in logs if not load_truth(sidecar_path(p))]
    fault = [p for p in logs if p not in free]
    if not free:
        raise SystemExit("the suite has no fault-free log to calibrate on")
    by_scenario: dict[str, list[Path]] = {}
    for p in free:
        by_scenario.setdefault(_scenario_seed(p)[0], []).append(p)
    held = [
        max(ps, key=lambda p: _scenario_seed(p)[1]) for ps in by_scenario.values() if len(ps) > 1
    ]
    calibration = [p for p in free if p not in held]
    return Suite(fault, calibration, held, not held)


def add_held_out(suite: Suite, out: Path, *, force: bool) -> Suite:
    """Simulate one more log of the first calibration scenario, with an unused seed and the
    same duration, to measure false alarms on data that tuned nothing."""
    first = suite.calibration[0]
    scenario, seed = _scenario_seed(first)
    duration_s = _duration_s(first)
    path = out / f"{scenario}_s{seed + 100}{first.suffix}"
    if force or not sidecar_path(path).exists():
        run_cli(
            [
                "simulate",
                scenario,
                "--duration",
                f"{duration_s:g}",
                "--seed",
                str(seed + 100),
                "--out",
                str(path),
                "--force",
            ]
        )
    return Suite(suite.fault, suite.calibration, [path], False)


def _duration_s(path: Path) -> float:
    """Duration of a suite log from ``suite.json`` (else 600 s)."""
    doc_path = path.parent / "suite.json"
    if doc_path.exists():
        for entry in json.loads(doc_path.read_text()).get("logs", []):
            if entry.get("path") == path.name:
                return float(entry["duration_s"])
    return 600.0


def thesis_spec(config: Path, scales: Mapping[str, float] | None = None) -> RunSpec:
    """How every log is replayed: the calibration ``config`` at the thesis test (alpha = 5 %);
    with ``scales``, each detector runs with its ``threshold_scale`` setting (the detector's
    own debounce, hold, re-arm and latch logic sees the raised thresholds)."""
    from mowerwatch.config import load_config

    tables: dict[str, Any] = dict(load_config(config))
    if scales is not None:
        tables = config_with_scales(tables, scales)
    return RunSpec(config=tables, settings=thesis_settings(THESIS_ALPHA))


def replay_all(
    paths: list[Path],
    spec: RunSpec,
    executor: Executor,
    *,
    keep_series: bool = True,
) -> list[LogRun]:
    """Replay every log once (:func:`mowerwatch.evaluation.runs.run_logs`), printing
    progress."""
    t0 = time.monotonic()

    def done(i: int, n: int, _run: LogRun) -> None:
        if i == n or i % max(1, n // 20) == 0:
            say(f"  replayed {i}/{n} logs ({time.monotonic() - t0:.0f} s)")

    return run_logs(paths, replace(spec, keep_series=keep_series), executor=executor, on_done=done)


def tune_exact(
    calibration: list[Path], at_one: list[LogRun], spec: RunSpec, executor: Executor
) -> dict[str, ExactChoice]:
    """Per detector, the smallest threshold scale (to 3 %) whose *re-run* detector raises at
    most ``TARGET_FA_PER_H`` x fault-free hours false alarms on the calibration logs
    (:func:`mowerwatch.evaluation.tuning.tune_scales_exact`, started at the ratio-scaling
    estimate of ``at_one``, the calibration runs at scale 1 with their series kept; every
    round re-runs all detectors at once, each at its own ``threshold_scale``)."""

    def report(k: int, trial: Mapping[str, float], fas: Mapping[str, int]) -> None:
        say("  round {}: {}".format(k, ", ".join(f"{n} x{trial[n]:.3g} {fas[n]} FA" for n in fas)))

    try:
        out = tune_scales_exact(
            calibration,
            TARGET_FA_PER_H,
            spec=spec,
            at_one=at_one,
            executor=executor,
            on_round=report,
        )
    except TuningError as err:
        raise SystemExit(str(err)) from err
    say("  check at 1.5 x: " + ", ".join(f"{n} {c.check_false_alarms} FA" for n, c in out.items()))
    return out


# --------------------------------------------------------------------------- rendering


def _cell(cs: CaseStats | None) -> str:
    if cs is None or cs.n_events == 0:
        return "-"
    d = cs.to_dict()
    delay = (
        f" {d['delay_median_s']:.2f}/{d['delay_p90_s']:.2f} s"
        if d["delay_median_s"] is not None
        else ""
    )
    on = f", {cs.active_at_start} already on" if cs.active_at_start and cs.missed else ""
    return f"{cs.detected}/{cs.n_events} ({cs.label_correct}){delay}{on}"


def _rate_cell(cs: CaseStats) -> str:
    """``rate (count / hours h)``: false alarms per fault-free hour and what it rests on."""
    if cs.false_alarms_per_h is None:
        return "-"
    return f"{cs.false_alarms_per_h:.1f} ({cs.false_alarms} / {cs.fault_free_h:.2f} h)"


def _rate(ev: Evaluation, det: str, mode: str) -> str:
    s = ev.detectors[det]
    rows = [c for c in s.cases.values() if c.fa_scope == mode]
    return _rate_cell(rows[0]) if rows else "-"


def matrix_markdown(ev: Evaluation) -> str:
    """Cases down, detectors across: ``detected/events (label-correct) median/p90 delay``."""
    dets = list(ev.detectors)
    lines = [
        "| case | " + " | ".join(f"`{d}`" for d in dets) + " |",
        "|---|" + "---|" * len(dets),
    ]
    cases = [c for c in CASE_ORDER if any(c in ev.detectors[d].cases for d in dets)]
    cases += sorted({c for d in dets for c in ev.detectors[d].cases} - set(cases))
    for case in cases:
        lines.append(
            f"| {case} | " + " | ".join(_cell(ev.detectors[d].cases.get(case)) for d in dets) + " |"
        )
    for mode in ("standing", "driving"):
        lines.append(
            f"| **false alarms / fault-free {mode} h** | "
            + " | ".join(_rate(ev, d, mode) for d in dets)
            + " |"
        )
    lines.append(
        "| **false alarms / fault-free h (all)** | "
        + " | ".join(_rate_cell(ev.detectors[d].all) for d in dets)
        + " |"
    )
    lines.append(
        "| **alarm on, % of fault-free time** | "
        + " | ".join(_fmt_pct(ev.detectors[d].all.alarm_on_fraction) for d in dets)
        + " |"
    )
    return "\n".join(lines) + "\n"


def _fmt_pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def _fmt_rate(x: float | None) -> str:
    return "-" if x is None else f"{x:.1f}"


def scales_markdown(choices: dict[str, ExactChoice], held: Evaluation) -> str:
    """The tuned scales with their tuning, check and held-out false alarms."""
    lines = [
        "| detector | threshold scale (largest failing) | Gaussian threshold, sigma | "
        "false alarms in tuning | at 1.5 x scale | held-out false alarms / h | "
        "ratio-scaling estimate |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, c in choices.items():
        out = held.detectors.get(name)
        lines.append(
            f"| `{name}` | x{c.scale:.3g} (x{c.lower:.3g}) | {_z_note(name, c.scale)} | "
            f"{c.false_alarms} in {c.fault_free_h:.2f} h | {c.check_false_alarms} | "
            f"{_rate_cell(out.all) if out else '-'} | x{c.estimate:.3g} |"
        )
    return "\n".join(lines) + "\n"


def _z_note(name: str, scale: float) -> str:
    """The per-channel Gaussian threshold in sigmas at alpha = 5 % times ``scale``."""
    from scipy.stats import norm

    from mowerwatch.detectors.standstill import CHANNELS

    per_channel = THESIS_ALPHA / (len(CHANNELS) if name == "standstill" else 1)  # split alpha
    return f"{scale * float(norm.isf(per_channel / 2)):.2f}"


def _pick(ev: Evaluation, *needles: str) -> list[str]:
    return [d for d in ev.detectors if all(n in d for n in needles)]


def _rate_of(
    ev: Evaluation, det: str, kinds: Sequence[str], mode: str = "driving"
) -> tuple[int, int]:
    n = k = 0
    for kind in kinds:
        cs = ev.detectors[det].cases.get(f"{kind}/{mode}")
        if cs is not None:
            n += cs.n_events
            k += cs.detected
    return k, n


def _pct(k: int, n: int) -> str:
    return f"{k}/{n} ({100 * k / n:.0f} %)" if n else "-"


LIFTS = ("lift_front", "lift_back", "lift_whole", "lift_side")
LATCHED_ON_FRACTION = 0.2
"""A detector alarming more than this share of fault-free time is called out as latched."""
FAULTS = (*LIFTS, "collision", "wheel_slip")


def thesis_checks(alpha_ev: Evaluation, far_ev: Evaluation) -> list[str]:
    """Bullet points putting the thesis's claims next to these numbers. Each says what was
    measured; the verdict words (agrees / differs) follow fixed rules stated in the text."""
    out: list[str] = []
    dets = [d for d in far_ev.detectors if d != COMBINED]
    pitch = [d for d in dets if "pitch" in d]
    for det in pitch:
        fa = alpha_ev.detectors[det].all.false_alarms_per_h
        k, n = _rate_of(alpha_ev, det, LIFTS)
        if n:
            every = f"one every {3600 / fa:.0f} s" if fa else "none"
            out.append(
                f"`{det}`, alpha = 5 %: {_pct(k, n)} of driving lifts detected, "
                f"{_fmt_rate(fa)} false alarms per fault-free hour ({every}). Thesis: every "
                "lift, a false alarm about every 3 s."
            )
        fw = _rate_of(far_ev, det, ("lift_front", "lift_whole"))
        fb = _rate_of(far_ev, det, ("lift_back",))
        if fw[1] and fb[1]:
            rw, rb = fw[0] / fw[1], fb[0] / fb[1]
            verdict = (
                "agrees with the thesis (back lifts are lost first)"
                if rw > rb
                else "differs from the thesis: back lifts are not lost before front/whole lifts"
            )
            out.append(
                f"`{det}`, 0.1 false alarms/h: front+whole lifts {_pct(*fw)}, back lifts "
                f"{_pct(*fb)} while driving; {verdict}. Thesis: front and whole lifts stay "
                "detected as the threshold rises, back lifts (like driving downhill) do not."
            )
    fw_rates = {d: _rate_of(far_ev, d, ("lift_front", "lift_whole")) for d in dets}
    fw_rates = {d: r for d, r in fw_rates.items() if r[1]}
    if fw_rates and pitch:
        best = max(fw_rates, key=lambda d: fw_rates[d][0] / fw_rates[d][1])
        top = fw_rates[best][0] / fw_rates[best][1]
        pitch_top = max(
            (fw_rates[d][0] / fw_rates[d][1] for d in pitch if d in fw_rates), default=0.0
        )
        ranking = ", ".join(f"`{d}` {_pct(*r)}" for d, r in fw_rates.items())
        verdict = "agrees" if pitch_top >= top else f"differs (`{best}` is stronger)"
        out.append(
            f"Front and whole lifts while driving at 0.1 false alarms/h: {ranking}. Thesis: "
            f"pitch-current is the strongest single method there; this {verdict}."
        )
    for det in [d for d in dets if "freq" in d]:
        k, n = _rate_of(far_ev, det, LIFTS)
        if n:
            med = far_ev.detectors[det].all.to_dict()["delay_median_s"]
            delay = f", median delay {med:.2f} s" if med is not None else ""
            out.append(
                f"`{det}`, 0.1 false alarms/h: {_pct(k, n)} of driving lifts{delay}. Thesis: "
                "lifts damp the current's fluctuation, but 18 Hz is too slow to rely on."
            )
    for det in [d for d in dets if "odometry" in d]:
        k, n = _rate_of(far_ev, det, FAULTS)
        if n:
            out.append(
                f"`{det}`, 0.1 false alarms/h: {_pct(k, n)} of driving faults. Thesis: plain "
                "odometry failed on drift (sec. 5.1.1); a Kalman filter with the wheel speeds "
                "as a velocity measurement was proposed (sec. 6.2)."
            )
    for det in [d for d in dets if "standstill" in d]:
        k, n = _rate_of(far_ev, det, FAULTS, mode="standing")
        if n:
            out.append(
                f"`{det}`, 0.1 false alarms/h: {_pct(k, n)} of standing faults. Thesis: while "
                "standing every signal is constant, so any change beyond noise is a force."
            )
    for det in dets:
        on = far_ev.detectors[det].all.alarm_on_fraction
        if on is not None and on > LATCHED_ON_FRACTION:
            out.append(
                f"`{det}` alarms {100 * on:.0f} % of the fault-free time even at the tuned "
                "threshold: its alarm latches (e.g. after an event, or through drift), so its "
                "few false-alarm onsets understate the cost, and events that begin while it "
                "is on are not detected by it."
            )
    if COMBINED in alpha_ev.detectors and COMBINED in far_ev.detectors:
        a, f = alpha_ev.detectors[COMBINED].all, far_ev.detectors[COMBINED].all
        out.append(
            f"`combined`: alpha = 5 %: {_pct(a.detected, a.n_events)} of all "
            f"events, {a.active_at_start} of them with the alarm already on when the event "
            f"began, {_fmt_rate(a.false_alarms_per_h)} false alarms/h; tuned: "
            f"{_pct(f.detected, f.n_events)}, {_fmt_rate(f.false_alarms_per_h)} false "
            f"alarms/h, alarming {_fmt_pct(f.alarm_on_fraction)} % of the fault-free time. "
            "Thesis: a complete system needs pitch-current combined with an improved odometry "
            "method."
        )
    if not out:
        out.append("No pitch-current, frequency, odometry or standstill detector was scored.")
    return out


@dataclass
class Peaks:
    """Largest statistic / threshold ratio (at alpha = 5 %) per detector: in each event's
    window, pooled per case, and in the calibration logs' fault-free time (which sets the
    tuned scale). Ratios are kept only while the detector alarmed, so an event it never
    alarmed on counts as 0 ("< 1")."""

    event: dict[tuple[str, str], list[float]]
    fault_free: dict[str, tuple[float, str, float]]
    """detector -> (ratio, log, seconds from the log's start)."""


def find_peaks(runs: dict[Path, LogRun], suite: Suite, rules: MatchRules = MatchRules()) -> Peaks:
    """Per-event and fault-free peaks of the kept ratio series (see :class:`Peaks`)."""
    event: dict[tuple[str, str], list[float]] = {}
    for p in suite.fault:
        r = runs[p]
        for det, ser in r.series.items():
            ratio = np.where(np.isfinite(ser.ratio), ser.ratio, np.inf)
            for e in r.truth:
                m = (ser.t_ns >= e.start_ns - rules.tolerance_before_ns) & (
                    ser.t_ns <= e.end_ns + rules.grace_ns
                )
                peak = float(ratio[m].max()) if m.any() else 0.0
                event.setdefault((det, f"{e.kind}/{e.mode}"), []).append(peak)
    fault_free: dict[str, tuple[float, str, float]] = {}
    for p in suite.calibration:
        r = runs[p]
        for det, ser in r.series.items():
            finite = np.isfinite(ser.ratio)
            if not finite.any():
                continue
            i = int(np.argmax(np.where(finite, ser.ratio, -np.inf)))
            if det not in fault_free or ser.ratio[i] > fault_free[det][0]:
                fault_free[det] = (float(ser.ratio[i]), r.log, (ser.t_ns[i] - r.t_start_ns) / 1e9)
    return Peaks(event, fault_free)


def _peak_text(v: float) -> str:
    return "< 1" if v < 1.0 else ("inf" if not np.isfinite(v) else f"{v:.2f}")


def peaks_markdown(peaks: Peaks, choices: dict[str, ExactChoice]) -> str:
    """Cases down, detectors across: median (min-max) of the per-event peak ratio."""
    dets = list(choices)
    lines = [
        "| case | " + " | ".join(f"`{d}`" for d in dets) + " |",
        "|---|" + "---|" * len(dets),
    ]
    for case in CASE_ORDER:
        cells = []
        for d in dets:
            v = peaks.event.get((d, case))
            if not v:
                cells.append("-")
                continue
            a = np.asarray(v)
            cells.append(
                f"{_peak_text(float(np.median(a)))} ({_peak_text(float(a.min()))}-"
                f"{_peak_text(float(a.max()))})"
            )
        lines.append(f"| {case} | " + " | ".join(cells) + " |")
    lines.append(
        "| **fault-free peak (calibration logs)** | "
        + " | ".join(
            "{:.2f} (`{}` at {:.1f} s)".format(*peaks.fault_free[d])
            if d in peaks.fault_free
            else "-"
            for d in dets
        )
        + " |"
    )
    lines.append(
        "| **tuned scale** | " + " | ".join(f"x{choices[d].scale:.3g}" for d in dets) + " |"
    )
    return "\n".join(lines) + "\n"


NOTES = REPO / "docs" / "results_notes.md"
"""Hand-written note included in docs/results.md (survives regeneration)."""
PLACEHOLDER = re.compile(r"\{\{([^{}]+)\}\}")


def resolve_placeholders(
    text: str,
    evs: dict[str, Evaluation],
    choices: dict[str, ExactChoice],
    peaks: Peaks,
    calibration: dict[str, Any],
) -> str:
    """Fill ``{{setting:detector:case:field}}`` (setting ``alpha`` or ``tuned``; case a case
    name, several joined by ``+``, or ``all``; field ``det``, ``label``, ``delay``, ``p90``,
    ``rate``, ``on``), ``{{scale:detector}}``, ``{{sigma:detector}}`` (tuned threshold in
    sigmas), ``{{peak:detector:case}}`` (median per-event peak ratio), ``{{ffpeak:detector}}``
    and ``{{cal:detector:key}}`` (a calibrated value from mower.toml) from this run, so that
    the numbers in the hand-written note are always those of the tables. An unknown
    placeholder stops the script.
    """

    def one(m: re.Match[str]) -> str:
        parts = [x.strip() for x in m.group(1).split(":")]
        if parts[0] == "scale" and len(parts) == 2 and parts[1] in choices:
            return f"x{choices[parts[1]].scale:.3g}"
        if parts[0] == "sigma" and len(parts) == 2 and parts[1] in choices:
            return _z_note(parts[1], choices[parts[1]].scale)
        if parts[0] == "ffpeak" and len(parts) == 2 and parts[1] in peaks.fault_free:
            v, log, at_s = peaks.fault_free[parts[1]]
            return f"{v:.2f} (`{log}` at {at_s:.0f} s)"
        if parts[0] == "peak" and len(parts) == 3 and (parts[1], parts[2]) in peaks.event:
            return _peak_text(float(np.median(peaks.event[(parts[1], parts[2])])))
        if parts[0] == "cal" and len(parts) == 3 and parts[2] in calibration.get(parts[1], {}):
            return f"{calibration[parts[1]][parts[2]]:.4g}"
        if len(parts) != 4 or parts[0] not in evs or parts[1] not in evs[parts[0]].detectors:
            raise SystemExit(f"{NOTES.name}: bad placeholder {m.group(0)}")
        summary = evs[parts[0]].detectors[parts[1]]
        rows = (
            [summary.all]
            if parts[2] == "all"
            else [summary.cases.get(c) for c in parts[2].split("+")]
        )
        if any(r is None for r in rows):
            raise SystemExit(f"{NOTES.name}: no case {parts[2]} in {m.group(0)}")
        cs = [r for r in rows if r is not None]
        field_ = parts[3]
        if field_ == "det":
            return f"{sum(c.detected for c in cs)}/{sum(c.n_events for c in cs)}"
        if field_ == "label":
            return f"{sum(c.label_correct for c in cs)}/{sum(c.n_events for c in cs)}"
        if len(cs) != 1:
            raise SystemExit(f"{NOTES.name}: {field_} needs a single case: {m.group(0)}")
        d = cs[0].to_dict()
        if field_ in ("delay", "p90"):
            v = d["delay_median_s" if field_ == "delay" else "delay_p90_s"]
            return "-" if v is None else f"{v:.2f} s"
        if field_ == "rate":
            return _rate_cell(cs[0]).replace(" (", "/h (", 1)
        if field_ == "on":
            return f"{_fmt_pct(cs[0].alarm_on_fraction)} %"
        raise SystemExit(f"{NOTES.name}: unknown field in {m.group(0)}")

    return PLACEHOLDER.sub(one, text)


def suite_markdown(out_dir: Path, suite: Suite) -> str:
    """One row per scenario: seeds, duration per log, events and role (from suite.json)."""
    doc_path = out_dir / "suite.json"
    if not doc_path.exists():
        return ""
    role = {p.name: "fault" for p in suite.fault}
    role |= {p.name: "calibration + tuning" for p in suite.calibration}
    role |= {p.name: "held out (false alarms only)" for p in suite.held_out}
    rows: dict[tuple[str, str], dict[str, Any]] = {}
    for e in json.loads(doc_path.read_text()).get("logs", []):
        key = (e["scenario"], role.get(e["path"], "not used"))
        r = rows.setdefault(key, {"seeds": [], "dur": set(), "events": 0})
        r["seeds"].append(e["seed"])
        r["dur"].add(float(e["duration_s"]))
        r["events"] += len(e.get("events", []))
    lines = ["| scenario | seeds | duration per log | events | role |", "|---|---|---|---|---|"]
    for (scen, rl), r in rows.items():
        dur = ", ".join(f"{d:g} s" for d in sorted(r["dur"]))
        seeds = ", ".join(map(str, sorted(r["seeds"])))
        lines.append(f"| `{scen}` | {seeds} | {dur} | {r['events']} | {rl} |")
    return "\n".join(lines) + "\n"


def _git_state() -> str:
    """``commit abc1234`` (plus ``, with uncommitted changes``), or "" outside git."""
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=REPO,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            [
                "git",
                "status",
                "--porcelain",
                "--untracked-files=no",
                "--",
                ".",
                ":(exclude)docs/results.md",
            ],
            cwd=REPO,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        return ""
    return f"commit `{head}`" + (" with uncommitted changes" if dirty.strip() else "")


def thesis_markdown(
    *,
    command: str,
    suite_name: str,
    suite: Suite,
    runs: dict[Path, LogRun],
    alpha_ev: Evaluation,
    far_ev: Evaluation,
    held_ev: Evaluation,
    choices: dict[str, ExactChoice],
    timings: dict[str, float],
    out_dir: Path,
) -> str:
    """The ``thesis`` section of docs/results.md (sections 1-4)."""
    peaks = find_peaks(runs, suite)
    fault_h = sum((runs[p].t_end_ns - runs[p].t_start_ns) for p in suite.fault) / 3.6e12
    cal_h = sum((runs[p].t_end_ns - runs[p].t_start_ns) for p in suite.calibration) / 3.6e12
    held_h = sum((runs[p].t_end_ns - runs[p].t_start_ns) for p in suite.held_out) / 3.6e12
    n_events = sum(len(runs[p].truth) for p in suite.fault)
    rules = MatchRules().to_dict()
    allowed = int(TARGET_FA_PER_H * cal_h)
    tuned_note = (
        f"With {cal_h:.2f} h of calibration data, {TARGET_FA_PER_H} false alarms/h allows "
        f"{allowed} false alarm(s) there"
        + (
            ": each scale is the smallest that silences the calibration logs. Zero false "
            f"alarms in {cal_h:.2f} h only bounds the true rate below {3 / cal_h:.1f} per hour "
            "(95 % confidence): the target is met on the tuning data, not shown. Showing "
            f"{TARGET_FA_PER_H} per hour needs about {3 / TARGET_FA_PER_H:.0f} fault-free "
            "hours without a false alarm; the held-out and fault-log hours below are far fewer, "
            "so one false alarm there moves a rate by several per hour."
            if TARGET_FA_PER_H * cal_h < 1
            else "."
        )
    )
    shared = (
        "\n> The suite has a single fault-free log: it was used for calibration, threshold "
        "tuning *and* is not held out, so the held-out rate below is not available.\n"
        if suite.shared_fault_free
        else ""
    )
    from mowerwatch.detectors import REGISTRY

    left_out = [n for n in alpha_ev.detectors if n in REGISTRY and not REGISTRY[n].in_combined]
    combined_text = (
        "`combined` = the engine's combined decision: alarming while any detector alarms"
        + (
            f", except {', '.join(f'`{n}`' for n in left_out)} (`in_combined = False`: kept "
            "for comparison only)"
            if left_out
            else ""
        )
        + "; its label is that of the first alarming detector with a specific label."
    )
    notes = ""
    if NOTES.exists():
        from mowerwatch.config import load_config

        notes = (
            resolve_placeholders(
                re.sub(r"<!--.*?-->", "", NOTES.read_text(), flags=re.S),  # editor's comments
                {"alpha": alpha_ev, "tuned": far_ev},
                choices,
                peaks,
                dict(load_config(out_dir / "mower.toml")),
            ).strip()
            + "\n"
        )
    git = _git_state()
    text = f"""## The thesis's detectors on the thesis suite (sections 1-4)

Generated by `scripts/reproduce_results.py --sections thesis` (the same as
`scripts/reproduce_thesis.py`) on {time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
{f"from {git}" if git else ""}. Section 4 comes from `docs/results_notes.md`. Regenerate from
the repository root (this run took
{sum(timings.values()) / 60:.1f} min on 2 cores and wrote ~{_du_mb(out_dir):.0f} MB of logs to
`{out_dir}`):

```sh
{command}
```

Suite `{suite_name}` (`mowerwatch simulate --suite {suite_name}`; lz4-compressed ROS1 bags with
ground truth): {len(suite.fault)} fault logs ({fault_h:.2f} h, {n_events} events),
{len(suite.calibration)} fault-free calibration logs ({cal_h:.2f} h),
{len(suite.held_out)} held-out fault-free logs ({held_h:.2f} h).{shared}

{suite_markdown(out_dir, suite)}
Calibration: `mowerwatch calibrate` on the calibration logs only (`{out_dir}/mower.toml`).
Matching rule (docs/evaluation.md): event window [start - {rules["tolerance_before_s"]} s,
end + {rules["grace_s"]} s], alarms closer than {rules["merge_gap_s"]} s merge; false alarms are
counted in fault-free time: the fault logs outside event windows plus the held-out fault-free
logs (never the calibration logs).

How to read a cell: **detected/events (label-correct) median/p90 delay**, delays in seconds
from the labelled event start. "N already on" counts events whose window opened while the
detector was already alarming (such an alarm does not detect the event; rule 4 of
docs/evaluation.md). {combined_text} False-alarm rows: **false alarms per fault-free hour
(false alarms / fault-free hours)** in that mode; a case row's cost is that of its mode. A
latched or chattering alarm counts once, so the last row gives the share of fault-free time
the detector spent alarming.

## 1. Thesis setting: alpha = 5 %

Every detector runs its residuals through the thesis's Gaussian test, `|z| > 1.96` per
sample (`standstill` splits alpha over its 11 channels: `|z| > 2.84` each).

{matrix_markdown(alpha_ev)}
## 2. Thresholds for one false alarm per 10 hours

How the thresholds were chosen: per detector one **threshold scale** s (the detector setting
`threshold_scale`, docs/detectors.md): every Gaussian test inside the detector alarms at
`|z| > s x` its alpha = 5 % threshold, and the detector runs as it is otherwise (its debounce,
hold, re-arm and latch logic unchanged). s is the smallest scale (to 3 %) at which the
detector, **re-run** on the calibration logs, raises at most {TARGET_FA_PER_H} false alarms per
fault-free hour. The search (`mowerwatch.evaluation.tuning.tune_scales_exact`, the same one
`mowerwatch evaluate --far-per-hour` runs) starts from the estimate that rescales the recorded
statistic (exact for a bare Gaussian test, not for a detector that holds or debounces, see
docs/evaluation.md), brackets the target in steps of x1.25 and bisects; one more re-run at
1.5 x s checks that a higher threshold stays quiet. {tuned_note}

{scales_markdown(choices, held_ev)}
{matrix_markdown(far_ev)}
### What sets each threshold: event peaks against the fault-free peak

Per case, the median (min-max) over events of the largest statistic / threshold ratio inside
the event window at alpha = 5 % ("< 1": the detector did not alarm in that window), against
the largest ratio in the calibration logs' fault-free time, which is what the tuned scale has
to clear. An event whose peak lies below the tuned scale is missed at 0.1 false alarms/h
(up to the detector's own hold and debounce logic).

{peaks_markdown(peaks, choices)}
## 3. Against the thesis: automatic checks

Fixed rules on the numbers above (the words "agrees"/"differs" come from the rule stated in
each line, not from judgement; the note in section 4 does the judging).

{chr(10).join("- " + c for c in thesis_checks(alpha_ev, far_ev))}

## 4. Where this agrees with the thesis, where not, and why

{notes or "(no docs/results_notes.md)"}
### Reading these numbers

- The logs are simulated (`mowerwatch.sim`), calibrated to the thesis's mower (eq. 5.1 current
  relation, 18 Hz wheels, 180 Hz IMU), not recorded: agreement means the simulator and the
  detectors reproduce the thesis's mechanism, not its exact rates.
- alpha = 5 % is a *per-sample* probability: at 18-180 Hz it means a false alarm every second or
  so under i.i.d. noise (DOMAIN.md); merging alarms closer than 0.5 s counts a burst once, so
  the rates above are lower than the per-sample arithmetic.
- The tuned scales come from the calibration logs only; the false-alarm rates in section 2 are
  measured on other data (fault logs outside event windows, held-out fault-free logs), so they
  can exceed 0.1 per hour.
- A detected event may carry the wrong label (`detected/events (label-correct)`); a detector
  that only says `external_force` is never label-correct.

### Run

Wall time: {", ".join(f"{k} {v:.0f} s" for k, v in timings.items())}.
Full per-case tables (delays p90/max, sides, every event and false alarm) are in the JSON files
written next to the suite (`{out_dir}/eval_alpha05.json`, `eval_far0.1.json`, schema in
docs/evaluation.md).
"""
    return text


def _du_mb(folder: Path) -> float:
    """Size of the files in ``folder``, MB."""
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file()) / 1e6


def add_arguments(ap: argparse.ArgumentParser) -> None:
    """The thesis section's options (also those of ``scripts/reproduce_results.py``)."""
    ap.add_argument("--quick", action="store_true", help="Small thesis suite (minutes).")
    ap.add_argument("--suite", default=None, help="Simulator suite (default: thesis / quick).")
    ap.add_argument(
        "--out", type=Path, default=None, help="Thesis suite folder (default: /tmp/...)."
    )
    ap.add_argument(
        "--reuse",
        action="store_true",
        help="Reuse logs already in the suite folders (default: simulate afresh, overwriting "
        "them).",
    )
    ap.add_argument("--jobs", type=int, default=2, help="Parallel replays.")
    ap.add_argument("--seed", type=int, default=None, help="Suite seed (passed to simulate).")


def command_flags(args: argparse.Namespace) -> str:
    """The options of :func:`add_arguments` that differ from their defaults, as typed."""
    flags = " --quick" if args.quick else ""
    if args.suite:
        flags += f" --suite {args.suite}"
    if args.seed is not None:
        flags += f" --seed {args.seed}"
    if args.out is not None:
        flags += f" --out {args.out}"
    if args.jobs != 2:
        flags += f" --jobs {args.jobs}"
    return flags


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: regenerate the ``thesis`` section of docs/results.md (the other sections
    stay; ``scripts/reproduce_results.py`` regenerates them all)."""
    from results_sections import write_sections

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(ap)
    ap.add_argument("--results", type=Path, default=REPO / "docs" / "results.md")
    args = ap.parse_args(argv)
    command = ".venv/bin/python scripts/reproduce_thesis.py" + command_flags(args)
    write_sections(args.results, {"thesis": run_thesis(args, command)})
    say(f"wrote {args.results}")
    return 0


def run_thesis(args: argparse.Namespace, command: str) -> str:
    """Simulate, calibrate, replay, tune and score the thesis suite (steps 1-6 of the module
    doc); write the two evaluations as JSON next to the suite and return the ``thesis``
    section's markdown. ``command`` is the command line shown in the section."""
    suite_name = args.suite or ("quick" if args.quick else "thesis")
    out: Path = args.out or Path("/tmp") / f"mowerwatch-suite-{suite_name}"
    timings: dict[str, float] = {}

    t = time.monotonic()
    out.mkdir(parents=True, exist_ok=True)
    if not (args.reuse and find_logs(out)):
        sim_args = ["simulate", "--suite", suite_name, "--out", str(out), "--force"]
        if args.seed is not None:
            sim_args += ["--seed", str(args.seed)]
        run_cli(sim_args)
    logs = find_logs(out)
    if not logs:
        raise SystemExit(f"no logs with truth sidecars in {out}")
    suite = split_suite(logs)
    if not suite.held_out:
        suite = add_held_out(suite, out, force=not args.reuse)
    timings["simulate"] = time.monotonic() - t
    say(
        f"suite {suite_name}: {len(suite.fault)} fault logs, {len(suite.calibration)} calibration, "
        f"{len(suite.held_out)} held-out fault-free logs in {out}"
    )

    t = time.monotonic()
    config = out / "mower.toml"
    run_cli(["calibrate", *map(str, suite.calibration), "--out", str(config)])
    timings["calibrate"] = time.monotonic() - t

    with default_executor(max(1, args.jobs)) as pool:
        t = time.monotonic()
        spec = thesis_spec(config)
        every = list(dict.fromkeys([*suite.fault, *suite.held_out, *suite.calibration]))
        runs = dict(zip(every, replay_all(every, spec, pool), strict=True))
        timings["replay alpha 5 %"] = time.monotonic() - t

        t = time.monotonic()
        scored = [runs[p] for p in [*suite.fault, *suite.held_out]]
        if suite.shared_fault_free:
            scored += [runs[p] for p in suite.calibration]
        settings: dict[str, Any] = {"alpha": THESIS_ALPHA, "suite": suite_name}
        alpha_ev = score_runs(scored, settings=settings)
        timings["score"] = time.monotonic() - t

        t = time.monotonic()
        say(
            "tuning threshold scales on the calibration logs (ratio-scaling estimate, then re-runs)"
        )
        choices = tune_exact(suite.calibration, [runs[p] for p in suite.calibration], spec, pool)
        for name, c in choices.items():
            say(
                f"  {name}: x{c.scale:.3g} ({c.false_alarms} false alarms in "
                f"{c.fault_free_h:.2f} h; estimate x{c.estimate:.3g})"
            )
        scales = {n: c.scale for n, c in choices.items()}
        timings["tune"] = time.monotonic() - t

        t = time.monotonic()
        scored_paths = [*suite.fault, *suite.held_out]
        if suite.shared_fault_free:
            scored_paths += suite.calibration
        tuned_runs = replay_all(scored_paths, thesis_spec(config, scales), pool, keep_series=False)
        tuned = dict(zip(scored_paths, tuned_runs, strict=True))
    far_settings = {
        **settings,
        "far_per_hour": TARGET_FA_PER_H,
        "threshold_scales": {n: round(s, 6) for n, s in scales.items()},
        "threshold_scaling": "re-run: detector setting threshold_scale (Gaussian thresholds "
        "x scale inside each detector)",
    }
    far_ev = score_runs([tuned[p] for p in scored_paths], settings=far_settings)
    held_ev = score_runs([tuned[p] for p in suite.held_out])
    timings["replay tuned"] = time.monotonic() - t

    (out / "eval_alpha05.json").write_text(json.dumps(alpha_ev.to_dict(), indent=1) + "\n")
    (out / "eval_far0.1.json").write_text(json.dumps(far_ev.to_dict(), indent=1) + "\n")
    text = thesis_markdown(
        command=command,
        suite_name=suite_name,
        suite=suite,
        runs=runs,
        alpha_ev=alpha_ev,
        far_ev=far_ev,
        held_ev=held_ev,
        choices=choices,
        timings=timings,
        out_dir=out,
    )
    say(f"thesis section done; evaluations in {out}/eval_*.json")
    if COMBINED in alpha_ev.detectors:
        a = alpha_ev.detectors[COMBINED].all
        say(
            f"combined at alpha 5 %: {a.detected}/{a.n_events} events, "
            f"{_fmt_rate(a.false_alarms_per_h)} false alarms/h"
        )
    return text


if __name__ == "__main__":
    raise SystemExit(main())
