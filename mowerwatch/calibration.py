"""Calibrating every detector from fault-free logs of one mower into a ``mower.toml``.

First the IMU's mounting (:mod:`mowerwatch.sources.mounting`) and the mower's geometry
(wheel radius, track, IMU lever arm: :mod:`mowerwatch.geometry_fit`) are fitted; then every
registered detector class's :meth:`~mowerwatch.detectors.base.Detector.fit` gets the
same :class:`CalibrationData` (every log's full group chunks, the logs' sample rates, the
mower mass if given and the fitted geometry) and returns its table. Standing and driving
segments are found by each fit with :mod:`mowerwatch.detectors.segments`.

Every fit runs at the logs' own sample rates (measured as replay measures them, see
:mod:`mowerwatch.rates`), and each table records them (``fit_imu_rate_hz`` /
``fit_wheel_rate_hz``, Hz) for the rate settings its detector has: a replay at another rate
warns (and refuses a model whose orders are in samples), and a live ``watch``, which cannot
measure its rates up front, runs at them. Logs of one calibration must share their rates.

A log with a wheel or IMU gap longer than the restart gap (0.35 s: messages lost) is fitted as
its pieces between the gaps (:func:`split_at_gaps`), as replay restarts the detectors there:
otherwise the fits would take the hole for motion (measured: 1 s holes once a minute in the
calibration logs made ``odometry_kf``'s driving peaks 4-5 times larger). ``[meta]
split_at_gaps`` says which logs were cut.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mowerwatch import __version__
from mowerwatch.config import META_TABLE, MOWER_FIT_TABLE, MOWER_TABLE, write_config
from mowerwatch.detectors import REGISTRY
from mowerwatch.detectors.base import CalibrationData, Detector
from mowerwatch.detectors.common import MowerGeometry
from mowerwatch.engine.step import RESTART_GAP_NS, RESTART_GAP_S, gap_ends
from mowerwatch.errors import CalibrationError
from mowerwatch.geometry_fit import fit_geometry
from mowerwatch.rates import (
    FIT_RATE_KEYS,
    RATE_PROBE_MESSAGES,
    RATE_SETTINGS,
    rate_from_times,
    rate_mismatch,
)
from mowerwatch.signals import GROUP_FIELDS, Group, GroupChunk
from mowerwatch.sources.mounting import MOUNT_TABLE, Mount, fit_mount, mount_logs


def read_log(path: Path, profile: str | None = None) -> dict[Group, GroupChunk]:
    """A whole log as one ordered chunk per group (via the engine's order checks)."""
    return read_log_rates(path, profile)[0]


def read_log_rates(
    path: Path, profile: str | None = None
) -> tuple[dict[Group, GroupChunk], dict[Group, float]]:
    """A whole log as one ordered chunk per group, and each group's sample rate (Hz) as the
    source measures it for replay."""
    log, rates, _ = _read(path, profile)
    return log, rates


def _read(
    path: Path,
    profile: str | None,
    time_range_s: tuple[float | None, float | None] | None = None,
) -> tuple[dict[Group, GroupChunk], dict[Group, float], MowerGeometry]:
    """A whole log (or its ``time_range_s``, see :func:`~mowerwatch.sources.rosbag_source.
    open_log`) and its rates (see :func:`read_log_rates`), and the geometry its topic
    profile gives."""
    from mowerwatch.engine.replay import collect
    from mowerwatch.engine.setup import mower_geometry, source_profile
    from mowerwatch.sources.rosbag_source import open_log

    source = open_log(Path(path), profile, time_range_s=time_range_s)
    try:
        rates = {g: r.hz for g, r in source.sample_rates().items()}
        return collect(source), rates, mower_geometry(None, source_profile(source))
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
    not_fitted: dict[str, str] | None = None,
    geometry: MowerGeometry | None = None,
    rates: Sequence[Mapping[Group, float]] | None = None,
    settings: Mapping[str, Mapping[str, Any]] | None = None,
) -> dict[str, dict[str, Any]]:
    """Fit every calibratable detector (or ``detectors``) on already-read logs.

    ``settings``: per detector, settings to fit with (the detectors whose ``fit`` takes
    settings: ``odometry``, ``odometry_kf``) and to write into its table, so that replay
    runs with them too.

    ``rates``: each log's sample rate per group, Hz (as :func:`read_log_rates` gives them);
    None measures them from the chunks' sample times (:func:`chunk_rates`). The logs must
    agree on them (CalibrationError naming the logs otherwise); every table records them.
    ``geometry``: the mower's geometry the detectors are fitted with (as replay will use
    it; None: the defaults).

    Returns ``{detector name: table}``. ``names`` label the logs in error messages. With
    ``strict`` a detector that cannot be fitted raises CalibrationError (naming the
    detector, the logs and what is missing); otherwise it is left out, its reason put in
    ``not_fitted`` (``missing input ...`` when no log carries one of its inputs), and
    CalibrationError is raised only when no detector at all could be fitted.
    """
    if not logs:
        raise CalibrationError("no log given to calibrate from")
    if mass_kg is not None and not mass_kg > 0:
        raise CalibrationError(f"mass must be > 0 kg, got {mass_kg}")
    labels = list(names) if names else [f"log {i + 1}" for i in range(len(logs))]
    per_log = list(rates) if rates is not None else [chunk_rates(log) for log in logs]
    common = common_rates(per_log, labels)
    logs, labels, per_log, _ = split_logs_at_gaps(logs, labels, per_log)
    data = CalibrationData(
        logs=[dict(log) for log in logs], mass_kg=mass_kg, rates_hz=common, geometry=geometry
    )
    wanted = list(detectors) if detectors else sorted(REGISTRY)
    unknown = [n for n in wanted if n not in REGISTRY]
    if unknown:
        raise CalibrationError(
            f"unknown detector {', '.join(unknown)}; known: {', '.join(sorted(REGISTRY))}"
        )
    tables: dict[str, dict[str, Any]] = {}
    reasons: dict[str, str] = {}
    carried = carried_inputs(logs)
    for name in wanted:
        missing = [
            f"{g.value}.{f}"
            for g, fields in REGISTRY[name].requires.items()
            for f in fields
            if f not in carried.get(g, set())
        ]
        if missing and not strict:
            reasons[name] = "missing input " + ", ".join(missing)
            continue
        own = dict((settings or {}).get(name, {}))
        try:
            tables[name] = {**_fit(name, data, own), **fitted_rates(REGISTRY[name], data), **own}
        except CalibrationError as err:
            if strict:
                raise CalibrationError(
                    f"cannot calibrate {name} from {', '.join(labels)}: {err}"
                ) from err
            reasons[name] = str(err)
    if not_fitted is not None:
        not_fitted.update(reasons)
    if not strict and not tables and reasons:
        why = "; ".join(f"{n}: {r}" for n, r in reasons.items())
        raise CalibrationError(f"cannot calibrate any detector from {', '.join(labels)} ({why})")
    return tables


def split_at_gaps(
    log: Mapping[Group, GroupChunk], gap_ns: int = RESTART_GAP_NS
) -> tuple[list[dict[Group, GroupChunk]], list[float]]:
    """A log cut into pieces at every wheel or IMU step longer than ``gap_ns`` (the gap that
    restarts the detectors in replay, :mod:`mowerwatch.engine.step`), so that each fit starts
    afresh after a gap as the detectors do; every row is in one piece (rows before the first
    sample after the gap in the earlier one). Returns the pieces and the gaps' lengths, s."""
    found = gap_ends({g: chunk.t_ns for g, chunk in log.items()}, gap_ns)
    cuts = {t: max(step for _, step in gaps) * 1e-9 for t, gaps in found.items()}
    if not cuts:
        return [dict(log)], []
    edges = sorted(cuts)
    pieces: list[dict[Group, GroupChunk]] = []
    for lo, hi in zip([None, *edges], [*edges, None], strict=True):
        piece = {}
        for group, chunk in log.items():
            a = 0 if lo is None else int(np.searchsorted(chunk.t_ns, lo, side="left"))
            b = chunk.t_ns.shape[0] if hi is None else int(np.searchsorted(chunk.t_ns, hi, "left"))
            piece[group] = GroupChunk(group, chunk.t_ns[a:b], chunk.values[a:b])
        pieces.append(piece)
    return pieces, [cuts[t] for t in edges]


def split_logs_at_gaps(
    logs: Sequence[Mapping[Group, GroupChunk]],
    labels: Sequence[str],
    rates: Sequence[Mapping[Group, float]],
) -> tuple[list[dict[Group, GroupChunk]], list[str], list[Mapping[Group, float]], list[str]]:
    """:func:`split_at_gaps` over logs: the pieces, their labels (``name, part k of n``) and
    rates (their log's), and one line per log that was cut (for ``[meta] split_at_gaps``)."""
    pieces: list[dict[Group, GroupChunk]] = []
    names: list[str] = []
    piece_rates: list[Mapping[Group, float]] = []
    lines: list[str] = []
    for log, label, rate in zip(logs, labels, rates, strict=True):
        parts, gaps = split_at_gaps(log)
        pieces += parts
        piece_rates += [rate] * len(parts)
        if not gaps:
            names.append(label)
            continue
        names += [f"{label}, part {k + 1} of {len(parts)}" for k in range(len(parts))]
        lines.append(
            f"{label}: {len(gaps)} wheel/IMU gap(s) over {RESTART_GAP_S:g} s (largest "
            f"{max(gaps):.2f} s); fitted as {len(parts)} pieces, as replay restarts there"
        )
    return pieces, names, piece_rates, lines


def fit_takes_settings(name: str) -> bool:
    """True where detector ``name``'s ``fit`` depends on its settings (it takes them)."""
    return "settings" in inspect.signature(REGISTRY[name].fit).parameters


def _fit(name: str, data: CalibrationData, settings: dict[str, Any]) -> dict[str, Any]:
    """``REGISTRY[name].fit(data)``, given ``settings`` where its ``fit`` takes them."""
    fit = REGISTRY[name].fit
    if settings and fit_takes_settings(name):
        table: dict[str, Any] = fit(data, settings=settings)  # type: ignore[call-arg]
        return table
    return fit(data)


def chunk_rates(log: Mapping[Group, GroupChunk]) -> dict[Group, float]:
    """Each group's sample rate (Hz) from the sample times of its first messages, by the rule
    replay measures a log file with (:func:`mowerwatch.rates.rate_from_times`)."""
    out: dict[Group, float] = {}
    for group in RATE_SETTINGS.values():
        chunk = log.get(group)
        if chunk is None:
            continue
        hz = rate_from_times(chunk.t_ns[:RATE_PROBE_MESSAGES].tolist())
        if hz is not None:
            out[group] = hz
    return out


def common_rates(
    per_log: Sequence[Mapping[Group, float]], labels: Sequence[str]
) -> dict[Group, float]:
    """The rates all logs share (the first log's that has the group); CalibrationError when
    two logs differ by more than :data:`~mowerwatch.rates.RATE_MISMATCH`."""
    out: dict[Group, float] = {}
    first: dict[Group, str] = {}
    for label, rates in zip(labels, per_log, strict=False):
        for group, hz in rates.items():
            if group not in out:
                out[group], first[group] = float(hz), label
            elif rate_mismatch(float(hz), out[group]):
                raise CalibrationError(
                    f"the logs have different {group.value} rates ({first[group]}: "
                    f"{out[group]:g} Hz, {label}: {hz:g} Hz); calibrate on logs recorded at "
                    "one rate"
                )
    return out


def fitted_rates(cls: type[Detector], data: CalibrationData) -> dict[str, Any]:
    """The table keys that record the rates ``cls`` was fitted at (Hz, with units)."""
    out: dict[str, Any] = {}
    for key, hz in data.rate_settings(cls).items():
        out[FIT_RATE_KEYS[key]] = float(hz)
        out[f"{FIT_RATE_KEYS[key]}_unit"] = "Hz"
    return out


def carried_inputs(logs: Sequence[Mapping[Group, GroupChunk]]) -> dict[Group, set[str]]:
    """Per group, the fields with at least one finite value in at least one log."""
    out: dict[Group, set[str]] = {}
    for log in logs:
        for group, chunk in log.items():
            if not len(chunk):
                continue
            values = chunk.values
            out.setdefault(group, set()).update(
                f for i, f in enumerate(GROUP_FIELDS[group]) if np.isfinite(values[:, i]).any()
            )
    return out


def calibrate(
    paths: Sequence[Path],
    profile: str | None = None,
    mass_kg: float | None = None,
    *,
    detectors: Sequence[str] | None = None,
    strict: bool = True,
    time_range_s: tuple[float | None, float | None] | None = None,
    settings: Mapping[str, Mapping[str, Any]] | None = None,
) -> dict[str, dict[str, Any]]:
    """Read fault-free logs (each only in ``time_range_s``: seconds after its first message,
    either end None: open) and fit every calibratable detector (with ``settings``, as
    :func:`calibrate_logs` takes them).

    Returns the whole ``mower.toml`` content: ``[meta]`` (tool version, inputs and their
    sha256, mass if given, and without ``strict`` ``not_calibrated``: one ``"name: reason"``
    per detector that could not be fitted), ``[imu_mount]``, the mower's geometry as far as
    the logs show it (``[mower]``: the estimates kept; ``[mower_fit]``: every estimate with
    its standard error and source, see :mod:`mowerwatch.geometry_fit`), plus one table per
    fitted detector, fitted with that geometry.
    """
    from mowerwatch.engine.replay import file_sha256

    paths = [Path(p) for p in paths]
    read = [_read(p, profile, time_range_s) for p in paths]
    logs, names, piece_rates, split_lines = split_logs_at_gaps(
        [log for log, _, _ in read], [p.name for p in paths], [r for _, r, _ in read]
    )
    not_fitted: dict[str, str] = {}
    mount_table, logs = _mount(logs, not_fitted)
    geo = fit_geometry(logs, read[0][2])
    tables = calibrate_logs(
        logs,
        names=names,
        mass_kg=mass_kg,
        detectors=detectors,
        strict=strict,
        not_fitted=not_fitted,
        geometry=geo.geometry,
        rates=piece_rates,
        settings=settings,
    )
    meta: dict[str, Any] = {
        "tool": "mowerwatch",
        "tool_version": __version__,
        "inputs": [str(p) for p in paths],
        "input_sha256": [file_sha256(p) for p in paths],
        "profile": profile or "",
    }
    for key, t in zip(("start_s", "end_s"), time_range_s or (None, None), strict=True):
        if t is not None:  # the part of each log fitted on, s after its first message
            meta[key] = float(t)
    if mass_kg is not None:
        meta["mass_kg"] = float(mass_kg)
    if split_lines:
        meta["split_at_gaps"] = split_lines
    rates = common_rates([r for _, r, _ in read], [p.name for p in paths])
    meta["sample_rates_hz"] = {g.value: hz for g, hz in rates.items()}
    if not strict:
        meta["not_calibrated"] = [f"{n}: {why}" for n, why in not_fitted.items()]
    mount = {MOUNT_TABLE: mount_table} if mount_table else {}
    mower = {MOWER_TABLE: geo.mower_table()} if geo.mower_table() else {}
    return {META_TABLE: meta, **mount, **mower, MOWER_FIT_TABLE: geo.fit_table(), **tables}


def _mount(
    logs: list[dict[Group, GroupChunk]], not_fitted: dict[str, str]
) -> tuple[dict[str, Any] | None, list[dict[Group, GroupChunk]]]:
    """The ``[imu_mount]`` table, and the logs the detectors are then fitted on (rotated into
    the body frame when the table says ``apply``; see :mod:`mowerwatch.sources.mounting`)."""
    try:
        table = fit_mount(logs)
    except ValueError as err:
        not_fitted[MOUNT_TABLE] = str(err)
        return None, logs
    if table["apply"]:
        logs = mount_logs(logs, Mount.from_table(table))
    return table, logs


def write_calibration(path: Path, doc: Mapping[str, Mapping[str, Any]]) -> None:
    """Write a calibration document (from :func:`calibrate`) as TOML."""
    write_config(Path(path), doc)
