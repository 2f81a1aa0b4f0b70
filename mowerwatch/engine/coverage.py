"""Warnings for inputs that never arrived: a mapped topic whose every message was rejected,
and a detector that ran without one of the groups it needs (its "0 alarms" means nothing)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from mowerwatch.signals import Group
from mowerwatch.sources.base import TopicStats


def coverage_warnings(
    accepted: Mapping[Group, int],
    topic_stats: Sequence[TopicStats],
    detectors: Sequence[Any],
) -> list[str]:
    """One line per mapped topic with messages but no decoded row (with its rejection
    reasons), and per detector with a required group that delivered no accepted row.

    ``accepted``: accepted rows per group; ``detectors``: objects with ``name`` and
    ``requires`` (``{Group: fields}``)."""
    out: list[str] = []
    for st in topic_stats:
        if st.group in ("", "truth") or st.read == 0 or st.decoded > 0:
            continue
        why = ", ".join(f"{k} {v}" for k, v in sorted(st.rejected.items())) or "none decoded"
        out.append(
            f"topic {st.topic} ({st.group}): all {st.read} messages rejected ({why}); "
            f"its signals are missing"
        )
    for det in detectors:
        empty = [g.value for g in getattr(det, "requires", {}) if accepted.get(g, 0) == 0]
        if empty:
            out.append(
                f"detector {det.name} got no input: group {', '.join(empty)} delivered no "
                "accepted row, so its alarm count means nothing"
            )
    return out
