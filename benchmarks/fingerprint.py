"""Fingerprint every detector's outputs and alarms on the shipped samples/ logs.

Run it before and after a change that must not change results; the printed hashes must be
equal. Each detector gets two hashes: one of its outputs (time stamps, residuals,
statistics, thresholds, fault codes, as exact float64 bytes) and one of its alarm intervals.
A third line per log hashes the combined alarms and the stream counts.

    .venv/bin/python benchmarks/fingerprint.py            # all samples/*.bag, *.mcap
    .venv/bin/python benchmarks/fingerprint.py --batch-ns 1000000000   # other batch cuts

With ``--round 12`` floats are rounded to 12 significant decimals before hashing. For a change
allowed to move results by rounding only, save the outputs before (``--save DIR``) and compare
after (``--against DIR``: the largest absolute and relative difference per detector and log,
and whether NaNs sit in the same places).
"""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

import numpy as np

from mowerwatch.detectors.base import DetectorOutput
from mowerwatch.engine.replay import replay
from mowerwatch.engine.setup import make_detectors
from mowerwatch.sinks.memory import MemorySink
from mowerwatch.sources.rosbag_source import open_log

ROOT = Path(__file__).resolve().parents[1]


def _hash_floats(h: hashlib._Hash, a: np.ndarray, digits: int | None) -> None:
    a = np.ascontiguousarray(a, dtype=np.float64)
    if digits is not None:
        with np.errstate(invalid="ignore"):
            a = np.array([float(f"{x:.{digits}e}") for x in a.ravel()], dtype=np.float64)
    h.update(a.tobytes())


def _series(o: DetectorOutput) -> dict[str, np.ndarray]:
    out = {"t_ns": o.t_ns, "fault_code": o.fault_code}
    for kind in ("residuals", "statistics", "thresholds"):
        for key, arr in getattr(o, kind).items():
            out[f"{kind}.{key}"] = np.asarray(arr)
    return out


def _compare(log: str, name: str, new: dict[str, np.ndarray], old_file: Path) -> str:
    old = dict(np.load(old_file))
    if set(old) != set(new):
        return f"{log:28s} {name:24s} DIFFERENT SERIES {sorted(set(old) ^ set(new))}"
    worst_abs = worst_rel = 0.0
    same_shape = same_nan = exact_int = True
    for key, a in new.items():
        b = old[key]
        if a.shape != b.shape:
            same_shape = False
            continue
        if a.dtype.kind in "iu":
            exact_int &= bool(np.array_equal(a, b))
            continue
        fa, fb = np.isfinite(a), np.isfinite(b)
        same_nan &= bool(np.array_equal(fa, fb))
        both = fa & fb
        if both.any():
            d = np.abs(a[both] - b[both])
            worst_abs = max(worst_abs, float(d.max()))
            scale = np.maximum(np.abs(b[both]), 1e-300)
            worst_rel = max(worst_rel, float((d / scale).max()))
    return (
        f"{log:28s} {name:24s} max |diff| {worst_abs:.3e}  max rel {worst_rel:.3e}  "
        f"shapes {'same' if same_shape else 'DIFFER'}  NaNs {'same' if same_nan else 'DIFFER'}  "
        f"times/codes {'identical' if exact_int else 'DIFFER'}"
    )


def fingerprint(
    path: Path,
    batch_ns: int,
    digits: int | None,
    save: Path | None = None,
    against: Path | None = None,
) -> dict[str, str]:
    """Name -> hex digest (16 chars) for one log (and save / compare the raw outputs)."""
    source = open_log(path, None, salvage=False)
    detectors, _ = make_detectors(source.available)
    sink = MemorySink()
    result = replay(source, detectors, sink, batch_ns=batch_ns)
    out: dict[str, str] = {}
    for det in detectors:
        o = sink.output(det.name)
        if save is not None:
            np.savez(save / f"{path.name}.{det.name}.npz", **_series(o))
        if against is not None:
            print(
                _compare(path.name, det.name, _series(o), against / f"{path.name}.{det.name}.npz")
            )
        h = hashlib.sha256()
        h.update(o.t_ns.astype(np.int64).tobytes())
        for kind in ("residuals", "statistics", "thresholds"):
            series = getattr(o, kind, {}) or {}
            for key in sorted(series):
                h.update(f"{kind}.{key}".encode())
                _hash_floats(h, np.asarray(series[key]), digits)
        h.update(np.asarray(o.fault_code, dtype=np.int8).tobytes())
        out[f"{det.name}.outputs"] = h.hexdigest()[:16]
        alarms = [a.to_dict() for a in result.detector_alarms[det.name]]
        out[f"{det.name}.alarms"] = hashlib.sha256(
            json.dumps(alarms, sort_keys=True).encode()
        ).hexdigest()[:16]
    combined = {
        "alarms": [a.to_dict() for a in result.alarms],
        "streams": [c.to_dict() for c in result.streams.values()],
    }
    out["combined+streams"] = hashlib.sha256(
        json.dumps(combined, sort_keys=True).encode()
    ).hexdigest()[:16]
    return out


def main() -> None:
    """Print one line per log and hash."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("logs", nargs="*", type=Path)
    ap.add_argument("--batch-ns", type=int, default=10_000_000_000)
    ap.add_argument("--round", type=int, default=None, dest="digits")
    ap.add_argument("--save", type=Path, default=None, help="save raw outputs (npz) here")
    ap.add_argument("--against", type=Path, default=None, help="compare with saved outputs")
    args = ap.parse_args()
    if args.save is not None:
        args.save.mkdir(parents=True, exist_ok=True)
    logs = args.logs or sorted(
        [*(ROOT / "samples").glob("*.bag"), *(ROOT / "samples").glob("*.mcap")]
    )
    total = hashlib.sha256()
    for log in logs:
        for key, digest in fingerprint(
            log, args.batch_ns, args.digits, args.save, args.against
        ).items():
            line = f"{log.name:28s} {key:36s} {digest}"
            total.update(line.encode())
            print(line)
    print(f"{'ALL':28s} {'':36s} {total.hexdigest()[:16]}")


if __name__ == "__main__":
    main()
