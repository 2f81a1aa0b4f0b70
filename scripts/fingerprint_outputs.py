"""Fingerprint every detector's outputs on the shipped samples (refactoring guard).

Replays each ``samples/*.bag`` / ``samples/*.mcap`` through the engine three ways: with the
default settings, with a calibration fitted on a seeded simulator log (exercises ``fit`` and
the calibration tables), and with the thesis test (Gaussian evaluation at alpha = 0.05, as
``evaluate --alpha 0.05`` runs it). Prints one sha256 per (sample, mode, detector) over the
detector's whole output (times, fault codes, every residual, statistic and threshold, as
raw bytes), one per (sample, mode) over the combined and per-detector alarm intervals, and
one total. Run before and after a change that must not change results; the lines must match.

Usage: ``python scripts/fingerprint_outputs.py [--quick]`` (``--quick``: defaults only).
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from mowerwatch.calibration import calibrate_logs
from mowerwatch.detectors.base import DetectorOutput
from mowerwatch.engine.replay import replay
from mowerwatch.engine.setup import make_detectors
from mowerwatch.sim import simulate
from mowerwatch.sinks.memory import MemorySink
from mowerwatch.sources.rosbag_source import open_log

ROOT = Path(__file__).resolve().parent.parent


def output_digest(out: DetectorOutput) -> str:
    """sha256 of a detector output: times, codes, then every named array in key order."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(out.t_ns, dtype=np.int64).tobytes())
    h.update(np.ascontiguousarray(out.fault_code, dtype=np.int8).tobytes())
    for kind, arrays in (
        ("residual", out.residuals),
        ("statistic", out.statistics),
        ("threshold", out.thresholds),
    ):
        for key in sorted(arrays):
            h.update(f"{kind}:{key}".encode())
            h.update(np.ascontiguousarray(arrays[key], dtype=np.float64).tobytes())
    return h.hexdigest()


def calibration_config() -> dict[str, Any]:
    """Tables fitted on a seeded fault-free simulator log (the same every run)."""
    logs = [dict(simulate("fault_free_mixed", 120.0, seed=7).groups)]
    return dict(calibrate_logs(logs, strict=False))


def thesis_config() -> dict[str, Any]:
    """The thesis test for every detector: Gaussian evaluation, per-sample alpha 0.05."""
    from mowerwatch.detectors import REGISTRY

    return {name: {"evaluation": "gaussian", "alpha": 0.05} for name in REGISTRY}


def fingerprint(path: Path, config: dict[str, Any] | None) -> tuple[dict[str, str], str]:
    """Per-detector output digests and the alarms' digest of one replay."""
    source = open_log(path, None)
    try:
        detectors, _ = make_detectors(source.available, config)
        sink = MemorySink()
        result = replay(source, detectors, sink)
    finally:
        close = getattr(source, "close", None)
        if callable(close):
            close()
    digests = {d.name: output_digest(sink.output(d.name)) for d in detectors}
    alarms = {
        "combined": [a.to_dict() for a in result.alarms],
        "detectors": {
            n: [a.to_dict() for a in result.detector_alarms.get(n, [])] for n in sorted(digests)
        },
    }
    blob = json.dumps(alarms, sort_keys=True).encode()
    return digests, hashlib.sha256(blob).hexdigest()


def main(argv: list[str]) -> int:
    quick = "--quick" in argv
    modes: list[tuple[str, dict[str, Any] | None]] = [("default", None)]
    if not quick:
        modes += [("calibrated", calibration_config()), ("thesis", thesis_config())]
    samples = sorted(p for p in (ROOT / "samples").iterdir() if p.suffix in (".bag", ".mcap"))
    total = hashlib.sha256()
    for path in samples:
        for mode, config in modes:
            digests, alarms = fingerprint(path, config)
            for name, digest in digests.items():
                line = f"{path.name:28s} {mode:10s} {name:22s} {digest}"
                print(line)
                total.update(line.encode())
            line = f"{path.name:28s} {mode:10s} {'alarms':22s} {alarms}"
            print(line)
            total.update(line.encode())
    print(f"TOTAL {total.hexdigest()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
