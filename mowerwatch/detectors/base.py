"""The one detector interface.

A detector is an online, causal residual generator plus residual evaluation. The engine
calls :meth:`Detector.update` once per :class:`~mowerwatch.signals.Batch`, in time order;
the detector keeps its own state between calls and must give identical output however the
log is cut into batches (tested for every registered detector). ``reset`` restores the
state right after ``__init__``.

Adding a detector = one new module in ``mowerwatch/detectors/`` that subclasses
:class:`Detector` and decorates it with :func:`register`, plus its import in
``mowerwatch/detectors/__init__.py``.
"""

from __future__ import annotations

import re
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Self, TypeVar

import numpy as np

from mowerwatch.detectors.common import Calibration, MowerGeometry, Settings, SettingValue
from mowerwatch.rates import DEFAULT_RATES_HZ, FIT_RATE_KEYS, RATE_SETTINGS, SampleRate

__all__ = [
    "REGISTRY",
    "CalibrationData",
    "Detector",
    "DetectorOutput",
    "SettingValue",
    "register",
]
from mowerwatch.signals import Batch, BoolArray, F64Array, Group, I8Array, I64Array


@dataclass(frozen=True)
class DetectorOutput:
    """What a detector produced for one batch, at its own evaluation instants.

    ``t_ns``: (n,) int64 evaluation times (log clock), increasing.
    ``residuals``: name -> (n,) float64, in the unit named by the key suffix (e.g.
    ``current_a``); NaN where the residual is not defined (e.g. not driving straight).
    ``statistics``: name -> (n,) float64 test statistic (dimensionless unless suffixed).
    ``thresholds``: name -> (n,) float64, same keys as ``statistics``; alarm when
    statistic > threshold.
    ``fault_code``: (n,) int8, 0 = no alarm, else index into
    :data:`~mowerwatch.signals.FAULT_CODES` (a level: lasts while the alarm holds).
    """

    t_ns: I64Array
    residuals: dict[str, F64Array] = field(default_factory=dict)
    statistics: dict[str, F64Array] = field(default_factory=dict)
    thresholds: dict[str, F64Array] = field(default_factory=dict)
    fault_code: I8Array = field(default_factory=lambda: np.empty(0, dtype=np.int8))

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @property
    def alarm(self) -> BoolArray:
        """Alarm level per evaluation instant."""
        return self.fault_code > 0

    @staticmethod
    def empty() -> DetectorOutput:
        """An output with no evaluation instants."""
        return DetectorOutput(t_ns=np.empty(0, dtype=np.int64))

    @staticmethod
    def concat(parts: list[DetectorOutput]) -> DetectorOutput:
        """Join outputs of consecutive batches (used by tests and the evaluator)."""
        parts = [p for p in parts if len(p)]
        if not parts:
            return DetectorOutput.empty()

        def cat(getter: Callable[[DetectorOutput], Mapping[str, F64Array]]) -> dict[str, F64Array]:
            keys = list(getter(parts[0]))
            return {k: np.concatenate([getter(p)[k] for p in parts]) for k in keys}

        return DetectorOutput(
            t_ns=np.concatenate([p.t_ns for p in parts]),
            residuals=cat(lambda p: p.residuals),
            statistics=cat(lambda p: p.statistics),
            thresholds=cat(lambda p: p.thresholds),
            fault_code=np.concatenate([p.fault_code for p in parts]).astype(np.int8),
        )


FIT_QUALITY_KEYS: tuple[str, ...] = (
    "n_samples",
    "n_segments",
    "residual_sigma",
    *FIT_RATE_KEYS.values(),
    *(f"{k}_unit" for k in FIT_RATE_KEYS.values()),
)
"""Fit-quality keys any calibration table may hold (with the rates it was fitted at, Hz)."""


class Detector(ABC):
    """Base class of every detector.

    Class attributes:
    ``name``: registry key and entity path segment (snake_case).
    ``title``: one line for humans (shown in the recording and the report).
    ``requires``: group -> fields the detector needs; missing ones make the engine skip it
    with one line naming the missing input.
    ``thesis_ref``: where the method comes from (e.g. "Norin 2017 §4.2.1").
    ``in_combined``: whether its alarms count in the combined decision (``/alarms`` and the
    report's top-level ``alarms``). The class value is the default; an instance takes its
    ``in_combined`` setting instead when given (``[<name>] in_combined = false`` in
    ``mower.toml``), so read it on the instance wherever a detector was built. A method kept
    only for comparison (the thesis's plain integrator, which drifts) defaults to False; its
    own alarms are still logged and reported.
    ``settings_type``: the detector's frozen, keyword-only settings dataclass (a
    :class:`~mowerwatch.detectors.common.Settings`), validated once when it is built.
    ``calibration_type``: its calibration dataclass (a
    :class:`~mowerwatch.detectors.common.Calibration`, read from and written to the
    detector's ``mower.toml`` table).
    ``warmup_s``: seconds of input the detector needs before its statistics are valid
    (bias windows, reference windows, filter start-up, window lengths), counted from the
    first sample it sees under default settings; a clip of a log should start at least
    this long before the moment of interest.

    The constructor takes the settings as keywords (every field of ``settings_type``, each
    also settable from a ``mower.toml`` detector table), the detector's calibration table
    (``calibration=``, what :meth:`fit` returned, as read from ``mower.toml``; None: the
    documented defaults) and the mower's geometry (``geometry=``; None: the thesis mower).
    """

    name: ClassVar[str]
    title: ClassVar[str]
    requires: ClassVar[dict[Group, tuple[str, ...]]]
    thesis_ref: ClassVar[str] = ""
    in_combined: bool = True
    """Whether its alarms count in the combined decision (class: the default; instance: the
    ``in_combined`` setting when given)."""
    settings_type: ClassVar[type[Settings]]
    calibration_type: ClassVar[type[Calibration]]
    config: Settings
    """The settings in force (each subclass narrows the type to its own dataclass)."""
    warmup_s: ClassVar[float]
    orders_in_samples: ClassVar[bool] = False
    """Whether the calibrated model counts in samples (ARX orders): its calibration holds only
    at the rate it was fitted at, and the engine refuses it at another rate."""
    calibration_keys: ClassVar[str] = ""
    """Regular expression of the calibration parameters :meth:`fit` writes (each may carry
    ``_unit``, ``_stderr`` or ``_source``), to tell them from settings and typos."""

    @classmethod
    def is_calibration_key(cls, key: str) -> bool:
        """Whether ``key`` of a ``mower.toml`` detector table is a calibration parameter."""
        if key in FIT_QUALITY_KEYS:
            return True
        pattern = f"(?:{cls.calibration_keys})(?:_unit|_stderr|_source)?"
        return bool(cls.calibration_keys) and re.fullmatch(pattern, key) is not None

    def __init__(
        self,
        *,
        calibration: Mapping[str, Any] | Calibration | None = None,
        geometry: MowerGeometry | None = None,
        **settings: Any,
    ) -> None:
        self.config = self.settings_type.build(self.name, settings)
        if self.config.in_combined is not None:
            self.in_combined = self.config.in_combined
        self.geometry = geometry if geometry is not None else MowerGeometry()
        if isinstance(calibration, Calibration):
            calibration = calibration.to_table()
        self.calibration: dict[str, Any] | None = None if calibration is None else dict(calibration)
        """The calibration table as given (read through ``calibration_type``)."""
        self.rates: dict[str, SampleRate] = {
            key: SampleRate(
                float(getattr(self.config, key)),
                "config" if key in settings else "default",
                "constructor argument" if key in settings else "simulated reference mower",
            )
            for key in RATE_SETTINGS
            if key in self.settings_type.names()
        }
        """Each rate setting's value and where it came from (set by
        :func:`mowerwatch.engine.setup.make_detectors` from the log's rates)."""
        self.rate_warnings: list[str] = []
        """Rates in force far from the ones the calibration was fitted at (one line each)."""

    @property
    def calibrated(self) -> bool:
        """Whether a calibration table was given."""
        return self.calibration is not None

    def run_warnings(self) -> list[str]:
        """Lines about the replay so far that the engine adds to its warnings at the end
        (e.g. time outside what the calibration covered); none by default."""
        return []

    def with_settings(self, **overrides: Any) -> Self:
        """A new detector of the same class, calibration and geometry, with ``overrides``
        replacing some settings (validated like the constructor's)."""
        values = {**self.config.to_dict(), **overrides}
        det = type(self)(calibration=self.calibration, geometry=self.geometry, **values)
        det.rates.update({k: r for k, r in self.rates.items() if k not in overrides})
        det.rate_warnings = list(self.rate_warnings)
        return det

    def settings(self) -> dict[str, SettingValue]:
        """Every setting, the geometry, and the calibrated or derived parameters in force
        (for the recording's properties and the report; settings with value None, i.e.
        "derived", are left out)."""
        out: dict[str, SettingValue] = dict(self.config.to_dict())
        out.update(self.geometry.to_dict())
        out["calibrated"] = self.calibrated
        out.update(self.derived())
        return out

    def setting_units(self) -> dict[str, str]:
        """Unit of every key of :meth:`settings` that has one (``"1"``: dimensionless)."""
        return {**self.settings_type.units(), **self.geometry.units()}

    def derived(self) -> dict[str, SettingValue]:
        """Calibrated or derived parameters in force (thresholds, sigmas...), unit in the
        key's suffix; none by default."""
        return {}

    @property
    @abstractmethod
    def residual_names(self) -> tuple[str, ...]:
        """Keys of :attr:`DetectorOutput.residuals` (unit in the suffix), in display order."""

    @property
    @abstractmethod
    def statistic_names(self) -> tuple[str, ...]:
        """Keys of :attr:`DetectorOutput.statistics` and ``thresholds``."""

    @classmethod
    @abstractmethod
    def fit(cls, data: CalibrationData) -> dict[str, Any]:
        """The detector's calibration table for ``mower.toml`` from fault-free data.

        Plain TOML values; each fitted parameter ``p`` with ``p_unit`` (str) and, where
        meaningful, ``p_stderr``; plus fit quality (``n_samples``, ``residual_sigma``...).
        Raises CalibrationError naming what is missing when the data have no usable
        segment. The constructor accepts the same table as ``calibration=``.
        """

    @abstractmethod
    def reset(self) -> None:
        """Forget all state learned from samples (calibration stays)."""

    @abstractmethod
    def update(self, batch: Batch) -> DetectorOutput:
        """Consume one batch (in time order) and return what was evaluated in it."""

    @property
    @abstractmethod
    def alarm(self) -> bool:
        """Current alarm level after the last update."""


D = TypeVar("D", bound=type[Detector])

REGISTRY: dict[str, type[Detector]] = {}
"""name -> detector class, filled by :func:`register`."""


def register(cls: D) -> D:
    """Class decorator: add a detector class to :data:`REGISTRY` under ``cls.name``."""
    if cls.name in REGISTRY:
        raise ValueError(f"detector name {cls.name!r} registered twice")
    REGISTRY[cls.name] = cls
    return cls


@dataclass(frozen=True)
class CalibrationData:
    """Fault-free data of one mower for :meth:`Detector.fit`.

    ``logs``: one entry per input log, each group's full, time-ordered chunk (a log's clock
    is its own; never concatenate times across logs). ``mass_kg``: the mower's mass if the
    user gave it, else None (detectors that need it fit ``a*m`` jointly or use a default).
    ``geometry``: the mower's geometry replay will use (``calibrate`` fits it first, see
    :mod:`mowerwatch.geometry_fit`); None: the defaults.
    """

    logs: list[dict[Group, Any]]
    mass_kg: float | None = None
    geometry: MowerGeometry | None = None
    rates_hz: Mapping[Group, float] = field(default_factory=dict)
    """The logs' sample rate per group, Hz (as measured from the logs); a group left out: the
    settings' default (the reference mower's)."""

    def rate_settings(self, cls: type[Detector]) -> dict[str, Any]:
        """The rate settings (``imu_rate_hz`` / ``wheel_rate_hz``) of ``cls`` at the logs'
        rates, for building the detector inside its ``fit``: ``cls(**data.rate_settings(cls))``."""
        known = cls.settings_type.names()
        return {
            key: float(self.rates_hz[group])
            for key, group in RATE_SETTINGS.items()
            if key in known and group in self.rates_hz
        }

    def rate_hz(self, group: Group) -> float:
        """The logs' rate of ``group``, Hz (else the reference mower's)."""
        return float(self.rates_hz.get(group, DEFAULT_RATES_HZ[group]))
