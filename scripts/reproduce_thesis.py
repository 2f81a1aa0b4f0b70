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
   detector's statistic/threshold ratio (``mowerwatch.cli.evaluate.run_log``).
5. Score at alpha = 5 % (the thesis setting).
6. Tune one threshold scale per detector on the calibration logs for at most 0.1 false
   alarms per fault-free hour (one per 10 h; ``mowerwatch.scoring.tune_threshold_scale``, rule
   in docs/evaluation.md) and score again at those scales. False alarms in the tables come
   from the fault logs' fault-free time and the held-out fault-free logs, never from the
   calibration logs.
7. Write docs/results.md (tables, the scales, checks against the thesis's claims, the command)
   and the two evaluations as JSON next to the suite.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from mowerwatch.cli.evaluate import (  # noqa: E402
    LogRun,
    run_log,
    score_runs,
    thesis_settings,
    tune_scales,
)
from mowerwatch.scoring import (  # noqa: E402
    COMBINED,
    CaseStats,
    Evaluation,
    MatchRules,
    ScaleChoice,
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
    """Log files (and ROS2 bag folders) directly inside ``folder`` that have a truth sidecar."""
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
    held = [max(ps, key=lambda p: _scenario_seed(p)[1]) for ps in by_scenario.values()
            if len(ps) > 1]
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
        run_cli(["simulate", scenario, "--duration", f"{duration_s:g}", "--seed",
                 str(seed + 100), "--out", str(path), "--force"])
    return Suite(suite.fault, suite.calibration, [path], False)


def _duration_s(path: Path) -> float:
    """Duration of a suite log from ``suite.json`` (else 600 s)."""
    doc_path = path.parent / "suite.json"
    if doc_path.exists():
        for entry in json.loads(doc_path.read_text()).get("logs", []):
            if entry.get("path") == path.name:
                return float(entry["duration_s"])
    return 600.0


def _run_one(args: tuple[Path, Path, float]) -> LogRun:
    path, config, alpha = args
    from mowerwatch.config import load_config

    return run_log(
        path, config=dict(load_config(config)), settings=thesis_settings(alpha), keep_series=True
    )


def replay_all(paths: list[Path], config: Path, jobs: int) -> list[LogRun]:
    """Replay every log once (in parallel processes), printing progress."""
    runs: list[LogRun] = []
    work = [(p, config, THESIS_ALPHA) for p in paths]
    t0 = time.monotonic()
    with ProcessPoolExecutor(max_workers=max(1, jobs)) as pool:
        for i, run in enumerate(pool.map(_run_one, work), 1):
            runs.append(run)
            if i == len(work) or i % max(1, len(work) // 20) == 0:
                say(f"  replayed {i}/{len(work)} logs ({time.monotonic() - t0:.0f} s)")
    return runs


# --------------------------------------------------------------------------- rendering


def _cell(cs: CaseStats | None) -> str:
    if cs is None or cs.n_events == 0:
        return "-"
    d = cs.to_dict()
    delay = f" {d['delay_median_s']:.2f} s" if d["delay_median_s"] is not None else ""
    on = f", {cs.active_at_start} already on" if cs.active_at_start and cs.missed else ""
    return f"{cs.detected}/{cs.n_events} ({cs.label_correct}){delay}{on}"


def _rate(ev: Evaluation, det: str, mode: str) -> str:
    s = ev.detectors[det]
    rows = [c for c in s.cases.values() if c.fa_scope == mode]
    if rows:
        return "-" if rows[0].false_alarms_per_h is None else f"{rows[0].false_alarms_per_h:.1f}"
    return "-"


def matrix_markdown(ev: Evaluation) -> str:
    """Cases down, detectors across: ``detected/events (label-correct) median delay``."""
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
        + " | ".join(_fmt_rate(ev.detectors[d].all.false_alarms_per_h) for d in dets)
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


def scales_markdown(choices: dict[str, ScaleChoice], held: Evaluation) -> str:
    """The tuned scales with their tuning and held-out rates."""
    lines = [
        "| detector | threshold scale | false alarms (tuning) | tuning fault-free h | "
        "held-out false alarms / h |",
        "|---|---|---|---|---|",
    ]
    for name, c in choices.items():
        out = held.detectors.get(name)
        lines.append(
            f"| `{name}` | x{c.scale:.3g} | {c.false_alarms} | {c.fault_free_h:.2f} | "
            f"{_fmt_rate(out.all.false_alarms_per_h) if out else '-'} |"
        )
    return "\n".join(lines) + "\n"


def _pick(ev: Evaluation, *needles: str) -> list[str]:
    return [d for d in ev.detectors if all(n in d for n in needles)]


def _rate_of(ev: Evaluation, det: str, kinds: Sequence[str], mode: str = "driving") -> tuple[
    int, int
]:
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
        pitch_top = max((fw_rates[d][0] / fw_rates[d][1] for d in pitch if d in fw_rates),
                        default=0.0)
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
            f"`combined` (any detector): alpha = 5 %: {_pct(a.detected, a.n_events)} of all "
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


def write_results(
    path: Path,
    *,
    command: str,
    suite_name: str,
    suite: Suite,
    runs: dict[Path, LogRun],
    alpha_ev: Evaluation,
    far_ev: Evaluation,
    held_ev: Evaluation,
    choices: dict[str, ScaleChoice],
    timings: dict[str, float],
    out_dir: Path,
) -> None:
    """docs/results.md."""
    fault_h = sum((runs[p].t_end_ns - runs[p].t_start_ns) for p in suite.fault) / 3.6e12
    cal_h = sum((runs[p].t_end_ns - runs[p].t_start_ns) for p in suite.calibration) / 3.6e12
    held_h = sum((runs[p].t_end_ns - runs[p].t_start_ns) for p in suite.held_out) / 3.6e12
    n_events = sum(len(runs[p].truth) for p in suite.fault)
    rules = MatchRules().to_dict()
    tuned_note = (
        f"With {cal_h:.2f} h of calibration data, 0.1 false alarms/h allows "
        f"{int(TARGET_FA_PER_H * cal_h)} false alarm(s) there"
        + (
            ": the scales are the smallest that silence the calibration logs. Zero false "
            f"alarms in {cal_h:.2f} h only bounds the true rate below {3 / cal_h:.1f} per hour "
            "(95 % confidence), so the target is met on the tuning data, not proven."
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
    text = f"""# Results: the thesis's detectors on the simulator suite

Generated by `scripts/reproduce_thesis.py`; do not edit by hand. Regenerate with:

```sh
{command}
```

Suite `{suite_name}`: {len(suite.fault)} fault logs ({fault_h:.2f} h, {n_events} events),
{len(suite.calibration)} fault-free calibration logs ({cal_h:.2f} h),
{len(suite.held_out)} held-out fault-free logs ({held_h:.2f} h).{shared}
Matching rule (docs/evaluation.md): event window [start - {rules['tolerance_before_s']} s,
end + {rules['grace_s']} s], alarms closer than {rules['merge_gap_s']} s merge, false alarms per
hour of fault-free time (fault logs outside event windows plus the held-out fault-free logs).

Each cell: **detected/events (label-correct) median delay**; "N already on" counts events
whose window opened while the detector was already alarming (such an alarm does not detect
the event; rule 4 of docs/evaluation.md). `combined` = any detector. False-alarm rows: per
hour of fault-free time in that mode; a latched or chattering alarm counts once, so the last
row gives the share of fault-free time the detector spent alarming.

## 1. Thesis setting: alpha = 5 %

{matrix_markdown(alpha_ev)}
## 2. Thresholds for one false alarm per 10 hours

Per detector, one threshold scale (statistic > scale x threshold) tuned on the calibration
logs for at most {TARGET_FA_PER_H} false alarms per fault-free hour. {tuned_note}

{scales_markdown(choices, held_ev)}
{matrix_markdown(far_ev)}
## 3. Against the thesis

{chr(10).join("- " + c for c in thesis_checks(alpha_ev, far_ev))}

## Reading these numbers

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

## Run

Wall time: {", ".join(f"{k} {v:.0f} s" for k, v in timings.items())}.
Full per-case tables (delays p90/max, sides, every event) are in the JSON files written next
to the suite (`{out_dir}/eval_alpha05.json`, `eval_far0.1.json`).
"""
    path.write_text(text)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="Small suite (minutes).")
    ap.add_argument("--suite", default=None, help="Simulator suite (default: thesis / quick).")
    ap.add_argument("--out", type=Path, default=None, help="Suite folder (default: /tmp/...).")
    ap.add_argument("--results", type=Path, default=REPO / "docs" / "results.md")
    ap.add_argument(
        "--reuse", action="store_true",
        help="Reuse logs already in --out (default: simulate afresh, overwriting them).",
    )
    ap.add_argument("--jobs", type=int, default=2, help="Parallel replays.")
    ap.add_argument("--seed", type=int, default=None, help="Suite seed (passed to simulate).")
    args = ap.parse_args(argv)

    suite_name = args.suite or ("quick" if args.quick else "thesis")
    out: Path = args.out or Path("/tmp") / f"mowerwatch-suite-{suite_name}"
    command = "python scripts/reproduce_thesis.py" + (" --quick" if args.quick else "")
    if args.suite:
        command += f" --suite {args.suite}"
    if args.seed is not None:
        command += f" --seed {args.seed}"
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

    t = time.monotonic()
    every = list(dict.fromkeys([*suite.fault, *suite.held_out, *suite.calibration]))
    runs = dict(zip(every, replay_all(every, config, args.jobs), strict=True))
    timings["replay"] = time.monotonic() - t

    t = time.monotonic()
    scored = [runs[p] for p in [*suite.fault, *suite.held_out]]
    if suite.shared_fault_free:
        scored += [runs[p] for p in suite.calibration]
    settings: dict[str, Any] = {"alpha": THESIS_ALPHA, "suite": suite_name}
    alpha_ev = score_runs(scored, settings=settings)
    say("tuning threshold scales on the calibration logs")
    choices = tune_scales([runs[p] for p in suite.calibration], TARGET_FA_PER_H)
    for name, c in choices.items():
        say(f"  {name}: x{c.scale:.3g} ({c.false_alarms} false alarms in {c.fault_free_h:.2f} h)")
    scales = {n: c.scale for n, c in choices.items()}
    far_settings = {
        **settings,
        "far_per_hour": TARGET_FA_PER_H,
        "threshold_scales": {n: round(s, 6) for n, s in scales.items()},
    }
    far_ev = score_runs(scored, scales=scales, settings=far_settings)
    held_ev = score_runs([runs[p] for p in suite.held_out], scales=scales)
    timings["score"] = time.monotonic() - t

    (out / "eval_alpha05.json").write_text(json.dumps(alpha_ev.to_dict(), indent=1) + "\n")
    (out / "eval_far0.1.json").write_text(json.dumps(far_ev.to_dict(), indent=1) + "\n")
    args.results.parent.mkdir(parents=True, exist_ok=True)
    write_results(
        args.results, command=command, suite_name=suite_name, suite=suite, runs=runs,
        alpha_ev=alpha_ev, far_ev=far_ev, held_ev=held_ev, choices=choices, timings=timings,
        out_dir=out,
    )
    say(f"wrote {args.results} and {out}/eval_*.json")
    if COMBINED in alpha_ev.detectors:
        a = alpha_ev.detectors[COMBINED].all
        say(f"combined at alpha 5 %: {a.detected}/{a.n_events} events, "
            f"{_fmt_rate(a.false_alarms_per_h)} false alarms/h")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
