"""Operating points: false alarms per quiet hour against detection, delay and labels.

Run (not in CI; about 5 minutes per point on 2 cores)::

    .venv/bin/python benchmarks/bench_operating_points.py [--set-key odometry_kf.tail_margin]
        [--values 1.25,1.5,1.75,2.0] [--suite-dir DIR] [--hours-per-terrain 6] [--workers 2]

For each value of one detector setting (default ``odometry_kf.tail_margin``, the margin by
which its thresholds clear the largest fault-free residual seen in calibration):

1. the held-out ``mowing`` suite (``mowerwatch simulate --suite mowing --out DIR``, made in
   ``--suite-dir`` when it is not there), calibrated with ``mowerwatch calibrate`` on its
   fault-free seeds 100+ and scored with ``mowerwatch evaluate`` on every other log, with the
   setting added to the calibrated table: ``combined`` detected, first label right, median
   and p95 delay, the weakest case;
2. the quiet hours of ``benchmarks/bench_quiet_hours.py`` (``--hours-per-terrain`` hours per
   terrain, seeds ``--seed-base``+; 1000+: the test hours) with the same setting:
   ``combined`` false alarms per hour.

It prints one row per value, so the trade-off between the false-alarm target and the
detection targets is read off one run.

``--calibration-min 10,30,60`` sweeps the calibration instead: for each length, every
detector is fitted (default settings) on that many minutes of ``fault_free_mowing`` per
terrain (seeds 100+, the suite's calibration seeds; 10 min is the suite's own calibration),
and that one table scores both the suite and the quiet hours. How long must a user calibrate?
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_quiet_hours as quiet

from mowerwatch.config import load_config, write_config
from mowerwatch.sim.suites import CALIBRATION_SEEDS_FROM, MOWING_TERRAINS
from mowerwatch.truth import load_truth, sidecar_path


def cli(*args: str) -> None:
    """Run one mowerwatch subcommand with this interpreter; stop on failure."""
    cmd = [sys.executable, "-c", "from mowerwatch.cli import main; main()", *args]
    proc = subprocess.run(cmd, check=False, stdout=subprocess.DEVNULL)
    if proc.returncode != 0:
        raise SystemExit(f"mowerwatch {args[0]} failed (exit {proc.returncode})")


def suite_logs(folder: Path) -> tuple[list[Path], list[Path]]:
    """(calibration logs, scored logs) of a mowing suite folder: fault-free seeds 100-199
    calibrate, every other log with a truth sidecar is scored."""
    logs = sorted(p for p in folder.glob("*.bag") if sidecar_path(p).exists())
    cal = []
    for p in logs:
        seed = int(p.stem.rsplit("_s", 1)[1])
        if not load_truth(sidecar_path(p)) and CALIBRATION_SEEDS_FROM <= seed < 200:
            cal.append(p)
    return cal, [p for p in logs if p not in cal]


def suite_figures(doc: dict[str, Any]) -> dict[str, Any]:
    """``combined``'s figures from an evaluation JSON (``mowerwatch evaluate --json``: its
    summary over all events and per case)."""
    combined = doc["detectors"]["combined"]
    a = combined["all"]
    cases = [c for c in combined["cases"].values() if c["n_events"]]
    weak = min(cases, key=lambda c: c["detected"] / c["n_events"])
    return {
        "events": a["n_events"],
        "detected": a["detected"],
        "first_label_right": a["first_label_correct"],
        "median_s": a["delay_median_s"],
        "p95_s": a["delay_p95_s"],
        "weakest": f"{weak['case']} {weak['detected']}/{weak['n_events']}",
        "suite_false_alarms": a["false_alarms"],
    }


def quiet_false_alarms(config: dict[str, Any], args: argparse.Namespace) -> dict[str, Any]:
    """Quiet hours (``bench_quiet_hours.run_one`` in a pool) under ``config``: hours and
    ``combined`` false alarms."""
    jobs = [
        (t, args.seed_base + 100 * i + k, 3600.0, config, "default")
        for i, t in enumerate(MOWING_TERRAINS)
        for k in range(args.hours_per_terrain)
    ]
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        res = list(pool.map(quiet.run_one, jobs))
    hours = sum(r["hours"] for r in res)
    fa = sum(r["false_alarms"][quiet.COMBINED] for r in res)
    return {"quiet_hours": hours, "quiet_false_alarms": fa, "per_hour": fa / hours}


def score(
    stem: Path,
    suite_config: dict[str, Any],
    quiet_config: dict[str, Any],
    scored: list[Path],
    args: argparse.Namespace,
) -> dict[str, Any]:
    """One point: ``mowerwatch evaluate`` of the suite's scored logs under ``suite_config``
    (written to ``stem``.toml) and the quiet hours under ``quiet_config``."""
    cfg, out = stem.with_suffix(".toml"), stem.with_suffix(".json")
    write_config(cfg, suite_config)
    cli("evaluate", *map(str, scored), "--config", str(cfg), "--json", str(out))
    return {**suite_figures(json.loads(out.read_text())), **quiet_false_alarms(quiet_config, args)}


def calibration_sweep(args: argparse.Namespace, minutes: list[float]) -> int:
    """``--calibration-min``: one row per calibration length (see the module docstring)."""
    t0 = time.perf_counter()
    if not (args.suite_dir / "suite.json").exists():
        cli("simulate", "--suite", "mowing", "--out", str(args.suite_dir))
    _, scored = suite_logs(args.suite_dir)
    rows = []
    with tempfile.TemporaryDirectory(prefix="points-") as tmp:
        for m in minutes:
            config = quiet.calibrate(list(MOWING_TERRAINS), m)
            row = {"minutes": m, **score(Path(tmp) / f"cal{m}", config, config, scored, args)}
            rows.append(row)
            print(f"  calibration {m:g} min per terrain: {row}", flush=True)
    firsts = [f"{m:g} min ({len(MOWING_TERRAINS) * m:g} min in all)" for m in minutes]
    title = f"Calibration length against the targets (combined; {time.perf_counter() - t0:.0f} s)"
    table(title, "calibration per terrain", firsts, rows, args.json)
    return 0


def table(title: str, head: str, firsts: list[str], rows: list[dict[str, Any]], out: Any) -> None:
    """Print the rows as a markdown table under ``title`` (first column ``head``: ``firsts``)
    and write them as JSON to ``out`` when given."""
    print(f"\n{title}:\n")
    print(
        f"| {head} | detected | first label right | median / p95 s | weakest case | "
        "quiet false alarms | per hour |"
    )
    print("|---|---|---|---|---|---|---|")
    for first, r in zip(firsts, rows, strict=True):
        print(
            f"| {first} | {r['detected']}/{r['events']} | {r['first_label_right']} | "
            f"{r['median_s']:.2f} / {r['p95_s']:.2f} | {r['weakest']} | "
            f"{r['quiet_false_alarms']} in {r['quiet_hours']:.0f} h | {r['per_hour']:.2f} |"
        )
    if out:
        out.write_text(json.dumps(rows, indent=1) + "\n")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--set-key", default="odometry_kf.tail_margin")
    ap.add_argument("--values", default="1.25,1.5,1.75,2.0")
    ap.add_argument("--suite-dir", type=Path, default=Path("runs/mowing"))
    ap.add_argument("--hours-per-terrain", type=int, default=6)
    ap.add_argument("--seed-base", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", type=Path)
    ap.add_argument(
        "--calibration-min",
        help="comma list of calibration minutes per terrain to sweep instead of a setting",
    )
    args = ap.parse_args()
    if args.calibration_min:
        return calibration_sweep(args, [float(v) for v in args.calibration_min.split(",")])
    values = [float(v) for v in args.values.split(",")]
    t0 = time.perf_counter()
    if not (args.suite_dir / "suite.json").exists():
        cli("simulate", "--suite", "mowing", "--out", str(args.suite_dir))
    cal, scored = suite_logs(args.suite_dir)
    quiet_base = quiet.calibrate(list(MOWING_TERRAINS), 10.0)
    rows = []
    with tempfile.TemporaryDirectory(prefix="points-") as tmp:
        base = Path(tmp) / "mower.toml"
        cli("calibrate", *map(str, cal), "--out", str(base))
        calibrated = load_config(base)
        for v in values:
            item = f"{args.set_key}={v!r}"
            suite_config = quiet.with_setting(calibrated, item)
            quiet_config = quiet.with_setting(quiet_base, item)
            row = {
                "value": v,
                **score(Path(tmp) / f"m{v}", suite_config, quiet_config, scored, args),
            }
            rows.append(row)
            print(f"  {args.set_key} = {v:g}: {row}", flush=True)
    title = f"{args.set_key} against the targets (combined; {time.perf_counter() - t0:.0f} s)"
    table(title, "value", [f"{v:g}" for v in values], rows, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
