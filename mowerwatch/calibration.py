"""Calibrating every detector from fault-free logs of one mower into a ``mower.toml``.

Every registered detector class's :meth:`~mowerwatch.detectors.base.Detector.fit` gets the
same :class:`CalibrationData` (every log's full group chunks, and the mower mass if given)
and returns its table. Standing and driving
segments are found by each fit with :mod:`mowerwatch.detectors.segments`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from mowerwatch import __version__
from mowerwatch.config import META_TABLE, write_config
from mowerwatch.detectors import REGISTRY
from mowerwatch.detectors.base import CalibrationData
from mowerwatch.errors import CalibrationError
from mowerwatch.signals import Group, GroupChunk


def read_log(path: Path, profile: str | None = None) -> dict[Group, GroupChunk]:
    """A whole log as one ordered chunk per group (via the engine's order checks)."""
    from mowerwatch.engine.replay import collect
    from mowerwatch.sources.rosbag_source import open_log

    source = open_log(Path(path), profile)
    try:
        return collect(source)
    finally:
        close = getattr(source, "close", None)
        if callable(close):
            close()


def calibrate_logs(
    logs: Sequence[Mapping[Group, GroupChunk]],
    *,
    names: Sequence[str] | None = None,
    mass_kg: float | None = None,
    detectors: Sequence[str] | None = None,
    strict: bool = True,
) -> dict[str, dict[str, Any]]:
    """Fit every calibratable detector (or ``detectors``) on already-read logs.

    Returns ``{detector name: table}``. ``names`` label the logs in error messages. With
    ``strict`` a detector that cannot be fitted raises CalibrationError (naming the
    detector, the logs and what is missing); otherwise it is left out.
    """
    if not logs:
        raise CalibrationError("no log given to calibrate from")
    if mass_kg is not None and not mass_kg > 0:
        raise CalibrationError(f"mass must be > 0 kg, got {mass_kg}")
    labels = list(names) if names else [f"log {i + 1}" for i in range(len(logs))]
    data = CalibrationData(logs=[dict(log) for log in logs], mass_kg=mass_kg)
    wanted = list(detectors) if detectors else sorted(REGISTRY)
    unknown = [n for n in wanted if n not in REGISTRY]
    if unknown:
        raise CalibrationError(
            f"unknown detector {', '.join(unknown)}; known: {', '.join(sorted(REGISTRY))}"
        )
    tables: dict[str, dict[str, Any]] = {}
    for name in wanted:
        try:
            tables[name] = dict(REGISTRY[name].fit(data))
        except CalibrationError as err:
            if strict:
                raise CalibrationError(
                    f"cannot calibrate {name} from {', '.join(labels)}: {err}"
                ) from err
    return tables


def calibrate(
    paths: Sequence[Path],
    profile: str | None = None,
    mass_kg: float | None = None,
    *,
    detectors: Sequence[str] | None = None,
    strict: bool = True,
) -> dict[str, dict[str, Any]]:
    """Read fault-free logs and fit every calibratable detector.

    Returns the whole ``mower.toml`` content: ``[meta]`` (tool version, inputs and their
    sha256, mass if given) plus one table per fitted detector.
    """
    from mowerwatch.engine.replay import file_sha256

    paths = [Path(p) for p in paths]
    logs = [read_log(p, profile) for p in paths]
    tables = calibrate_logs(
        logs,
        names=[p.name for p in paths],
        mass_kg=mass_kg,
        detectors=detectors,
        strict=strict,
    )
    meta: dict[str, Any] = {
        "tool": "mowerwatch",
        "tool_version": __version__,
        "inputs": [str(p) for p in paths],
        "input_sha256": [file_sha256(p) for p in paths],
        "profile": profile or "",
    }
    if mass_kg is not None:
        meta["mass_kg"] = float(mass_kg)
    return {META_TABLE: meta, **tables}


def write_calibration(path: Path, doc: Mapping[str, Mapping[str, Any]]) -> None:
    """Write a calibration document (from :func:`calibrate`) as TOML."""
    write_config(Path(path), doc)
