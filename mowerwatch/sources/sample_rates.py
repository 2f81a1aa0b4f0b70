"""Measuring each signal group's sample rate from a log file (rule in :mod:`mowerwatch.rates`)."""

from __future__ import annotations

from collections.abc import Mapping
from contextlib import suppress

from mowerwatch.rates import RATE_PROBE_MESSAGES, RATE_SPAN_STEPS, SampleRate, rate_from_times
from mowerwatch.signals import Group
from mowerwatch.sources.rawbase import RawLog


def measured_rates(
    raw: RawLog, conns: Mapping[Group, set[int]], n: int = RATE_PROBE_MESSAGES
) -> dict[Group, SampleRate]:
    """Per group, the rate of its rows measured from the log times of the first ``n`` messages
    of its topics (every topic feeding a group gives it a row, so their times are merged);
    groups with fewer than 3 readable messages are left out. Reads no payloads; a damaged log
    gives what was readable (the replay reports the damage)."""
    out: dict[Group, SampleRate] = {}
    for group, ids in conns.items():
        if not ids:
            continue
        times: list[int] = []
        with suppress(Exception):  # damage: the real read will report it
            for _cid, log_ns, _data in raw.messages(ids):
                times.append(int(log_ns))
                if len(times) >= n:
                    break
        hz = rate_from_times(times)
        if hz is not None:
            span = min(RATE_SPAN_STEPS, (len(times) - 1) // 2)
            detail = f"median {span}-step period of its first {len(times)} messages"
            out[group] = SampleRate(hz, "log", detail)
    return out
