"""report.json: the machine-readable summary of one replay (schema in the README).

Schema id ``mowerwatch.report/1``. Fields are only ever added, never renamed.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

from mowerwatch import __version__
from mowerwatch.outputs import atomic_write_text
from mowerwatch.results import ReplayResult

REPORT_SCHEMA = "mowerwatch.report/1"


def build_report(
    result: ReplayResult,
    *,
    input_path: Path | None,
    sha256: str | None,
    message_counts: dict[str, int] | None = None,
    recording: Path | None = None,
    config: Path | None = None,
) -> dict[str, Any]:
    """The report as a JSON-ready dict. ``config``: the calibration file in force (None: the
    built-in defaults of the simulated reference mower)."""
    counts = message_counts
    if counts is None:
        counts = {s.topic: s.read for s in result.topic_stats}
    duration_s = (
        (result.t_end_ns - result.t_start_ns) * 1e-9
        if result.t_start_ns is not None and result.t_end_ns is not None
        else 0.0
    )
    detectors: dict[str, Any] = {}
    for name, det in result.detectors.items():
        detectors[name] = {
            "title": det.title,
            "thesis_ref": det.thesis_ref,
            "settings": det.settings(),
            "setting_units": det.setting_units(),
            "rates": {k: r.to_dict() for k, r in getattr(det, "rates", {}).items()},
            "in_combined": det.in_combined,
            "alarms": [a.to_dict() for a in result.detector_alarms.get(name, [])],
            "restarts": [r.to_dict() for r in result.restarts if r.detector == name],
        }
    return {
        "schema": REPORT_SCHEMA,
        "tool": {"name": "mowerwatch", "version": __version__},
        "input": {
            "path": str(input_path) if input_path is not None else result.source_name,
            "name": input_path.name if input_path is not None else result.source_name,
            "sha256": sha256,
            "profile": result.profile_name,
            "start_ns": result.t_start_ns,
            "end_ns": result.t_end_ns,
            "duration_s": round(duration_s, 6),
            "messages": dict(sorted(counts.items())),
        },
        "streams": [c.to_dict() for c in result.streams.values()],
        "topics": [
            {
                "topic": s.topic,
                "msgtype": s.msgtype,
                "group": s.group,
                "read": s.read,
                "decoded": s.decoded,
                "rejected": dict(sorted(s.rejected.items())),
                "clock_offset_s": round(s.clock_offset_ns * 1e-9, 9),
                "clock_jumps": s.clock_jumps,
            }
            for s in result.topic_stats
        ],
        "detectors": detectors,
        "skipped_detectors": dict(result.skipped),
        "alarms": [a.to_dict() for a in result.alarms],
        "truth": [asdict(e) for e in result.truth],
        "warnings": list(result.warnings),
        "interrupted": result.interrupted,
        "recording": str(recording) if recording is not None else None,
        "calibration": calibration_info(config),
    }


def calibration_info(config: Path | None) -> dict[str, Any]:
    """report.json ``calibration``: the config file's name, path and sha256, or null fields
    when the built-in defaults (the simulated reference mower) are in force."""
    if config is None:
        return {"name": None, "path": None, "sha256": None}
    return {
        "name": config.name,
        "path": str(config),
        "sha256": hashlib.sha256(config.read_bytes()).hexdigest(),
    }


def write_report(path: Path, report: dict[str, Any]) -> None:
    """Write a report as indented JSON, whole or not at all (the old file survives a
    failure, e.g. a full disk: :class:`~mowerwatch.errors.OutputError`)."""
    atomic_write_text(path, json.dumps(report, indent=2) + "\n")
