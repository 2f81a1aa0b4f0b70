"""``mower.toml``: the calibration file of one mower (read with tomllib, written here).

Layout: a ``[meta]`` table (tool, tool_version, inputs, input_sha256, mass_kg if given), an
optional ``[mower]`` table (the geometry: ``wheel_radius_m``, ``track_width_m``,
``imu_offset_x_m`` / ``_y_m`` / ``_z_m``; it overrides the topic profile's; ``calibrate``
writes there what it could estimate, with the standard errors in ``[mower_fit]``) and one
table per detector, named by the detector's registry name. A detector table holds what its ``fit``
returned (each parameter ``p`` with ``p_unit`` and, where meaningful, ``p_stderr``, plus fit
quality: ``n_samples``, ``residual_sigma``...) and any of the detector's settings (every field
of its settings dataclass, see docs/detectors.md), e.g.:

- ``threshold_scale`` (float > 0, default 1.0): factor on every threshold of the detector's
  residual evaluation, as tuned by ``mowerwatch evaluate --far-per-hour X --write-config``.
- ``evaluation`` (``"gaussian"`` or ``"cusum"``) and ``alpha`` (0 < alpha < 1; left out: from
  ``false_alarms_per_hour``): the residual evaluation the scale was tuned with, so that
  ``replay --config`` runs the same.

``replay --config mower.toml`` passes the settings to the detector's constructor and the rest
as ``calibration=`` (see :func:`split_detector_table`); an unknown key is refused with the
list of the known settings.

Example::

    [meta]
    tool = "mowerwatch"
    tool_version = "0.1.0"
    inputs = ["fault_free.bag"]
    input_sha256 = ["3f1c..."]

    [pitch_current_static]
    a = 0.01312
    a_unit = "A/N"
    a_stderr = 0.00011
    threshold_scale = 1.42
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from mowerwatch.errors import ConfigError

META_TABLE = "meta"
MOWER_TABLE = "mower"
"""Table of the mower's geometry (see :class:`~mowerwatch.detectors.common.MowerGeometry`)."""
MOWER_FIT_TABLE = "mower_fit"
"""How ``calibrate`` fitted ``[mower]``: each estimate's value, ``_stderr`` and ``_source``
(see :mod:`mowerwatch.geometry_fit`); read by nobody on replay, kept for the record."""
IMU_MOUNT_TABLE = "imu_mount"
"""Table of the IMU mounting (:data:`mowerwatch.sources.mounting.MOUNT_TABLE`; named here so
that reading a config does not import the mounting code)."""
LIMITS_TABLE = "limits"
"""Table of per-field magnitude limits that override :data:`mowerwatch.signals.SAMPLE_LIMITS`
(e.g. ``accel_x_m_s2 = 78.5`` for an 8 g accelerometer)."""
RESERVED_TABLES: tuple[str, ...] = (
    META_TABLE,
    MOWER_TABLE,
    MOWER_FIT_TABLE,
    IMU_MOUNT_TABLE,
    LIMITS_TABLE,
)
"""Tables of a ``mower.toml`` that are not detector tables."""
_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(name: str) -> str:
    return name if _BARE_KEY.match(name) else json.dumps(name)


def _value(v: Any, where: str) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string: JSON escapes are valid TOML escapes
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x, where) for x in v) + "]"
    raise ConfigError(f"cannot write {where}: {type(v).__name__} is not a TOML scalar or list")


def dumps_toml(tables: Mapping[str, Mapping[str, Any]]) -> str:
    """TOML text of ``{table: {key: value}}`` with scalar or list values (one level of
    tables; a nested mapping value becomes a ``[table.key]`` sub-table)."""
    lines: list[str] = []

    def emit(header: str, body: Mapping[str, Any]) -> None:
        subs = {k: v for k, v in body.items() if isinstance(v, Mapping)}
        if lines:
            lines.append("")
        lines.append(f"[{header}]")
        for k, v in body.items():
            if k not in subs:
                lines.append(f"{_key(k)} = {_value(v, f'{header}.{k}')}")
        for k, v in subs.items():
            emit(f"{header}.{_key(k)}", v)

    for name, body in tables.items():
        emit(_key(name), body)
    return "\n".join(lines) + "\n"


def write_config(path: Path, tables: Mapping[str, Mapping[str, Any]]) -> None:
    """Write ``tables`` to ``path`` as TOML (read back with :func:`load_config`)."""
    from mowerwatch.outputs import atomic_write_text

    atomic_write_text(path, dumps_toml(tables))  # whole or not at all: the old file survives


def load_config(path: Path) -> dict[str, dict[str, Any]]:
    """Read a ``mower.toml``: table name -> table. Raises ConfigError when the file is
    missing, not TOML, or holds a non-table at top level."""
    try:
        with Path(path).open("rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError as err:
        raise ConfigError(f"config file {path} not found") from err
    except OSError as err:
        raise ConfigError(f"cannot read config file {path}: {err.strerror or err}") from err
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"config file {path} is not valid TOML: {err}") from err
    except UnicodeDecodeError as err:  # binary, UTF-16, Latin-1: TOML is UTF-8
        raise ConfigError(
            f"config file {path} is not UTF-8 text (TOML must be UTF-8; byte {err.start} "
            f"is 0x{err.object[err.start]:02x})"
        ) from err
    bad = [k for k, v in doc.items() if not isinstance(v, dict)]
    if bad:
        raise ConfigError(
            f"config file {path}: top-level key(s) {', '.join(bad)} must be tables "
            "([meta] or one [detector] table each)"
        )
    return doc


def parse_setting(item: str) -> tuple[str, str, Any]:
    """``DETECTOR.KEY=VALUE`` (VALUE read as a TOML value, else kept as text) as (detector,
    key, value), checked against the detector's settings; ConfigError (one line) for a
    malformed item, an unknown detector or key, or a value the setting does not allow."""
    target, sep, text = item.partition("=")
    name, dot, key = target.strip().partition(".")
    name, key = name.strip(), key.strip()
    if not (sep and dot and name and key):
        raise ConfigError(f"--set {item!r}: expected DETECTOR.KEY=VALUE")
    try:
        value = tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = text.strip()
    _, settings = split_detector_table({key: value}, name)
    if key not in settings:
        raise ConfigError(f"--set {item!r}: {key} is a calibration parameter, not a setting")
    return name, key, value


def split_detector_table(
    table: Mapping[str, Any] | None, name: str
) -> tuple[dict[str, Any] | None, dict[str, Any]]:
    """A detector table as (calibration, settings).

    Settings are the keys of the detector's settings dataclass (validated here: a bad value
    raises ConfigError naming the detector, the key and what is allowed); calibration is
    what the detector's ``fit`` writes (None when nothing is left). Any other key raises
    ConfigError listing the known settings. ``name`` is the detector's registry name.
    """
    from mowerwatch.detectors import REGISTRY

    cls = REGISTRY.get(name)
    if cls is None:
        raise ConfigError(f"unknown detector {name}; known: {', '.join(sorted(REGISTRY))}")
    if table is None:
        return None, {}
    known = cls.settings_type.names()
    renamed = cls.settings_type.renamed
    settings = {k: v for k, v in table.items() if k in known or k in renamed}
    cal = {k: v for k, v in table.items() if k not in known and cls.is_calibration_key(k)}
    unknown = [k for k in table if k not in settings and k not in cal]
    if unknown:
        raise ConfigError(
            f"[{name}] unknown key {', '.join(unknown)}; known settings: {', '.join(known)} "
            "(plus the calibration parameters `mowerwatch calibrate` writes)"
        )
    cls.settings_type.build(name, settings)  # validate now, with the table's name
    return (cal or None), settings


def geometry_table(config: Mapping[str, Any] | None) -> dict[str, Any]:
    """The ``[mower]`` table (the mower's geometry), empty when the config has none."""
    table = (config or {}).get(MOWER_TABLE)
    return dict(table) if isinstance(table, Mapping) else {}


def detector_table(config: Mapping[str, Any] | None, name: str) -> dict[str, Any] | None:
    """A detector's calibration table, or None when the config has none."""
    if not config:
        return None
    table = config.get(name)
    return dict(table) if isinstance(table, Mapping) else None


def sample_limits(config: Mapping[str, Any] | None) -> dict[str, float]:
    """The sample limits in force: :data:`~mowerwatch.signals.SAMPLE_LIMITS` with the
    config's ``[limits]`` table over it. ConfigError for an unknown field or a value that is
    not a positive number."""
    from mowerwatch.signals import SAMPLE_LIMITS

    table = dict((config or {}).get(LIMITS_TABLE, {}) or {})
    unknown = sorted(set(table) - set(SAMPLE_LIMITS))
    if unknown:
        raise ConfigError(
            f"[{LIMITS_TABLE}] unknown field {', '.join(unknown)}; known: "
            f"{', '.join(SAMPLE_LIMITS)}"
        )
    out = dict(SAMPLE_LIMITS)
    for key, value in table.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
            raise ConfigError(f"[{LIMITS_TABLE}] {key} = {value!r}: must be a number > 0")
        out[key] = float(value)
    return out
