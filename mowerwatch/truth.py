"""Ground-truth events: what external force acted on the mower, and when.

The simulator writes them into the log as topic :data:`TRUTH_TOPIC` (std_msgs/String, one
message per event, ``data`` = the event's JSON, stamped at ``start_ns``) and as a sidecar
``<log>.truth.json`` (:func:`save_truth`). The evaluator and the recording read them back.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from mowerwatch.errors import MowerwatchError

TRUTH_TOPIC = "/mowerwatch/truth"
TRUTH_SCHEMA_VERSION = 1


@dataclass(frozen=True)
class TruthEvent:
    """One labelled external force.

    ``kind``: a :class:`~mowerwatch.signals.Fault` value other than ``external_force``.
    ``mode``: ``"standing"`` or ``"driving"``. ``side``: ``"left"``, ``"right"`` or ``""``.
    ``size``: magnitude in the kind's own unit, named by ``size_unit`` (e.g. ``deg`` for a
    tilt lift, ``m`` for a whole lift's height, ``m_s`` for an impact speed, ``ratio`` for slip).
    ``start_ns``/``end_ns``: log clock, end exclusive.
    """

    kind: str
    mode: str
    start_ns: int
    end_ns: int
    side: str = ""
    size: float = 0.0
    size_unit: str = ""

    def to_json(self) -> str:
        """One-line JSON of this event."""
        return json.dumps(asdict(self), sort_keys=True)

    @staticmethod
    def from_dict(d: dict[str, Any]) -> TruthEvent:
        """Build from a decoded JSON object; raises MowerwatchError on missing keys."""
        try:
            return TruthEvent(
                kind=str(d["kind"]),
                mode=str(d["mode"]),
                start_ns=int(d["start_ns"]),
                end_ns=int(d["end_ns"]),
                side=str(d.get("side", "")),
                size=float(d.get("size", 0.0)),
                size_unit=str(d.get("size_unit", "")),
            )
        except (KeyError, TypeError, ValueError) as err:
            raise MowerwatchError(f"malformed truth event {d!r}: {err}") from err


def sidecar_path(log_path: Path) -> Path:
    """Where the sidecar truth file of a log lives: ``<log>.truth.json``."""
    return log_path.with_name(log_path.name + ".truth.json")


def save_truth(path: Path, events: list[TruthEvent], meta: dict[str, Any] | None = None) -> None:
    """Write events (and optional scenario metadata) as a sidecar JSON file."""
    doc = {
        "schema_version": TRUTH_SCHEMA_VERSION,
        "meta": meta or {},
        "events": [asdict(e) for e in events],
    }
    from mowerwatch.outputs import atomic_write_text

    atomic_write_text(path, json.dumps(doc, indent=2, sort_keys=True) + "\n")


def load_truth(path: Path) -> list[TruthEvent]:
    """Read a sidecar truth file; raises MowerwatchError with the path when unreadable."""
    try:
        doc = json.loads(path.read_text())
        return [TruthEvent.from_dict(e) for e in doc["events"]]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise MowerwatchError(f"cannot read truth file {path}: {err}") from err
