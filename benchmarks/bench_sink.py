"""Time RerunSink on one hour of default-profile data written to an .rrd.

One hour: 648,000 IMU rows (180 Hz), 64,800 wheel rows (18 Hz), 36,000 command rows
(10 Hz), a detector at 180 Hz and one at 18 Hz, and the combined decision at 180 Hz, fed
in 1-second batches as the engine would. Data generation is outside the timed part.

    .venv/bin/python benchmarks/bench_sink.py [--seconds 3600] [--batch-s 1.0] [--out FILE]

Prints the wall time of all sink calls plus ``close()`` (which finishes the file), rows/s,
and the file size.
"""

from __future__ import annotations

import argparse
import itertools
import tempfile
import time
from pathlib import Path

import numpy as np

from mowerwatch.detectors.base import DetectorOutput
from mowerwatch.engine.batching import make_chunk
from mowerwatch.signals import GROUP_FIELDS, Group, GroupChunk, I64Array, fault_code
from mowerwatch.sinks.base import DetectorInfo
from mowerwatch.sinks.rerun_sink import RerunSink

T0_NS = 1_760_000_000_000_000_000
RATES_HZ = {Group.IMU: 180.0, Group.WHEELS: 18.0, Group.CMD: 10.0}
FAST = DetectorInfo("standstill", "Standstill", ("accel_dev_m_s2", "speed_dev_rad_s"), ("glr",))
SLOW = DetectorInfo(
    "pitch_current_static", "Static pitch-current residual", ("current_a",), ("abs_z",)
)
DET_RATES_HZ = {FAST.name: 180.0, SLOW.name: 18.0}


def times_ns(rate_hz: float, seconds: float) -> I64Array:
    n = round(rate_hz * seconds)
    return T0_NS + np.round(np.arange(1, n + 1) * (1e9 / rate_hz)).astype(np.int64)


def make_data(
    seconds: float, seed: int
) -> tuple[dict[Group, GroupChunk], dict[str, DetectorOutput]]:
    """Full-length inputs and detector outputs (with a few alarms)."""
    rng = np.random.default_rng(seed)
    inputs = {}
    for g, rate in RATES_HZ.items():
        t = times_ns(rate, seconds)
        n = int(t.shape[0])
        inputs[g] = make_chunk(g, t, {f: rng.standard_normal(n) for f in GROUP_FIELDS[g]})
    outputs = {}
    for info in (FAST, SLOW):
        t = times_ns(DET_RATES_HZ[info.name], seconds)
        n = int(t.shape[0])
        codes = np.zeros(n, dtype=np.int8)
        for k in range(0, n, n // 20 or 1):  # 20 alarms of 1 % of the log each
            codes[k : k + n // 100] = fault_code("lift_front")
        outputs[info.name] = DetectorOutput(
            t_ns=t,
            residuals={r: rng.standard_normal(n) for r in info.residuals},
            statistics={s: rng.chisquare(2.0, n) for s in info.statistics},
            thresholds={s: np.full(n, 9.2) for s in info.statistics},
            fault_code=codes,
        )
    return inputs, outputs


def cut(t: I64Array, edges: I64Array) -> list[slice]:
    idx = np.searchsorted(t, edges, side="right")
    return [slice(int(a), int(b)) for a, b in itertools.pairwise(idx)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3600.0)
    ap.add_argument("--batch-s", type=float, default=1.0)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    inputs, outputs = make_data(args.seconds, seed=0)
    edges = T0_NS + np.round(
        np.arange(0.0, args.seconds + args.batch_s, args.batch_s) * 1e9
    ).astype(np.int64)
    in_cuts = {g: cut(c.t_ns, edges) for g, c in inputs.items()}
    out_cuts = {k: cut(o.t_ns, edges) for k, o in outputs.items()}
    fast = outputs[FAST.name]
    n_rows = sum(len(c) for c in inputs.values()) + sum(len(o) for o in outputs.values())
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp) / "bench.rrd"
        t_start = time.perf_counter()
        sink = RerunSink(recording_name="bench", save=out)
        sink.begin({"tool.version": "bench"}, dict(GROUP_FIELDS), [FAST, SLOW])
        for b in range(len(edges) - 1):
            for g, chunk in inputs.items():
                s = in_cuts[g][b]
                sink.log_inputs(GroupChunk(g, chunk.t_ns[s], chunk.values[s]))
            for name, o in outputs.items():
                s = out_cuts[name][b]
                sink.log_detector(
                    name,
                    DetectorOutput(
                        t_ns=o.t_ns[s],
                        residuals={k: v[s] for k, v in o.residuals.items()},
                        statistics={k: v[s] for k, v in o.statistics.items()},
                        thresholds={k: v[s] for k, v in o.thresholds.items()},
                        fault_code=o.fault_code[s],
                    ),
                )
            s = out_cuts[FAST.name][b]
            sink.log_combined(fast.t_ns[s], fast.fault_code[s])
        sink.close()
        elapsed_s = time.perf_counter() - t_start
        size_mb = out.stat().st_size / 1e6
    print(f"log length       {args.seconds:.0f} s in {len(edges) - 1} batches of {args.batch_s} s")
    print(
        f"rows logged      {n_rows:,} (inputs "
        f"{sum(len(c) for c in inputs.values()):,}, detector outputs "
        f"{sum(len(o) for o in outputs.values()):,})"
    )
    print(f"sink time        {elapsed_s:.2f} s  ({n_rows / elapsed_s:,.0f} rows/s)")
    print(f"rrd size         {size_mb:.1f} MB")


if __name__ == "__main__":
    main()
