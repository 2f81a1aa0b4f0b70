"""``mower.toml``: the calibration file of one mower (read with tomllib, written here).

Layout: a ``[meta]`` table (tool, tool_version, inputs, input_sha256, mass_kg if given) and
one table per detector, named by the detector's registry name, holding what its ``fit``
returned: each parameter ``p`` with ``p_unit`` and, where meaningful, ``p_stderr``, plus fit
quality (``n_samples``, ``residual_sigma``...). ``replay --config mower.toml`` hands each
detector its own table as ``calibration=``, except the setting keys of :data:`SETTING_KEYS`,
which are passed as constructor settings (see :func:`split_detector_table`):

- ``threshold_scale`` (float > 0, default 1.0): factor on every threshold of the detector's
  residual evaluation, as tuned by ``mowerwatch evaluate --far-per-hour X --write-config``.
- ``evaluation`` (``"gaussian"`` or ``"cusum"``) and ``alpha`` (0 < alpha < 1): the residual
  evaluation the scale was tuned with (``evaluate --alpha A --write-config`` writes
  ``evaluation = "gaussian"`` and ``alpha = A``), so that ``replay --config`` runs the same.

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
SETTING_KEYS: tuple[str, ...] = ("threshold_scale", "evaluation", "alpha")
"""Keys of a detector table that are constructor settings, not calibration results."""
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
    text = dumps_toml(tables)
    try:
        path.write_text(text, encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"cannot write {path}: {err.strerror or err}") from err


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
    bad = [k for k, v in doc.items() if not isinstance(v, dict)]
    if bad:
        raise ConfigError(
            f"config file {path}: top-level key(s) {', '.join(bad)} must be tables "
            "([meta] or one [detector] table each)"
        )
    return doc


def split_detector_table(
    table: Mapping[str, Any] | None, name: str = "detector"
) -> tuple[dict[str, Any] | None, dict[str, Any]]:
    """A detector table as (calibration, settings): the :data:`SETTING_KEYS` taken out and
    validated (``threshold_scale`` a finite number > 0, else ConfigError naming ``name``);
    calibration is None when nothing else is left."""
    if table is None:
        return None, {}
    cal = {k: v for k, v in table.items() if k not in SETTING_KEYS}
    settings: dict[str, Any] = {}
    if "evaluation" in table:
        if table["evaluation"] not in ("gaussian", "cusum"):
            raise ConfigError(
                f'[{name}] evaluation = {table["evaluation"]!r} must be "gaussian" or "cusum"'
            )
        settings["evaluation"] = str(table["evaluation"])
    if "alpha" in table:
        a = table["alpha"]
        if isinstance(a, bool) or not isinstance(a, (int, float)) or not 0 < a < 1:
            raise ConfigError(f"[{name}] alpha = {a!r} must be a number in (0, 1)")
        settings["alpha"] = float(a)
    if "threshold_scale" in table:
        v = table["threshold_scale"]
        if (
            isinstance(v, bool)
            or not isinstance(v, (int, float))
            or not (math.isfinite(v) and v > 0)
        ):
            raise ConfigError(f"[{name}] threshold_scale = {v!r} must be a number > 0")
        settings["threshold_scale"] = float(v)
    return (cal or None), settings


def detector_table(config: Mapping[str, Any] | None, name: str) -> dict[str, Any] | None:
    """A detector's calibration table, or None when the config has none."""
    if not config:
        return None
    table = config.get(name)
    return dict(table) if isinstance(table, Mapping) else None
