"""Shared parts of the detector contract: settings dataclasses and the mower's geometry.

Every detector declares its settings once, as a frozen, keyword-only dataclass derived from
:class:`Settings` and built from the shared parts below (:class:`ResidualTest`,
:class:`Labels`, :class:`Settle`). Each field is declared with :func:`setting`: its default,
its unit and what is allowed (range, choices). :meth:`Settings.__post_init__` validates every
field once (type, finite, in range, in choices) and raises :class:`SettingsError` naming the
detector, the key and what is allowed; :meth:`Settings.build` refuses unknown keys with the
list of known ones. A settings object round-trips through TOML and the report:
``Settings.build(name, s.to_dict()) == s``.

One meaning per name across detectors:

* ``alpha``: the per-sample two-sided false-alarm probability of the Gaussian test, in
  (0, 1); None (the default, not written to TOML) derives it from ``false_alarms_per_hour``
  at the detector's sample rate. The CUSUM ignores it.
* ``imu_rate_hz`` / ``wheel_rate_hz``: the sample rate of the IMU / wheel stream that turns
  ``false_alarms_per_hour`` into a per-sample budget and windows in seconds into samples
  (formerly also called ``nominal_rate_hz`` and ``sample_rate_hz``). Left out of the
  detector's table, the engine sets it to the rate the log has (rule in
  :mod:`mowerwatch.rates`); the defaults (180 / 18 Hz) are the simulated reference mower's.
* Windows and durations are in seconds (``_s``), never in samples: a detector turns them
  into samples at its rate in force.
* ``settle_s``: the time after a change of the drive command before a segment counts.
* ``label_window_s`` / ``label_tilt_deg``: the attitude change used to label an alarm.
* ``in_combined`` (every detector, :class:`Settings` itself): whether the detector's alarms
  count in the combined decision; left out, the detector class's own default
  (:attr:`~mowerwatch.detectors.base.Detector.in_combined`).
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Self

from mowerwatch.errors import ConfigError
from mowerwatch.rates import RATE_SETTINGS
from mowerwatch.signals import TRACK_WIDTH_M, WHEEL_RADIUS_M

SettingValue = float | int | str | bool
"""A plain TOML / JSON scalar, the type of every setting value."""

EVALUATIONS: tuple[str, ...] = ("gaussian", "cusum")
"""Names accepted by a detector's ``evaluation`` setting."""


class SettingsError(ConfigError, ValueError):
    """A detector setting is unknown, of the wrong type or out of its allowed range."""


def setting(
    default: SettingValue | None,
    unit: str = "",
    *,
    kind: type | None = None,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    choices: tuple[str, ...] | None = None,
    doc: str = "",
) -> Any:
    """A settings field: default, unit (``"1"`` dimensionless, ``""`` none), the Python type
    (``kind``; from the default unless it is None) and the allowed range or choices."""
    value_kind = kind if kind is not None else type(default)
    meta = {
        "unit": unit,
        "kind": value_kind,
        "gt": gt,
        "ge": ge,
        "lt": lt,
        "le": le,
        "choices": choices,
        "doc": doc,
    }
    return field(default=default, metadata=meta)


def _allowed(meta: Mapping[str, Any], optional: bool) -> str:
    """Human text of what a field allows."""
    if meta["choices"]:
        text = "one of " + ", ".join(repr(c) for c in meta["choices"])
    else:
        kind = meta["kind"]
        noun = {float: "a finite number", int: "an integer", bool: "true or false"}.get(
            kind, "a string"
        )
        bounds = [
            f"{op} {meta[key]:g}"
            for key, op in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<="))
            if meta[key] is not None
        ]
        text = noun + (" " + " and ".join(bounds) if bounds else "")
    return text + (" (or left out)" if optional else "")


@dataclass(frozen=True, kw_only=True)
class Settings:
    """Base of every detector's settings (see the module docstring)."""

    detector: ClassVar[str] = "detector"
    """Registry name of the detector these settings belong to (for error messages)."""
    renamed: ClassVar[Mapping[str, str]] = {}
    """Former keys -> what to write instead (a clear error, not "unknown setting")."""

    in_combined: bool | None = setting(
        None,
        kind=bool,
        doc="whether the detector's alarms count in the combined decision; None (left out): "
        "the detector class's default",
    )

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            meta = f.metadata
            optional = f.default is None
            if value is None and optional:
                continue
            checked = self._checked(f.name, value, meta, optional)
            if checked is not value:
                object.__setattr__(self, f.name, checked)
        self.check()

    def _checked(self, key: str, value: Any, meta: Mapping[str, Any], optional: bool) -> Any:
        kind = meta["kind"]
        ok = True
        if kind is bool:
            ok = isinstance(value, bool)
        elif kind is int:
            ok = isinstance(value, int) and not isinstance(value, bool)
        elif kind is float:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            if ok:
                value = float(value) if not isinstance(value, float) else value
                ok = math.isfinite(value)
        elif kind is str:
            ok = isinstance(value, str)
        if ok and meta["choices"] is not None:
            ok = value in meta["choices"]
        if ok and kind in (int, float):
            gt, ge, lt, le = meta["gt"], meta["ge"], meta["lt"], meta["le"]
            ok = (
                (gt is None or value > gt)
                and (ge is None or value >= ge)
                and (lt is None or value < lt)
                and (le is None or value <= le)
            )
        if not ok:
            raise SettingsError(
                f"[{self.detector}] {key} = {value!r} is not allowed: must be "
                f"{_allowed(meta, optional)}"
            )
        return value

    def check(self) -> None:
        """Checks across fields (raise :meth:`error`); none by default."""

    def error(self, message: str) -> SettingsError:
        """A SettingsError naming the detector."""
        return SettingsError(f"[{self.detector}] {message}")

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """Every setting's key, in declaration order."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def units(cls) -> dict[str, str]:
        """Unit of every setting that has one."""
        return {f.name: f.metadata["unit"] for f in dataclasses.fields(cls) if f.metadata["unit"]}

    @classmethod
    def build(cls, detector: str, values: Mapping[str, Any]) -> Self:
        """Settings from a mapping (a ``mower.toml`` table's settings, keyword arguments);
        unknown keys raise SettingsError listing the known ones."""
        known = cls.names()
        for old, hint in cls.renamed.items():
            if old in values:
                raise SettingsError(
                    f"[{detector}] {old} = {values[old]!r} is no longer a setting: {hint}"
                )
        unknown = sorted(k for k in values if k not in known)
        if unknown:
            raise SettingsError(
                f"[{detector}] unknown setting {', '.join(unknown)}; known: {', '.join(known)}"
            )
        return cls(**values)

    def to_dict(self) -> dict[str, SettingValue]:
        """Every setting with a value (None, "derived", is left out): TOML- and JSON-ready."""
        out: dict[str, SettingValue] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is not None:
                out[f.name] = value
        return out


@dataclass(frozen=True, kw_only=True)
class ResidualTest(Settings):
    """How a residual is evaluated (:mod:`mowerwatch.detectors.evaluation`)."""

    evaluation: str = setting("gaussian", choices=EVALUATIONS)
    alpha: float | None = setting(None, "1", kind=float, gt=0.0, lt=1.0)
    false_alarms_per_hour: float = setting(0.1, "1/h", gt=0.0)
    threshold_scale: float = setting(1.0, "1", gt=0.0)


@dataclass(frozen=True, kw_only=True)
class Labels(Settings):
    """Alarm labelling from the attitude change over the last ``label_window_s``."""

    label_window_s: float = setting(0.5, "s", gt=0.0)
    label_tilt_deg: float = setting(2.0, "deg", ge=0.0)


@dataclass(frozen=True, kw_only=True)
class Settle(Settings):
    """Time after the drive command changed before a segment counts."""

    settle_s: float = setting(1.0, "s", ge=0.0)


@dataclass(frozen=True, kw_only=True)
class MowerGeometry:
    """The mower's geometry, from one place (``[mower]`` in ``mower.toml``, else the topic
    profile, else the thesis mower): drive wheel radius (m), distance between the drive
    wheels (m), and the IMU's position relative to the middle of the rear (drive) axle in
    body axes (m, REP-103: x forward, y left, z up; ``odometry`` and ``odometry_kf`` move
    the IMU's accelerations to the axle by it, :class:`mowerwatch.geometry.LeverArm`; the
    other detectors assume the IMU on the axle)."""

    wheel_radius_m: float = WHEEL_RADIUS_M
    track_width_m: float = TRACK_WIDTH_M
    imu_offset_x_m: float = 0.0
    imu_offset_y_m: float = 0.0
    imu_offset_z_m: float = 0.0

    TABLE: ClassVar[str] = "mower"
    """Name of the ``mower.toml`` table that holds it."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise SettingsError(f"[{self.TABLE}] {f.name} = {v!r} must be a finite number")
            object.__setattr__(self, f.name, float(v))
        for key in ("wheel_radius_m", "track_width_m"):
            if not getattr(self, key) > 0:
                raise SettingsError(f"[{self.TABLE}] {key} = {getattr(self, key)!r} must be > 0")

    @classmethod
    def from_table(cls, table: Mapping[str, Any], base: MowerGeometry | None = None) -> Self:
        """Geometry from a ``[mower]`` table (keys as the fields), the missing keys from
        ``base``; unknown keys raise SettingsError listing the known ones."""
        known = tuple(f.name for f in dataclasses.fields(cls))
        unknown = sorted(k for k in table if k not in known)
        if unknown:
            raise SettingsError(
                f"[{cls.TABLE}] unknown key {', '.join(unknown)}; known: {', '.join(known)}"
            )
        start = dataclasses.asdict(base) if base is not None else {}
        return cls(**{**start, **table})

    def to_dict(self) -> dict[str, SettingValue]:
        """Every field, m."""
        return {k: float(v) for k, v in dataclasses.asdict(self).items()}

    def units(self) -> dict[str, str]:
        """Unit of every field."""
        return dict.fromkeys(self.to_dict(), "m")


COMMON_SETTINGS: tuple[str, ...] = ("in_combined",)
"""Settings every detector has (declared on :class:`Settings` itself); the reference lists
them once, not per detector."""


def settings_markdown(settings_type: type[Settings]) -> str:
    """A markdown table of every setting of ``settings_type``: key, default, unit, allowed
    (docs/detectors.md holds one per detector, checked by the tests)."""
    lines = ["| setting | default | unit | allowed |", "|---|---|---|---|"]
    for f in dataclasses.fields(settings_type):
        if f.name in COMMON_SETTINGS:
            continue  # one row for every detector (scripts/settings_reference.py)
        meta = f.metadata
        default = "derived" if f.default is None else f"`{f.default!r}`".replace("'", '"')
        if isinstance(f.default, bool):
            default = f"`{str(f.default).lower()}`"
        if f.name in RATE_SETTINGS:
            default = f"the log's (else {default})"
        lines.append(
            f"| `{f.name}` | {default} | {meta['unit'] or '-'} | "
            f"{_allowed(meta, f.default is None)} |"
        )
    return "\n".join(lines) + "\n"


def param(default: Any, unit: str = "", *, kind: type = float, required: bool = False) -> Any:
    """A calibration field: uncalibrated default, unit, Python type (float, int, or tuple of
    floats), and whether a calibration table must hold it."""
    meta = {"unit": unit, "kind": kind, "required": required}
    if isinstance(default, (list, dict)):
        raise TypeError("use a tuple default")
    return field(default=default, metadata=meta)


@dataclass(frozen=True, kw_only=True)
class Calibration:
    """Base of every detector's calibration: the parameters its constructor reads from its
    ``mower.toml`` table (what its ``fit`` wrote), one field each, defaulting to the
    uncalibrated value. :meth:`from_table` reads a table (type-checked: a non-number raises
    ConfigError naming the detector and the key), keeping every other key (units, standard
    errors, fit quality) in ``extra``; :meth:`to_table` writes it back, so that
    ``from_table(t).to_table() == t`` for a table ``fit`` wrote."""

    detector: ClassVar[str] = "detector"
    extra: Mapping[str, Any] = field(default_factory=dict)
    """Every key of the table that is not a parameter, as read."""
    given: frozenset[str] = frozenset()
    """Parameters the table held (the others are the uncalibrated defaults)."""

    @classmethod
    def params(cls) -> tuple[dataclasses.Field[Any], ...]:
        """The parameter fields (all but ``extra`` and ``given``)."""
        return tuple(f for f in dataclasses.fields(cls) if f.name not in ("extra", "given"))

    @classmethod
    def _coerce(cls, key: str, value: Any, kind: type) -> Any:
        try:
            if isinstance(value, bool):
                raise TypeError("a boolean")
            if kind is tuple:
                return tuple(float(v) for v in value)
            if kind is int:
                if float(value) != int(value):
                    raise ValueError("not an integer")
                return int(value)
            if kind is str:
                return str(value)
            return float(value)
        except (TypeError, ValueError) as err:
            raise ConfigError(
                f"[{cls.detector}] calibration {key} = {value!r} is not a "
                f"{'list of numbers' if kind is tuple else kind.__name__}"
            ) from err

    @classmethod
    def parse(cls, table: Mapping[str, Any]) -> dict[str, Any]:
        """Field values read from ``table`` (only the keys it holds), for :meth:`from_table`."""
        values: dict[str, Any] = {}
        for f in cls.params():
            if f.name in table:
                values[f.name] = cls._coerce(f.name, table[f.name], f.metadata["kind"])
            elif f.metadata["required"]:
                raise ConfigError(f"[{cls.detector}] calibration table lacks {f.name!r}")
        return values

    @classmethod
    def from_table(cls, table: Mapping[str, Any] | None) -> Self:
        """A calibration from a detector table; None gives the uncalibrated defaults."""
        if table is None:
            return cls()
        values = cls.parse(table)
        extra = {k: v for k, v in table.items() if k not in cls.param_keys()}
        return cls(**values, extra=extra, given=frozenset(values))

    @classmethod
    def param_keys(cls) -> frozenset[str]:
        """Table keys the parameter fields are read from."""
        return frozenset(f.name for f in cls.params())

    def to_table(self) -> dict[str, Any]:
        """The TOML table: the parameters the table held, then ``extra``."""
        out: dict[str, Any] = {}
        for f in self.params():
            value = getattr(self, f.name)
            if f.name in self.given and value is not None:
                out[f.name] = list(value) if isinstance(value, tuple) else value
        out.update(self.extra)
        return out


@dataclass(frozen=True, kw_only=True)
class KeyedCalibration(Calibration):
    """A calibration that also holds a family of numbers whose keys follow a pattern (one per
    channel, mode or window: ``gyro_x_sigma``, ``vx_driving_peak``, ``left_w10_sigma_ln``),
    in ``keyed`` (key -> value, the table's own keys)."""

    keyed_pattern: ClassVar[str] = ""
    """Regular expression a key of ``keyed`` matches in full."""
    keyed: Mapping[str, float] = field(default_factory=dict)

    @classmethod
    def params(cls) -> tuple[dataclasses.Field[Any], ...]:
        return tuple(f for f in super().params() if f.name != "keyed")

    @classmethod
    def from_table(cls, table: Mapping[str, Any] | None) -> Self:
        if table is None:
            return cls()
        values = cls.parse(table)
        keyed = {
            k: cls._coerce(k, v, float)
            for k, v in table.items()
            if re.fullmatch(cls.keyed_pattern, k) is not None
        }
        extra = {k: v for k, v in table.items() if k not in cls.param_keys() and k not in keyed}
        return cls(**values, keyed=keyed, extra=extra, given=frozenset(values))

    def to_table(self) -> dict[str, Any]:
        out = super().to_table()
        return {**dict(self.keyed), **out}

    def value(self, key: str, default: float) -> float:
        """``keyed[key]``, or ``default`` when the table did not hold it."""
        return float(self.keyed.get(key, default))
