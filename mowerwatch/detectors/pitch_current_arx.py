"""Dynamic pitch-current relation: ARX prediction error of the mean motor current
(Norin 2017 §4.2.2, eq. 4.22-4.24).

While driving straight, the wheel PID loops need more current uphill. With
``u1 = m g sin(theta_up)`` (N; ``theta_up = -pitch`` because positive pitch is nose down, see
:mod:`mowerwatch.signals`) and ``u2 = 1``, the mean current ``i = (i_left + i_right) / 2`` (A)
follows the ARX model::

    i_k + a_1 i_{k-1} + ... + a_na i_{k-na}
        = b_1 u1_{k-nk} + ... + b_nb u1_{k-nk-nb+1} + c + e_k

(MATLAB's ``ARX(na, [nb 1], [nk 0])``; the thesis chose ``ARX(6 [11 1] [5 0])``). The
residual is the one-step prediction error ``i_k - i_hat_k`` in A at the wheel rate (18 Hz),
defined only while driving straight, once every sample the prediction uses lies in the same
straight run (and ``settle_s`` after the command turned straight). Because the prediction
uses past *measured* currents, the residual returns to zero soon after a fault ends.

Uncalibrated default: the static-equivalent ARX (``na = 0, nb = 1, nk = 0``) with the thesis's
static fit converted to A (§5.1.2: ``a = 13.1 mA/N``, ``F = 282.7 mA``) and its residual
spread 0.062 A, for the mass assumed by ``pitch_current`` (11 kg). Calibrate
(:meth:`PitchCurrentArxDetector.fit`) to choose orders and parameters on your own mower.

Labels at alarm onset: the two currents far apart (``|i_left - i_right|`` beyond
:data:`SIDE_SIGMAS` of its fault-free spread: one wheel lost its load) -> ``lift_side``;
current above the prediction -> ``collision`` (blocked); below -> a lift, refined by the pitch
change over ``label_window_s`` (nose up -> ``lift_front``, nose down -> ``lift_back``,
otherwise ``lift_whole``).

Evaluation: the residual is standardised with :func:`effective_sigma` (the Gaussian test's
threshold clears the largest calibrated fault-free residual by ``tail_margin``: the residual
is heavy-tailed on rough ground, where roots and tussocks cost current). ``tail_margin`` is
1.5 (was 1.25): calibrated on 10 min per terrain, an hour on ``rough`` exceeded 1.25 times
the calibration's peak 4 times (single samples at 1.02-1.44 times the threshold, issue 12);
no event of the tuning suite was lost at 1.5.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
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
    Labels,
    MowerGeometry,
    ResidualTest,
    Settings,
    Settle,
    param,
    setting,
)
from mowerwatch.detectors.evaluation import (
    evaluate_segments,
    long_run_sigma,
    make_evaluator,
)
from mowerwatch.detectors.odometry import (
    AttitudeHistory,
    FaultLatch,
    channel_evaluators,
    tilt_label,
    whole_log_batch,
)
from mowerwatch.detectors.pitch_current import (
    DEFAULT_A_A_PER_N,
    DEFAULT_F_A,
    DEFAULT_MASS_KG,
    DEFAULT_SIGMA_A,
    mean_current_a,
)
from mowerwatch.detectors.segments import MotionState, SegmentRules
from mowerwatch.errors import CalibrationError, ConfigError
from mowerwatch.geometry import QUAT_FIELDS, gravity_load_n, pitch_roll_rad
from mowerwatch.signals import Batch, BoolArray, F64Array, Fault, Group, I64Array, fault_code

DEFAULT_PEAK_A = 4.0 * DEFAULT_SIGMA_A
"""Uncalibrated largest fault-free |residual|, A (4 sigma of the thesis's spread)."""

DEFAULT_DIFF_SIGMA_A = 0.05
"""Uncalibrated spread of ``i_left - i_right`` while driving straight, A."""

SIDE_SIGMAS = 5.0
"""An alarm is labelled ``lift_side`` when ``|i_left - i_right|`` is this many of its
fault-free sigmas away from its mean at onset."""

GRID_NA: tuple[int, ...] = (0, 1, 2, 3, 4, 6)
GRID_NB: tuple[int, ...] = (1, 2, 3, 4, 6, 8, 11)
GRID_NK: tuple[int, ...] = (0, 1, 2, 3, 5)
"""Order/delay grid searched by :meth:`PitchCurrentArxDetector.fit` (holds the thesis's)."""


@dataclass(frozen=True, kw_only=True)
class PitchCurrentArxSettings(ResidualTest, Settle, Labels):
    """Settings of :class:`PitchCurrentArxDetector` (see the module docstring). ``mass_kg``
    left out: the calibration's, else 11 kg."""

    detector: ClassVar[str] = "pitch_current_arx"
    mass_kg: float | None = setting(None, "kg", kind=float, gt=0.0)
    wheel_rate_hz: float = setting(18.0, "Hz", gt=0.0)
    tail_margin: float = setting(1.5, "1", ge=0.0)


@dataclass(frozen=True, kw_only=True)
class PitchCurrentArxCalibration(Calibration):
    """Calibration of :class:`PitchCurrentArxDetector` (what its ``fit`` writes); defaults:
    the static-equivalent model of the thesis fit (module docstring)."""

    detector: ClassVar[str] = "pitch_current_arx"
    na: int = param(0, "1", kind=int)
    nb: int = param(1, "1", kind=int)
    nk: int = param(0, "1", kind=int)
    a: tuple[float, ...] = param((), "1", kind=tuple)
    b_a_per_n: tuple[float, ...] = param((DEFAULT_A_A_PER_N,), "A/N", kind=tuple)
    c_a: float = param(DEFAULT_F_A, "A")
    residual_sigma_a: float = param(DEFAULT_SIGMA_A, "A")
    residual_mean_a: float = param(0.0, "A")
    residual_peak_a: float = param(DEFAULT_PEAK_A, "A")
    current_diff_mean_a: float = param(0.0, "A")
    current_diff_sigma_a: float = param(DEFAULT_DIFF_SIGMA_A, "A")
    residual_sigma_long_run_a: float | None = param(None, "A")
    mass_kg: float | None = param(None, "kg")


def effective_sigma(
    evaluation: str,
    sigma: float,
    sigma_long_run: float,
    peak: float,
    tail_margin: float,
    alpha: float | None,
    false_alarms_per_hour: float,
    rate_hz: float,
) -> float:
    """The spread a residual is standardised with before its test.

    ``cusum``: the larger of the per-sample and the long-run (autocorrelation-aware) sigma,
    since the CUSUM sums the residual. ``gaussian`` with the threshold from a false-alarm
    rate (``alpha`` None): sigma raised until the threshold clears ``tail_margin`` times the
    largest fault-free residual of the calibration (real residuals are heavy-tailed). With a
    given ``alpha`` (the thesis's test): sigma itself.
    """
    if evaluation == "cusum":
        return max(sigma, sigma_long_run)
    if alpha is not None or tail_margin <= 0:
        return sigma
    probe = make_evaluator(
        evaluation, sigma=1.0, sample_rate_hz=rate_hz, false_alarms_per_hour=false_alarms_per_hour
    )
    return max(sigma, tail_margin * peak / probe.threshold)


def run_lengths(valid: BoolArray, carried: int) -> I64Array:
    """Consecutive-True count ending at each sample, continuing a run of ``carried``."""
    n = valid.shape[0]
    idx = np.arange(1, n + 1)
    last_false = np.maximum.accumulate(np.where(valid, 0, idx))
    run = idx - last_false
    no_break = last_false == 0
    return np.where(no_break, run + carried, run).astype(np.int64)


def lag_matrix(x: F64Array, lags: Iterable[int], rows: I64Array) -> F64Array:
    """``x[rows - lag]`` for each lag, shape (len(rows), n_lags)."""
    lag = np.asarray(list(lags), dtype=np.int64)
    if lag.size == 0:
        return np.empty((rows.shape[0], 0))
    return np.asarray(x[rows[:, None] - lag[None, :]], dtype=np.float64)


def arx_regressors(
    i_a: F64Array, u1_n: F64Array, rows: I64Array, na: int, nb: int, nk: int
) -> F64Array:
    """Regressor rows ``[-i_{k-1} .. -i_{k-na}, u1_{k-nk} .. u1_{k-nk-nb+1}, 1]``."""
    return np.column_stack(
        (
            -lag_matrix(i_a, range(1, na + 1), rows),
            lag_matrix(u1_n, range(nk, nk + nb), rows),
            np.ones(rows.shape[0]),
        )
    )


@register
class PitchCurrentArxDetector(Detector):
    """ARX one-step prediction error of the mean motor current while driving straight."""

    name: ClassVar[str] = "pitch_current_arx"
    in_combined = False
    """Not in the combined decision by default (``[pitch_current_arx] in_combined = true``
    puts it back): over fault-free mowing on rough ground its alarms are current bursts of
    the drive wheels climbing roots, while every fault it finds on the mowing suite another
    detector finds as early (docs/detectors.md, "The pitch-current family and the
    combined decision")."""
    calibration_keys: ClassVar[str] = (
        r"na|nb|nk|a|b_a_per_n|c_a|static_gain_a_per_n|mass_kg|residual_(?:sigma|"
        r"mean|peak|sigma_long_run)_a|current_diff_(?:mean|sigma)_a|"
        r"validation_rms_a"
    )
    title: ClassVar[str] = "Pitch-current ARX prediction error, mean motor current (thesis §4.2.2)"
    requires: ClassVar[dict[Group, tuple[str, ...]]] = {
        Group.IMU: QUAT_FIELDS,
        Group.WHEELS: ("current_left_a", "current_right_a"),
        Group.CMD: ("linear_m_s", "angular_rad_s"),
    }
    thesis_ref: ClassVar[str] = "Norin 2017 §4.2.2, eq. 4.22-4.24"
    orders_in_samples: ClassVar[bool] = True  # na, nb, nk count wheel samples

    DEFAULT_B_A_PER_N: ClassVar[float] = DEFAULT_A_A_PER_N
    DEFAULT_C_A: ClassVar[float] = DEFAULT_F_A
    DEFAULT_SIGMA_A: ClassVar[float] = DEFAULT_SIGMA_A

    settings_type: ClassVar[type[Settings]] = PitchCurrentArxSettings
    calibration_type: ClassVar[type[Calibration]] = PitchCurrentArxCalibration
    config: PitchCurrentArxSettings
    warmup_s: ClassVar[float] = 1.9
    """``settle_s`` of straight driving plus the model's lags (none uncalibrated, at most 15
    wheel samples, 0.83 s, for the largest order of the fit's grid)."""

    def __init__(
        self,
        *,
        calibration: Mapping[str, Any] | Calibration | None = None,
        geometry: MowerGeometry | None = None,
        **settings: Any,
    ) -> None:
        super().__init__(calibration=calibration, geometry=geometry, **settings)
        c = self.config
        cal = PitchCurrentArxCalibration.from_table(self.calibration)
        self.cal = cal
        self.mass_kg = float(
            c.mass_kg
            if c.mass_kg is not None
            else cal.mass_kg
            if cal.mass_kg is not None
            else DEFAULT_MASS_KG
        )
        self.na, self.nb, self.nk = cal.na, cal.nb, cal.nk
        try:
            self.a = np.asarray(cal.a, dtype=np.float64).reshape(self.na)
            self.b_a_per_n = np.asarray(cal.b_a_per_n, dtype=np.float64).reshape(self.nb)
        except ValueError as err:
            raise ConfigError(
                f"[{self.name}] calibration a / b_a_per_n do not have na / nb entries"
            ) from err
        self.c_a = cal.c_a
        self.residual_sigma_a = cal.residual_sigma_a
        self.residual_mean_a = cal.residual_mean_a
        self.residual_peak_a = cal.residual_peak_a
        self.current_diff_mean_a = cal.current_diff_mean_a
        self.current_diff_sigma_a = cal.current_diff_sigma_a
        self.residual_sigma_long_run_a = (
            cal.residual_sigma_a
            if cal.residual_sigma_long_run_a is None
            else cal.residual_sigma_long_run_a
        )
        self.scale_a = effective_sigma(
            c.evaluation,
            self.residual_sigma_a,
            self.residual_sigma_long_run_a,
            self.residual_peak_a,
            c.tail_margin,
            c.alpha,
            c.false_alarms_per_hour,
            c.wheel_rate_hz,
        )
        self._lags = max(self.na, self.nk + self.nb - 1)
        self._motion = MotionState(
            SegmentRules(
                settle_s=c.settle_s,
                wheel_radius_m=self.geometry.wheel_radius_m,
                track_width_m=self.geometry.track_width_m,
            )
        )
        self._hist = AttitudeHistory(round(c.label_window_s * c.wheel_rate_hz))
        self.reset()

    @property
    def residual_names(self) -> tuple[str, ...]:
        return ("current_a",)

    @property
    def statistic_names(self) -> tuple[str, ...]:
        return ("current",)

    def derived(self) -> dict[str, SettingValue]:
        s: dict[str, SettingValue] = {
            "mass_kg": self.mass_kg,
            "na": self.na,
            "nb": self.nb,
            "nk": self.nk,
            "c_a": self.c_a,
            "residual_sigma_a": self.residual_sigma_a,
            "residual_peak_a": self.residual_peak_a,
            "residual_sigma_long_run_a": self.residual_sigma_long_run_a,
            "scale_a": self.scale_a,
        }
        for j, a in enumerate(self.a, start=1):
            s[f"a{j}"] = float(a)
        for j, b in enumerate(self.b_a_per_n, start=1):
            s[f"b{j}_a_per_n"] = float(b)
        return s

    def reset(self) -> None:
        self._motion.reset()
        self._hist.reset()
        self._i_hist = np.full(self._lags, np.nan)
        self._u_hist = np.full(self._lags, np.nan)
        self._run = 0
        self._last_quat = np.full((1, 4), np.nan)
        c = self.config
        self._test = channel_evaluators(
            c.evaluation,
            {"current": self.residual_mean_a},
            {"current": self.scale_a},
            c.alpha,
            c.false_alarms_per_hour,
            c.wheel_rate_hz,
            c.threshold_scale,
        )["current"]
        self._latch = FaultLatch()
        self._alarm = False

    @property
    def alarm(self) -> bool:
        return self._alarm

    def series(self, batch: Batch) -> tuple[I64Array, F64Array, F64Array, BoolArray, F64Array]:
        """Per wheel sample: (t_ns, mean current A, u1 N, driving straight, quaternion (m, 4)).

        Pitch is the IMU quaternion's latest sample strictly before the wheel sample (at equal
        timestamps wheels come before IMU). Consumes the batch's commands and IMU rows.
        """
        wheels = batch[Group.WHEELS]
        imu = batch[Group.IMU]
        t_w = wheels.t_ns
        quat = imu.cols(*QUAT_FIELDS)
        idx = np.searchsorted(imu.t_ns, t_w, side="left") - 1
        q_at = np.where(
            (idx >= 0)[:, None],
            quat[np.maximum(idx, 0)] if len(imu) else self._last_quat,
            self._last_quat,
        )
        if len(imu):
            self._last_quat = quat[-1:]
        pitch, _ = pitch_roll_rad(q_at) if len(q_at) else (np.empty(0), np.empty(0))
        u1 = gravity_load_n(pitch, self.mass_kg)
        i_mean = mean_current_a(wheels)
        straight = self._motion.update(batch, t_w).straight
        straight &= np.isfinite(i_mean) & np.isfinite(u1)
        return t_w, i_mean, u1, straight, q_at

    def _predict(self, i_a: F64Array, u1_n: F64Array, straight: BoolArray) -> F64Array:
        """One-step prediction error for new samples, carrying the lag buffers exactly."""
        m = i_a.shape[0]
        lags = self._lags
        run = run_lengths(straight, self._run)
        self._run = int(run[-1])
        i_all = np.concatenate((self._i_hist, i_a))
        u_all = np.concatenate((self._u_hist, u1_n))
        rows = np.arange(lags, lags + m)
        phi = arx_regressors(i_all, u_all, rows, self.na, self.nb, self.nk)
        theta = np.concatenate((self.a, self.b_a_per_n, [self.c_a]))
        pred = (phi * theta).sum(axis=1)  # row-wise: independent of the batch length
        if lags:
            self._i_hist = i_all[-lags:].copy()
            self._u_hist = u_all[-lags:].copy()
        return np.where(run > lags, i_a - pred, np.nan)

    def update(self, batch: Batch) -> DetectorOutput:
        t_w, i_a, u1, straight, q_at = self.series(batch)
        m = t_w.shape[0]
        if m == 0:
            return DetectorOutput.empty()
        run_before = self._run
        res = self._predict(i_a, u1, straight)
        valid = np.isfinite(res)
        prev_valid = np.concatenate(([run_before > self._lags], valid[:-1]))
        ev = evaluate_segments(self._test, res, valid & ~prev_valid)
        d_pitch, _ = self._hist.change(*pitch_roll_rad(q_at))
        tilt = np.deg2rad(self.config.label_tilt_deg)

        wheels = batch[Group.WHEELS]
        diff_a = wheels.col("current_left_a") - wheels.col("current_right_a")
        side_z = np.abs(diff_a - self.current_diff_mean_a) / self.current_diff_sigma_a

        def onset(i: int) -> int:
            if side_z[i] > SIDE_SIGMAS:
                return fault_code(Fault.LIFT_SIDE)  # one wheel lost its load, the other not
            if ev.side[i] > 0:
                return fault_code(Fault.COLLISION)
            lab = tilt_label(float(d_pitch[i]), 0.0, tilt)
            return fault_code(lab or Fault.LIFT_WHOLE)

        codes = self._latch.apply(ev.alarm, onset)
        self._alarm = bool(codes[-1] > 0)
        return DetectorOutput(
            t_ns=t_w.copy(),
            residuals={"current_a": res},
            statistics={"current": ev.statistic},
            thresholds={"current": ev.threshold},
            fault_code=codes,
        )

    @classmethod
    def fit(
        cls,
        data: CalibrationData,
        *,
        grid_na: tuple[int, ...] = GRID_NA,
        grid_nb: tuple[int, ...] = GRID_NB,
        grid_nk: tuple[int, ...] = GRID_NK,
        validation_fraction: float = 0.3,
        tolerance: float = 0.01,
    ) -> dict[str, Any]:
        """Choose (na, nb, nk) by validation prediction error, then least squares on all data.

        Every straight-driving run of every log gives regression rows (rows whose lags reach
        outside the run are dropped, using the largest lag of the grid, so every candidate is
        scored on the same samples). The last ``validation_fraction`` of each log's rows is
        held out; the simplest model whose validation RMS is within ``tolerance`` (relative)
        of the best is chosen and refitted on all rows. Standard errors from
        ``sigma^2 (H^T H)^-1``.
        """
        mass = data.mass_kg or DEFAULT_MASS_KG
        max_lag = max(max(grid_na), max(grid_nk) + max(grid_nb) - 1)
        est: list[tuple[F64Array, F64Array, I64Array]] = []
        val: list[tuple[F64Array, F64Array, I64Array]] = []
        diffs: list[F64Array] = []
        for log in data.logs:
            det = cls(mass_kg=mass, **data.rate_settings(cls))
            batch = whole_log_batch(log)
            _, i_a, u1, straight, _ = det.series(batch)
            w = batch[Group.WHEELS]
            diffs.append((w.col("current_left_a") - w.col("current_right_a"))[straight])
            run = run_lengths(straight, 0)
            rows = np.flatnonzero(run > max_lag).astype(np.int64)
            if rows.size == 0:
                continue
            cut = round(rows.size * (1.0 - validation_fraction))
            est.append((i_a, u1, rows[:cut]))
            val.append((i_a, u1, rows[cut:]))
        n_rows = sum(r.size for _, _, r in est) + sum(r.size for _, _, r in val)
        if n_rows < 50:
            raise CalibrationError(
                f"{cls.name}: no usable straight-driving segment (need a straight command held "
                f"for more than {1.0 + max_lag / data.rate_hz(Group.WHEELS):.1f} s with motor "
                "currents and IMU quaternion)"
            )

        def stack(
            parts: list[tuple[F64Array, F64Array, I64Array]], na: int, nb: int, nk: int
        ) -> tuple[F64Array, F64Array]:
            hs = [arx_regressors(i, u, r, na, nb, nk) for i, u, r in parts if r.size]
            ys = [i[r] for i, _, r in parts if r.size]
            return np.concatenate(hs), np.concatenate(ys)

        scores: list[tuple[float, int, int, int, int]] = []
        for na in grid_na:
            for nb in grid_nb:
                for nk in grid_nk:
                    h_e, y_e = stack(est, na, nb, nk)
                    theta, *_ = np.linalg.lstsq(h_e, y_e, rcond=None)
                    if any(r.size for _, _, r in val):
                        h_v, y_v = stack(val, na, nb, nk)
                    else:
                        h_v, y_v = h_e, y_e
                    rms = float(np.sqrt(np.mean((y_v - h_v @ theta) ** 2)))
                    scores.append((rms, na + nb + 1, na, nb, nk))
        best = min(s[0] for s in scores)
        ok = [s for s in scores if s[0] <= best * (1.0 + tolerance)]
        rms, _, na, nb, nk = min(ok, key=lambda s: (s[1], s[0]))
        diff_all = np.concatenate(diffs)
        h, y = stack(est + val, na, nb, nk)
        theta, *_ = np.linalg.lstsq(h, y, rcond=None)
        resid = y - h @ theta
        dof = max(y.size - theta.size, 1)
        sigma = float(np.sqrt(resid @ resid / dof))
        cov = sigma**2 * np.linalg.pinv(h.T @ h)
        se = np.sqrt(np.diag(cov))
        runs: list[F64Array] = []
        start = 0
        for part in est + val:
            rows = part[2]
            n_r = rows.size
            if n_r == 0:
                continue
            r_part = resid[start : start + n_r]
            breaks = np.flatnonzero(np.diff(rows) > 1) + 1
            runs.extend(np.split(r_part, breaks))
            start += n_r
        lag_2s = max(1, round(2.0 * data.rate_hz(Group.WHEELS)))  # 2 s, as pitch_current's
        long_run = float(long_run_sigma(runs, lag_max=lag_2s)) or sigma
        # steady-state gain sum(b) / (1 + sum(a)): comparable with the static model's a
        grad = np.zeros(theta.size)
        den = 1.0 + float(np.sum(theta[:na]))
        gain = float(np.sum(theta[na : na + nb])) / den
        grad[:na] = -gain / den
        grad[na : na + nb] = 1.0 / den
        gain_se = float(np.sqrt(grad @ cov @ grad))
        return {
            "na": na,
            "nb": nb,
            "nk": nk,
            "a": [float(v) for v in theta[:na]],
            "a_unit": "1",
            "a_stderr": [float(v) for v in se[:na]],
            "b_a_per_n": [float(v) for v in theta[na : na + nb]],
            "b_a_per_n_unit": "A/N",
            "b_a_per_n_stderr": [float(v) for v in se[na : na + nb]],
            "c_a": float(theta[-1]),
            "c_a_unit": "A",
            "c_a_stderr": float(se[-1]),
            "static_gain_a_per_n": gain,
            "static_gain_a_per_n_unit": "A/N",
            "static_gain_a_per_n_stderr": gain_se,
            "mass_kg": float(mass),
            "mass_kg_unit": "kg",
            "residual_sigma_a": sigma,
            "residual_sigma_a_unit": "A",
            "residual_mean_a": 0.0,
            "residual_mean_a_unit": "A",
            "residual_peak_a": float(np.max(np.abs(resid))),
            "residual_peak_a_unit": "A",
            "residual_sigma_long_run_a": long_run,
            "residual_sigma_long_run_a_unit": "A",
            "residual_sigma": sigma,
            "current_diff_mean_a": float(np.mean(diff_all)),
            "current_diff_mean_a_unit": "A",
            "current_diff_sigma_a": max(float(np.std(diff_all)), 1e-3),
            "current_diff_sigma_a_unit": "A",
            "validation_rms_a": rms,
            "validation_rms_a_unit": "A",
            "n_samples": int(y.size),
        }
