"""Confusion matrix of first labels and per-case figures from a ``mowerwatch evaluate --json``.

``evaluate``'s own table counts a label as right when *some* alarm in the event window has
it; this script uses the *first* alarm's label (``alarm_fault`` of each event), as a blade
controller would see it. Run::

    .venv/bin/python scripts/mowing_confusion.py eval.json [--detector combined]

Prints markdown: per case (kind/mode) events, detected, first label right, median / p95
delay (s); the confusion matrix (rows: truth, columns: first label, ``-`` = missed); and the
false alarms per detector on the held-out fault-free logs (``fault_free_*`` logs).
"""

from __future__ import annotations

import argparse
import json
from collections import Counter, defaultdict
from typing import Any

import numpy as np


def _q(xs: list[float], p: float) -> str:
    return f"{np.percentile(xs, p):.2f}" if xs else "-"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("eval_json")
    ap.add_argument("--detector", default="combined")
    args = ap.parse_args()
    with open(args.eval_json) as fh:
        doc: dict[str, Any] = json.load(fh)
    events = [e for e in doc["events"] if e["detector"] == args.detector]

    by_case: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for e in events:
        by_case[e["case"]].append(e)
    print(f"detector `{args.detector}`, first label:\n")
    print("| case | events | detected | first label right | median delay s | p95 delay s |")
    print("|---|---|---|---|---|---|")
    rows = [*sorted(by_case), "all"]
    for case in rows:
        es = events if case == "all" else by_case[case]
        det = [e for e in es if e["detected"]]
        right = [e for e in det if e["alarm_fault"] == e["case"].split("/")[0]]
        d = [e["delay_s"] for e in det]
        print(f"| {case} | {len(es)} | {len(det)} | {len(right)} | {_q(d, 50)} | {_q(d, 95)} |")

    kinds = sorted({e["case"].split("/")[0] for e in events})
    labels = sorted({e["alarm_fault"] for e in events if e["alarm_fault"]} | set(kinds))
    conf: dict[str, Counter[str]] = {k: Counter() for k in kinds}
    for e in events:
        conf[e["case"].split("/")[0]][e["alarm_fault"] or "-"] += 1
    cols = [*labels, "-"]
    print("\nconfusion matrix (rows: truth, columns: first label):\n")
    print(f"| truth | {' | '.join(cols)} |")
    print("|" + "---|" * (len(cols) + 1))
    for k in kinds:
        print(f"| {k} | {' | '.join(str(conf[k][c]) for c in cols)} |")

    ff_logs = [log for log in doc["logs"] if log["log"].startswith("fault_free")]
    hours = sum(log["fault_free_s"] for log in ff_logs) / 3600.0
    if ff_logs:
        names = {log["log"] for log in ff_logs}
        fas = Counter(fa["detector"] for fa in doc["false_alarms"] if fa["log"] in names)
        print(f"\nfalse alarms on the held-out fault-free logs ({hours:.2f} h):\n")
        print("| detector | false alarms | per hour |")
        print("|---|---|---|")
        for n in doc["detectors"]:
            print(f"| {n} | {fas[n]} | {fas[n] / hours:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
