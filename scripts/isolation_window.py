"""First label of the combined decision against the isolation's evidence window.

Replays labelled logs once per window length and prints, per window, how many events were
detected and how many of them got the right first label (the label after the isolation's
one refinement, as ``mowerwatch evaluate`` counts it), plus the median time from the event's
start to that label. Run (tuning suite only; report on the held-out suite)::

    .venv/bin/python scripts/isolation_window.py --config mower.toml mowing_*.bag \\
        --windows 0.1,0.2,0.3
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from mowerwatch.engine.isolation import IsolationSettings  # noqa: E402
from mowerwatch.engine.setup import prepare_log_replay  # noqa: E402
from mowerwatch.evaluation.job import load_config_file  # noqa: E402
from mowerwatch.evaluation.matching import MatchRules, match_event  # noqa: E402
from mowerwatch.truth import load_truth, sidecar_path  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", nargs="+", type=Path)
    ap.add_argument("--config", type=Path, required=True)
    ap.add_argument("--windows", default="0.1,0.2,0.3")
    args = ap.parse_args()
    config = load_config_file(args.config)
    print("| window s | events | detected | first label right | median s to the label |")
    print("|---|---|---|---|---|")
    for w in (float(x) for x in args.windows.split(",")):
        n = det = right = 0
        to_label: list[float] = []
        for path in args.logs:
            run = prepare_log_replay(path, config=config, config_path=args.config)
            res = run.run(None, isolation=IsolationSettings(window_s=w))
            truth = list(res.truth) or load_truth(sidecar_path(path))
            for e in truth:
                m = match_event(e, res.alarms, MatchRules())
                n += 1
                det += m.detected
                right += m.detected and m.alarm_fault == e.kind
                if m.label_refined_delay_ns is not None:
                    to_label.append(m.label_refined_delay_ns / 1e9)
        med = f"{np.median(to_label):.2f}" if to_label else "-"
        print(f"| {w:g} | {n} | {det} | {right} ({100 * right / max(n, 1):.1f} %) | {med} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
