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

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

import numpy as np

from mowerwatch.signals import Batch, BoolArray, F64Array, Group, I8Array, I64Array

SettingValue = float | int | str | bool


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


class Detector(ABC):
    """Base class of every detector.

    Class attributes:
    ``name``: registry key and entity path segment (snake_case).
    ``title``: one line for humans (shown in the recording and the report).
    ``requires``: group -> fields the detector needs; missing ones make the engine skip it
    with one line naming the missing input.
    ``thesis_ref``: where the method comes from (e.g. "Norin 2017 §4.2.1").
    ``in_combined``: whether its alarms count in the combined decision (``/alarms`` and the
    report's top-level ``alarms``). A method kept only for comparison (the thesis's plain
    integrator, which drifts) sets it False; its own alarms are still logged and reported.

    Constructor takes keyword settings only (validated, stored as public attributes) and
    an optional calibration mapping (the detector's own table of a ``mower.toml``).
    """

    name: ClassVar[str]
    title: ClassVar[str]
    requires: ClassVar[dict[Group, tuple[str, ...]]]
    thesis_ref: ClassVar[str] = ""
    in_combined: ClassVar[bool] = True

    @abstractmethod
    def settings(self) -> dict[str, SettingValue]:
        """Every setting and calibrated parameter in force, for recording properties."""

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


def check_choice(name: str, value: Any, allowed: tuple[Any, ...]) -> None:
    """Raise ValueError listing what is allowed when ``value`` is not one of ``allowed``."""
    if value not in allowed:
        raise ValueError(f"{name}={value!r} is not allowed; choose one of {allowed}")


@dataclass(frozen=True)
class CalibrationData:
    """Fault-free data of one mower for :meth:`Detector.fit`.

    ``logs``: one entry per input log, each group's full, time-ordered chunk (a log's clock
    is its own; never concatenate times across logs). ``mass_kg``: the mower's mass if the
    user gave it, else None (detectors that need it fit ``a*m`` jointly or use a default).
    """

    logs: list[dict[Group, Any]]
    mass_kg: float | None = None


# Calibration contract (every detector that can be calibrated):
#   @classmethod
#   def fit(cls, data: CalibrationData) -> dict[str, Any]
# returns the detector's table for mower.toml: plain TOML values; each fitted parameter
# ``p`` is stored with ``p_unit`` (str), and where meaningful ``p_stderr``; plus fit
# quality (``n_samples``, ``residual_sigma``...). Raise CalibrationError naming what is
# missing when the data have no usable segment. The constructor accepts that same table
# as ``calibration=`` (keyword) and falls back to documented defaults when it is None.
