"""Collisions as a horizontal acceleration impulse (jerk), beyond the thesis.

Hitting an obstacle (or being hit) changes the body's horizontal velocity within a few
IMU samples; driving, turning, slopes and rough grass change it slowly. The residual is the
horizontal kinematic acceleration (specific force minus gravity from the attitude, Norin 2017
eq. 4.5, body x and y) after removing its mean over the preceding ``reference_s``, averaged
over the last ``impulse_s``::

    a_k      = f_xy,k - G * up_xy,k                                   (m/s^2, body x, y)
    h_k      = a_k - mean(a_{k-N_ref} .. a_{k-1})
    r_k      = | mean(h_{k-N_imp+1} .. h_k) |                         (m/s^2)

so ``r`` is the size of a sudden step or spike of acceleration in any horizontal direction,
whatever the turn, the slope or the speed. It is the same in turns and arcs as on straight
legs (no motion model, no segment rule). :meth:`ImpactDetector.fit` takes its fault-free
spread and largest value over the calibration logs; the Gaussian test's threshold is raised
until it clears ``tail_margin`` times that peak (``evaluation = "cusum"`` runs Page's test
on the same standardised residual instead: not recommended, an impulse lasts a few samples).
Every alarm is labelled ``collision``.

What it does not see: an obstacle met at walking pace or less (a mower setting off against
it, or turning on the spot beside it) gives no impulse; the odometry filter's wheel-versus-IMU
residuals are the test for those.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from mowerwatch.detectors.base import (
    CalibrationData,
    Detector,
    DetectorOutput,
    SettingValue,
    register,
)
from mowerwatch.detectors.common import (
    Calibration,
    MowerGeometry,
    ResidualTest,
    Settings,
    param,
    setting,
)
from mowerwatch.detectors.evaluation import Evaluator, make_evaluator
from mowerwatch.detectors.odometry import lone_peak_source, sample_places, whole_log_batch
from mowerwatch.detectors.pitch_current_arx import effective_sigma
from mowerwatch.detectors.running import WindowSums
from mowerwatch.errors import CalibrationError
from mowerwatch.geometry import gravity_free_accel
from mowerwatch.signals import Batch, F64Array, Fault, Group, I64Array, fault_code

DEFAULT_SIGMA_M_S2 = 0.15
"""Uncalibrated fault-free spread of the impulse residual, m/s^2."""
DEFAULT_PEAK_M_S2 = 2.5
"""Uncalibrated largest fault-free impulse residual (rough ground), m/s^2."""
MIN_SIGMA_M_S2 = 1e-4
"""Floor of a fitted spread, m/s^2."""


@dataclass(frozen=True, kw_only=True)
class ImpactCalibration(Calibration):
    """Calibration of :class:`ImpactDetector` (what its ``fit`` writes)."""

    detector: ClassVar[str] = "impact"
    impulse_sigma_m_s2: float = param(DEFAULT_SIGMA_M_S2, "m/s^2")
    impulse_peak_m_s2: float = param(DEFAULT_PEAK_M_S2, "m/s^2")


@dataclass(frozen=True, kw_only=True)
class ImpactSettings(ResidualTest):
    """Settings of :class:`ImpactDetector` (see the module docstring)."""

    detector: ClassVar[str] = "impact"
    reference_s: float = setting(0.5, "s", gt=0.0)
    impulse_s: float = setting(0.02, "s", gt=0.0, doc="at least one IMU sample")
    imu_rate_hz: float = setting(180.0, "Hz", gt=0.0)
    tail_margin: float = setting(1.25, "1", ge=0.0)

    def check(self) -> None:
        if not self.reference_s > self.impulse_s:
            raise self.error(
                f"reference_s = {self.reference_s!r} must be longer than impulse_s "
                f"= {self.impulse_s!r}"
            )


@register
class ImpactDetector(Detector):
    """Sudden step of horizontal acceleration (collision), in turns as on straight legs."""

    name: ClassVar[str] = "impact"
    title: ClassVar[str] = "Horizontal acceleration impulse above the terrain's (collision)"
    calibration_keys: ClassVar[str] = r"impulse_(?:sigma|peak)_m_s2"
    requires: ClassVar[dict[Group, tuple[str, ...]]] = {
        Group.IMU: ("accel_x_m_s2", "accel_y_m_s2", "quat_w", "quat_x", "quat_y", "quat_z"),
    }
    thesis_ref: ClassVar[str] = "beyond the thesis (issue 12)"
    settings_type: ClassVar[type[Settings]] = ImpactSettings
    calibration_type: ClassVar[type[Calibration]] = ImpactCalibration
    config: ImpactSettings
    warmup_s: ClassVar[float] = 0.52
    """``reference_s`` plus ``impulse_s`` under default settings."""

    def __init__(
        self,
        *,
        calibration: Mapping[str, Any] | Calibration | None = None,
        geometry: MowerGeometry | None = None,
        **settings: Any,
    ) -> None:
        super().__init__(calibration=calibration, geometry=geometry, **settings)
        c = self.config
        self._n_ref = max(1, round(c.reference_s * c.imu_rate_hz))
        self._n_imp = max(1, round(c.impulse_s * c.imu_rate_hz))
        cal = ImpactCalibration.from_table(self.calibration)
        self.sigma_m_s2 = max(cal.impulse_sigma_m_s2, MIN_SIGMA_M_S2)
        self.peak_m_s2 = cal.impulse_peak_m_s2
        self.scale_m_s2 = effective_sigma(
            "gaussian",
            self.sigma_m_s2,
            0.0,
            self.peak_m_s2,
            c.tail_margin,
            c.alpha,
            c.false_alarms_per_hour,
            c.imu_rate_hz,
        )
        # accel sums: the reference window ends one sample back, so keep one more
        self._accel = WindowSums(self._n_ref + 1, 2)
        self._step = WindowSums(self._n_imp, 2)
        self.reset()

    @property
    def residual_names(self) -> tuple[str, ...]:
        return ("impulse_m_s2",)

    @property
    def statistic_names(self) -> tuple[str, ...]:
        return ("impulse",)

    def derived(self) -> dict[str, SettingValue]:
        return {
            "impulse_sigma_m_s2": self.sigma_m_s2,
            "impulse_peak_m_s2": self.peak_m_s2,
            "impulse_scale_m_s2": self.scale_m_s2,
        }

    def reset(self) -> None:
        c = self.config
        self._accel.reset()
        self._step.reset()
        self._test: Evaluator = make_evaluator(
            c.evaluation,
            sigma=self.scale_m_s2,
            sample_rate_hz=c.imu_rate_hz,
            mean=0.0,
            alpha=c.alpha,
            false_alarms_per_hour=c.false_alarms_per_hour,
            threshold_scale=c.threshold_scale,
        )
        self._alarm = False

    @property
    def alarm(self) -> bool:
        return self._alarm

    def impulses(self, batch: Batch) -> tuple[I64Array, F64Array]:
        """Per IMU sample: t_ns and the impulse residual ``r``, m/s^2 (NaN until the
        windows are full, or while they hold a sample without attitude or acceleration)."""
        imu = batch[Group.IMU]
        t = imu.t_ns
        if not len(imu):
            return t, np.empty(0)
        f = imu.cols("accel_x_m_s2", "accel_y_m_s2", "accel_z_m_s2")
        q = imu.cols("quat_w", "quat_x", "quat_y", "quat_z")
        with np.errstate(invalid="ignore", divide="ignore"):
            a = gravity_free_accel(np.nan_to_num(f), q)[:, :2]
        a = np.where(np.all(np.isfinite(f[:, :2]), axis=1)[:, None], a, np.nan)
        c_all, k_all = self._accel.extend(a)
        # mean of the n_ref samples before each sample: window of n_ref + 1 minus the sample
        ref = (self._accel.windows(c_all, k_all, self._n_ref + 1) - a) / self._n_ref
        h = a - ref
        c2, k2 = self._step.extend(h)
        s = self._step.windows(c2, k2, self._n_imp) / self._n_imp
        return t, np.asarray(np.hypot(s[:, 0], s[:, 1]), dtype=np.float64)

    def update(self, batch: Batch) -> DetectorOutput:
        t, r = self.impulses(batch)
        if t.shape[0] == 0:
            return DetectorOutput.empty()
        ev = self._test.update(r)
        codes = np.where(ev.alarm, fault_code(Fault.COLLISION), 0).astype(np.int8)
        self._alarm = bool(codes[-1] > 0)
        return DetectorOutput(
            t_ns=t.copy(),
            residuals={"impulse_m_s2": r},
            statistics={"impulse": ev.statistic},
            thresholds={"impulse": ev.threshold},
            fault_code=codes,
        )

    @classmethod
    def fit(cls, data: CalibrationData) -> dict[str, Any]:
        """Fault-free spread (about zero) and largest value of the impulse residual."""
        parts: list[F64Array] = []
        stamps: list[I64Array] = []
        batches = [whole_log_batch(log) for log in data.logs]
        for batch in batches:
            t, r = cls(**data.rate_settings(cls)).impulses(batch)
            ok = np.isfinite(r)
            parts.append(r[ok])
            stamps.append(t[ok])
        v = np.concatenate(parts) if parts else np.empty(0)
        if v.size < 100:
            raise CalibrationError(
                f"{cls.name}: too few IMU samples with acceleration and attitude ({v.size}; "
                "need a log of at least a few seconds)"
            )
        sigma = float(max(np.sqrt(np.mean(v * v)), MIN_SIGMA_M_S2))
        out: dict[str, Any] = {
            "impulse_sigma_m_s2": sigma,
            "impulse_sigma_m_s2_unit": "m/s^2",
            "impulse_peak_m_s2": float(v.max()),
            "impulse_peak_m_s2_unit": "m/s^2",
            "n_samples": int(v.size),
            "residual_sigma": sigma,
        }
        src = lone_peak_source(v, *sample_places(stamps, batches), len(batches))
        if src is not None:
            out["impulse_peak_m_s2_source"] = src
        return out
