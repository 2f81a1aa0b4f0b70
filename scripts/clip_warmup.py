#!/usr/bin/env python3
"""How much warm-up each detector really needs: for every detector alarm in the given logs
(default: samples/), the smallest warm-up (seconds of log before the alarm's onset where
the clip starts) whose clip, replayed alone, gives the same label with an onset within one
evaluation sample. Compare with the detectors' declared ``warmup_s``.

    .venv/bin/python scripts/clip_warmup.py [LOG...]

Prints one line per alarm; ``>W (start)``: no shorter warm-up reproduced it, and W would
reach back to the log's start (where a causal replay is identical by construction).
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from mowerwatch.apps.clip import compare_alarms, declared_warmup_s, write_clip_mcap
from mowerwatch.engine.setup import prepare_log_replay
from mowerwatch.sinks.memory import MemorySink

GRID_S = (0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 11.0, 16.0, 24.0, 48.0)
ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    logs = [Path(a) for a in sys.argv[1:]] or sorted(
        [*(ROOT / "samples").glob("*.bag"), *(ROOT / "samples").glob("*.mcap")]
    )
    worst: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        clip = Path(tmp) / "clip.mcap"
        for log in logs:
            prep = prepare_log_replay(log)
            declared = {d.name: declared_warmup_s(d) for d in prep.detectors}
            res = prep.run()
            assert res.t_start_ns is not None
            topics = {t for ts in prep.source.group_topics.values() for t in ts}
            for name, alarms in res.detector_alarms.items():
                for k, a in enumerate(alarms, 1):
                    need = ""
                    for w in GRID_S:
                        start = a.start_ns - round(w * 1e9)
                        if start <= res.t_start_ns:
                            need = f">{w:g} (start)"
                            break
                        write_clip_mcap(log, clip, topics, start, a.start_ns + 10**9, {})
                        mem = MemorySink()
                        clip_res = prepare_log_replay(clip).run(mem)
                        (rep,) = compare_alarms([], {name: [a]}, clip_res, mem, (a.start_ns,) * 2)
                        if rep.ok:
                            need = f"{w:g}"
                            worst[name] = max(worst.get(name, 0.0), w)
                            break
                    onset = (a.start_ns - res.t_start_ns) / 1e9
                    print(
                        f"{log.name:26s} {name:21s} {k:2d} {a.fault:12s} onset {onset:7.3f} s"
                        f"  needs {need:>12s} s  declared {declared[name]:g} s",
                        flush=True,
                    )
    print("largest need per detector (s):", {n: worst[n] for n in sorted(worst)})


if __name__ == "__main__":
    main()
