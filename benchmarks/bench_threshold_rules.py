"""Threshold rules for ``odometry_kf``, side by side: quiet false alarms against detection.

Run (not in CI; ~4 min on 2 cores, the residuals cached in ``--cache``)::

    .venv/bin/python benchmarks/bench_threshold_rules.py [--suite-dir DIR] \\
        [--hours-per-terrain 12] [--workers 2] [--cache DIR]

``odometry_kf`` alarms where any channel's ``|residual - mean|`` exceeds that channel's
threshold in the motion mode of the sample (a memoryless test: the Gaussian evaluation, the
default), and its filter does not depend on its alarms. So one replay's residuals score any
rule for the thresholds, in seconds instead of a replay per rule. This script:

1. replays, through ``odometry_kf`` calibrated on 10 min of ``fault_free_mowing`` per terrain
   (seeds 100+, as ``bench_quiet_hours.py``), the calibration logs themselves, the quiet
   *tuning* hours (seeds ``--seed-base`` 5000+, ``--hours-per-terrain`` 1-hour logs on
   ``slopes``, ``rough`` and ``steep_rough``, where all of its false alarms are) and the fault
   logs of the ``mowing_tune`` suite (``mowerwatch simulate --suite mowing_tune``, made in
   ``--suite-dir`` when absent), and keeps each channel's deviation and mode per wheel sample;
2. scores rules: ``max xk`` (k times the largest deviation of the calibration on every
   channel, ``tail_margin`` = k), ``default`` (``tail_margin`` times each channel's
   ``<channel>_tail_factor``, as shipped), x1.25 with one channel at x2, and
   ``gumbel B R`` (a Gumbel law fitted, by its quartiles, to the calibration's maxima over
   blocks of B s per channel and mode, and the level it exceeds once in R hours of that
   mode);
3. prints per rule: false alarms in the quiet hours (episodes merged within 0.5 s, as
   ``mowerwatch evaluate``), and ``odometry_kf``'s own detection of the suite's events
   (window [start - 0.1 s, end + 1 s]): wheel slips while driving (which only it finds),
   all events, and those within 1 s.

Measured (stop 22, docs/results_history.md): ``max x1.25`` gives 19 false alarms in the 36
tuning hours (the full replays of stop 19 counted 20); no Gumbel rule comes near it; the
per-channel margins now shipped (``vx`` x1.25, the others x1.5) give 9 at 179 of 194 events.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_operating_points import cli
from bench_quiet_hours import SCENARIO, calibrate

from mowerwatch.sim.suites import MOWING_TERRAINS

CHANNELS = ("vx", "vy", "dz", "yaw_rate")
QUIET_TERRAINS = ("slopes", "rough", "steep_rough")
MERGE_GAP_S = 0.5
BEFORE_S, GRACE_S = 0.1, 1.0


def deviations(log: Any, table: dict[str, Any]) -> dict[str, np.ndarray]:
    """``odometry_kf``'s per-channel ``|residual - mean|`` (NaN where it does not test:
    warm-up, climb gate), motion mode and time (ns) per wheel sample of one log, as its
    ``fit`` computes them."""
    from mowerwatch.config import split_detector_table
    from mowerwatch.detectors.odometry import MODES, OdometryKalmanDetector, whole_log_batch
    from mowerwatch.signals import Group

    cal, settings = split_detector_table(dict(table), "odometry_kf")
    det = OdometryKalmanDetector(calibration=cal, **settings)
    batch = whole_log_batch(log)
    t_w, innov, _, yaw_res, q_at, mode = det._run(batch)
    warm = det._warm(t_w) & ~det._climb_gated(q_at, det.seg_pitch_rad, batch[Group.WHEELS])
    out: dict[str, np.ndarray] = {"t_ns": t_w, "mode": mode.astype(np.int8)}
    for c, v in det._channels(innov, yaw_res).items():
        d = np.where(warm, np.abs(v - det.means[c][mode]), np.nan)
        if c == "yaw_rate" and not det.config.yaw_while_starting:
            d = np.where(mode == MODES.index("starting"), np.nan, d)
        out[c] = d.astype(np.float32)
    return out


def _job(job: tuple[str, str, Any, dict[str, Any], Path]) -> str:
    """Replay one log (``quiet`` terrain/seed, ``cal`` terrain, ``fault`` bag) into a cache
    file; returns its name."""
    from mowerwatch.engine.replay import collect
    from mowerwatch.sim.source import SimSource
    from mowerwatch.sources.rosbag_source import open_log

    kind, name, arg, table, cache = job
    dest = cache / f"{name}.npz"
    if dest.exists():
        return name
    if kind == "quiet":
        terrain, seed = arg
        log = collect(SimSource(SCENARIO, 3600.0, seed, terrain=terrain))
    elif kind == "cal":
        from mowerwatch.sim.suites import CALIBRATION_SEEDS_FROM

        log = collect(
            SimSource(
                SCENARIO, 600.0, CALIBRATION_SEEDS_FROM + MOWING_TERRAINS.index(arg), terrain=arg
            )
        )
    else:
        log = collect(open_log(Path(arg)))
    np.savez_compressed(dest, **deviations(log, table))
    return name


def _shared(thr: dict[str, list[float]]) -> dict[str, np.ndarray]:
    """The detector's ``shared_scale``: standing and driving share the larger threshold, and
    starting never goes below it."""
    out = {}
    for c, v in thr.items():
        s = max(v[0], v[1])
        out[c] = np.array([s, s, max(s, v[2])])
    return out


def _alarm(x: dict[str, np.ndarray], thr: dict[str, np.ndarray]) -> np.ndarray:
    a = np.zeros(x["t_ns"].shape[0], dtype=bool)
    mode = x["mode"].astype(np.int64)
    for c in CHANNELS:
        with np.errstate(invalid="ignore"):
            a |= x[c] > thr[c][mode]
    return a


def _episodes(t_ns: np.ndarray, a: np.ndarray) -> int:
    """Alarm episodes, merged when one starts within MERGE_GAP_S of the last one's end."""
    n, last_end, on = 0, -np.inf, False
    for t, x in zip((t_ns * 1e-9).tolist(), a.tolist(), strict=True):
        if x and not on and t - last_end > MERGE_GAP_S:
            n += 1
        if on and not x:
            last_end = t
        on = x
    return n


def _peaks(cal: list[dict[str, np.ndarray]]) -> dict[str, list[float]]:
    return {
        c: [
            max(float(np.nanmax(np.where(x["mode"] == m, x[c], np.nan), initial=0.0)) for x in cal)
            for m in range(3)
        ]
        for c in CHANNELS
    }


def _gumbel(cal: list[dict[str, np.ndarray]], block_s: float, hours: float) -> dict[str, list]:
    """Per channel and mode, the level a Gumbel law of the calibration's block maxima (fitted
    by its quartiles, robust to one excursion) exceeds once in ``hours`` of that mode."""
    out: dict[str, list[float]] = {}
    k = np.log(np.log(4.0)) - np.log(np.log(4.0 / 3.0))  # quartile spread of a unit Gumbel
    for c in CHANNELS:
        row = []
        for m in range(3):
            maxima, blocks = [], 0
            for x in cal:
                b = ((x["t_ns"] - x["t_ns"][0]) * 1e-9 // block_s).astype(np.int64)
                d = np.where(x["mode"] == m, x[c], np.nan)
                blocks += int(b.max()) + 1
                for j in np.unique(b):
                    v = d[b == j]
                    if np.isfinite(v).any():
                        maxima.append(float(np.nanmax(v)))
            if len(maxima) < 10:
                row.append(0.0)
                continue
            q25, q50, q75 = np.quantile(maxima, [0.25, 0.5, 0.75])
            beta = (q75 - q25) / k
            mu = q50 + beta * np.log(np.log(2.0))
            n = hours * 3600.0 / block_s * len(maxima) / blocks  # blocks of this mode
            row.append(float(mu - beta * np.log(-np.log(1.0 - 1.0 / n))))
        out[c] = row
    return out


def score(
    thr: dict[str, list[float]],
    quiet: list[dict[str, np.ndarray]],
    faults: list[tuple[dict[str, np.ndarray], list[Any]]],
) -> tuple[int, list[int]]:
    """False alarms in the quiet hours; [slips, slips found, events, found, within 1 s]."""
    t = _shared(thr)
    fa = sum(_episodes(x["t_ns"], _alarm(x, t)) for x in quiet)
    counts = [0, 0, 0, 0, 0]
    for x, events in faults:
        a = _alarm(x, t)
        for ev in events:
            sel = a & (x["t_ns"] >= ev.start_ns - BEFORE_S * 1e9)
            sel &= x["t_ns"] < ev.end_ns + GRACE_S * 1e9
            found = bool(sel.any())
            slip = ev.kind == "wheel_slip" and ev.mode == "driving"
            counts[0] += slip
            counts[1] += slip and found
            counts[2] += 1
            counts[3] += found
            if found:
                delay = (x["t_ns"][np.argmax(sel)] - ev.start_ns) * 1e-9
                counts[4] += delay <= 1.0
    return fa, counts


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite-dir", type=Path, default=Path("/tmp/mowerwatch-suite-mowing_tune"))
    ap.add_argument("--hours-per-terrain", type=int, default=12)
    ap.add_argument("--seed-base", type=int, default=5000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/mowerwatch-threshold-rules"))
    args = ap.parse_args()
    from mowerwatch.truth import load_truth, sidecar_path

    t0 = time.perf_counter()
    if not any(args.suite_dir.glob("mowing_*.bag")):
        cli("simulate", "--suite", "mowing_tune", "--out", str(args.suite_dir))
    table = calibrate(list(MOWING_TERRAINS), 10.0)["odometry_kf"]
    # one cache folder per calibration table and default settings: a detector change refits
    # or changes a default, and misses the cache
    from mowerwatch.detectors.odometry import OdometryKalmanSettings

    stamp = {"table": table, "settings": OdometryKalmanSettings().to_dict()}
    key = hashlib.sha256(json.dumps(stamp, sort_keys=True, default=str).encode()).hexdigest()
    args.cache = args.cache / key[:12]
    args.cache.mkdir(parents=True, exist_ok=True)
    jobs: list[tuple[str, str, Any, dict[str, Any], Path]] = [
        ("cal", f"cal_{t}", t, table, args.cache) for t in MOWING_TERRAINS
    ]
    jobs += [
        ("quiet", f"quiet_{t}_s{s}", (t, s), table, args.cache)
        for t in QUIET_TERRAINS
        for k in range(args.hours_per_terrain)
        for s in [args.seed_base + 100 * MOWING_TERRAINS.index(t) + k]
    ]
    bags = sorted(args.suite_dir.glob("mowing_*.bag"))
    jobs += [("fault", f"fault_{p.stem}", str(p), table, args.cache) for p in bags]
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        names = list(pool.map(_job, jobs))

    def load(name: str) -> dict[str, np.ndarray]:
        return dict(np.load(args.cache / f"{name}.npz"))

    cal = [load(n) for n in names if n.startswith("cal_")]
    quiet = [load(n) for n in names if n.startswith("quiet_")]
    faults = [(load(f"fault_{p.stem}"), load_truth(sidecar_path(p))) for p in bags]
    print(
        f"odometry_kf residuals of {len(cal)} calibration logs, {len(quiet)} quiet hours and "
        f"{len(faults)} fault logs in {time.perf_counter() - t0:.0f} s (cache {args.cache})"
    )
    peaks = _peaks(cal)
    rules: list[tuple[str, dict[str, list[float]]]] = [
        (f"max x{k:g}", {c: [k * v for v in peaks[c]] for c in CHANNELS})
        for k in (1.0, 1.25, 1.5, 2.0, 2.5)
    ]
    defaults = OdometryKalmanSettings()
    factor = {
        c: defaults.tail_margin * float(getattr(defaults, f"{c}_tail_factor")) for c in CHANNELS
    }
    rules.append(
        (
            "default (" + ", ".join(f"{c} x{factor[c]:g}" for c in CHANNELS) + ")",
            {c: [factor[c] * v for v in peaks[c]] for c in CHANNELS},
        )
    )
    rules += [
        (
            f"max x1.25, {ch} x2",
            {c: [(2.0 if c == ch else 1.25) * v for v in peaks[c]] for c in CHANNELS},
        )
        for ch in CHANNELS
    ]
    rules += [
        (f"gumbel {b:g} s, {r:g} h", _gumbel(cal, b, r))
        for b in (10.0, 30.0)
        for r in (100.0, 10000.0)
    ]
    print(
        "| rule | false alarms in quiet h | per h | wheel slips/driving found | events found "
        "| within 1 s |\n|---|---|---|---|---|---|"
    )
    hours = float(len(quiet))
    for name, thr in rules:
        fa, n = score(thr, quiet, faults)
        print(
            f"| {name} | {fa} in {hours:g} | {fa / hours:.2f} | {n[1]}/{n[0]} | {n[3]}/{n[2]} "
            f"| {n[4]} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
