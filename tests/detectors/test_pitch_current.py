"""Static pitch-current residual (thesis §4.2.1): pitch sign, model, residual, detection."""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import pytest

from mowerwatch.detectors.base import CalibrationData
from mowerwatch.detectors.pitch_current import (
    DEFAULT_A_A_PER_N,
    DEFAULT_F_A,
    PitchCurrentStatic,
    RiseFilter,
    rise_load_n,
)
from mowerwatch.errors import CalibrationError, ConfigError
from mowerwatch.geometry import gravity_load_n, pitch_rad, quat_from_rpy, roll_rad
from mowerwatch.signals import G_M_S2
from tests.detectors.detkit import (
    NS,
    detections,
    false_onsets,
    onsets_s,
    run,
    sim_calibration,
    sim_log,
)
from tests.detectors.synth import make_log


def test_positive_pitch_is_nose_down_and_uphill_needs_more_current() -> None:
    nose_down = np.array([[np.cos(0.1), 0.0, np.sin(0.1), 0.0]])  # +0.2 rad about +y
    assert pitch_rad(nose_down)[0] == pytest.approx(0.2)
    uphill = -0.1  # nose up
    assert gravity_load_n(np.array([uphill]), 11.0)[0] == pytest.approx(11 * G_M_S2 * np.sin(0.1))
    q = quat_from_rpy(np.array([0.3]), np.array([-0.2]), np.zeros(1))
    assert roll_rad(q)[0] == pytest.approx(0.3) and pitch_rad(q)[0] == pytest.approx(-0.2)


def test_residual_of_a_fault_free_log_is_the_current_noise() -> None:
    data, _ = make_log(seed=1, current_sigma_a=0.02)
    out = run(PitchCurrentStatic(pitch_filter_s=0.0), data)  # the synthetic model is exact
    r = out.residuals["current_a"]
    ok = np.isfinite(r)
    # evaluated only while driving straight, after the 1 s settle (7-26 s)
    t_s = out.t_ns / NS
    assert ok[(t_s > 7.05) & (t_s < 25.9)].all() and not ok[(t_s < 6.95) | (t_s > 26.1)].any()
    assert abs(np.mean(r[ok])) < 0.005
    assert np.std(r[ok]) == pytest.approx(0.02 / np.sqrt(2), rel=0.15)  # mean of two currents
    assert not out.alarm.any()


@pytest.mark.parametrize(
    ("fault", "label"),
    [
        ("lift_front", "lift_front"),
        ("lift_side", "lift_side"),
        ("lift_whole", "lift_whole"),
        ("collision", "collision"),
    ],
)
@pytest.mark.parametrize(("pitch_filter_s", "within_s"), [(0.0, 0.6), (1.0, 1.7)])
def test_a_driving_force_is_found_quickly_with_its_label(
    fault: str, label: str, pitch_filter_s: float, within_s: float
) -> None:
    data, _ = make_log(fault=fault, fault_t_s=15.0, fault_len_s=3.0)
    found = onsets_s(run(PitchCurrentStatic(pitch_filter_s=pitch_filter_s), data), 0)
    assert found and 15.0 <= found[0][0] < 15.0 + within_s
    assert found[0][1] == label


def test_a_back_lift_looks_like_driving_downhill() -> None:
    # nose-down tilt predicts less current, lifted drive wheels draw less: they cancel
    data, _ = make_log(
        fault="lift_back", fault_t_s=15.0, fault_len_s=3.0, fault_deg=10.0, slope_deg=0.0
    )
    out = run(PitchCurrentStatic(pitch_filter_s=0.0), data)
    t_s = out.t_ns / NS
    held = (t_s > 15.6) & (t_s < 17.7)
    assert np.nanmax(np.abs(out.residuals["current_a"][held])) < 0.08


def test_gaussian_evaluation_follows_the_thesis_threshold() -> None:
    det = PitchCurrentStatic(evaluation="gaussian", alpha=0.05)
    assert det.settings()["threshold_sigma"] == pytest.approx(1.96, abs=0.01)
    data, _ = make_log(seed=2, current_sigma_a=0.062 * np.sqrt(2))
    out = run(det, data)
    z = out.statistics["current"][np.isfinite(out.statistics["current"])]
    assert np.mean(z > 1.96) == pytest.approx(0.05, abs=0.03)


def test_fit_recovers_a_and_f_within_three_standard_errors() -> None:
    logs = [
        make_log(
            60.0, seed=s, drive=((2.0, 58.0),), a_a_per_n=0.015, f_a=0.25, current_sigma_a=0.03
        )[0]
        for s in (10, 11)
    ]
    table = PitchCurrentStatic.fit(CalibrationData(logs, mass_kg=11.0), pitch_filter_s=0.0)
    assert table["pitch_filter_s"] == 0.0
    assert abs(table["a"] - 0.015) < 3 * table["a_stderr"]
    assert abs(table["f"] - 0.25) < 3 * table["f_stderr"]
    assert table["a_stderr"] < 0.001 and table["a_unit"] == "A/N" and table["f_unit"] == "A"
    assert table["residual_sigma"] == pytest.approx(0.03 / np.sqrt(2), rel=0.1)
    assert table["n_samples"] > 1500 and table["a_source"] == "fit"


def test_fit_on_a_flat_lawn_keeps_the_default_slope() -> None:
    logs = [make_log(40.0, seed=3, drive=((2.0, 38.0),), slope_deg=0.0, f_a=0.3)[0]]
    table = PitchCurrentStatic.fit(CalibrationData(logs))
    assert table["a_source"] == "default" and table["a"] == DEFAULT_A_A_PER_N
    assert table["f"] == pytest.approx(0.3, abs=3 * table["f_stderr"])


def test_fit_without_straight_driving_says_what_is_missing() -> None:
    data, _ = make_log(duration_s=20.0, drive=((5.0, 8.0),))  # 3 s of driving only
    with pytest.raises(CalibrationError, match="no driving-straight segment of >= 5 s"):
        PitchCurrentStatic.fit(CalibrationData([data]))


def test_calibration_table_is_used_and_checked() -> None:
    det = PitchCurrentStatic(calibration={"a": 0.012, "f": 0.3, "residual_sigma": 0.04})
    s = det.settings()
    assert (s["a_a_per_n"], s["f_a"], s["residual_sigma_a"]) == (0.012, 0.3, 0.04)
    assert PitchCurrentStatic().settings()["f_a"] == DEFAULT_F_A
    with pytest.raises(ConfigError, match="lacks 'a'"):
        PitchCurrentStatic(calibration={"residual_sigma": 0.04})
    with pytest.raises(ValueError, match="must be one of"):
        PitchCurrentStatic(evaluation="fuzzy")


def test_fit_recovers_the_simulator_parameters_within_three_standard_errors() -> None:
    # The thesis model (no pitch filter) on logs whose IMU has no accelerometer bias: a
    # biased attitude shifts F by a*m*g*tilt, a real per-mower constant, not a fit error.
    no_bias = (("accel_bias_m_s2", 0.0),)
    logs = [
        sim_log("fault_free_mixed", 240.0, 101, no_bias)[0],
        sim_log("fault_free_slopes", 240.0, 102, no_bias)[0],
    ]
    table = PitchCurrentStatic.fit(CalibrationData(logs), pitch_filter_s=0.0)
    # simulator truth: a = r / (2 kt) = 0.0131 A/N, flat current 0.2827 A at 11 kg
    assert abs(table["a"] - 0.0131) < 3 * table["a_stderr"]
    assert abs(table["f"] - 0.2827) < 3 * table["f_stderr"]
    assert table["a_stderr"] < 0.0003 and table["f_stderr"] < 0.003
    assert table["mass_kg"] == 11.0 and table["mass_source"] == "default"


def test_the_default_calibration_is_self_consistent_on_the_simulator() -> None:
    table: dict[str, Any] = sim_calibration()["pitch_current_static"]
    assert table["pitch_filter_s"] == 1.0
    assert abs(table["a"] - 0.0131) < 0.001 and abs(table["f"] - 0.2827) < 0.015
    det = PitchCurrentStatic(calibration=table)
    out = run(det, sim_log("fault_free_slopes", 240.0, 102)[0])
    r = out.residuals["current_a"]
    assert abs(np.nanmean(r)) < 0.01  # mean residual ~0 on (part of) the calibration data


DRIVING_CASES = ["lift_front", "lift_whole", "collision"]


@pytest.mark.parametrize("kind", DRIVING_CASES)
def test_pitch_current_detects_every_simulated_driving_event(kind: str) -> None:
    data, truth, _ = sim_log(f"{kind}_driving", 60.0, 3)
    det = PitchCurrentStatic(calibration=sim_calibration()["pitch_current_static"])
    found = detections(run(det, data), truth)
    assert len(found) >= 2
    for event, hit in found:
        assert hit is not None, f"missed {event}"
        assert hit.start_ns - event.start_ns < 2.0 * NS
    assert found[0][1] is not None
    assert any(hit is not None and hit.fault == kind for _, hit in found)


@pytest.mark.parametrize("kind", ["lift_back", "lift_side"])
def test_pitch_current_finds_some_back_and_side_lifts(kind: str) -> None:
    # the weak cases (thesis §5.1.2): a back lift mimics driving downhill; one unloaded
    # wheel moves the mean current little
    data, truth, _ = sim_log(f"{kind}_driving", 60.0, 3)
    det = PitchCurrentStatic(calibration=sim_calibration()["pitch_current_static"])
    found = detections(run(det, data), truth)
    assert sum(hit is not None for _, hit in found) >= 1


@pytest.mark.parametrize("scenario", ["fault_free_mixed", "fault_free_slopes", "fault_free_flat"])
def test_calibrated_pitch_current_is_quiet_on_fault_free_simulated_driving(scenario: str) -> None:
    data, truth, _ = sim_log(scenario, 120.0, 5)
    det = PitchCurrentStatic(calibration=sim_calibration()["pitch_current_static"])
    assert false_onsets(run(det, data), truth) == []


def _rise_inputs(
    n: int, accel_z: np.ndarray, rate_hz: float = 180.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = (np.arange(n) * (NS / rate_hz)).astype(np.int64)
    acc = np.column_stack((np.zeros(n), np.zeros(n), accel_z))
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    return t, acc, quat


def test_rise_filter_gives_the_vertical_velocity_of_a_bump_and_nothing_at_rest() -> None:
    n = 1800  # 10 s at 180 Hz; a 0.3 s rise at 0.2 m/s (6 cm) starting at 5 s
    vz_true = np.where((np.arange(n) >= 900) & (np.arange(n) < 954), 0.2, 0.0)
    f_z = G_M_S2 + 0.05 + np.gradient(vz_true, 1.0 / 180.0)  # gravity + bias + motion
    t, acc, quat = _rise_inputs(n, f_z)
    rise = RiseFilter(180.0, 5.0, 1.0).update(t, acc, quat)
    assert np.max(np.abs(rise[:890])) < 1e-9  # started at its own value: no start transient
    # the rise over the bump, m/s, less the leak (1 s) over the 0.28 s since it began
    assert rise[950] == pytest.approx(0.2 * np.exp(-50 / 180.0), rel=0.1)
    assert abs(rise[-1]) < 0.02  # leaks away after it


def test_rise_filter_output_does_not_depend_on_how_the_stream_is_cut() -> None:
    rng = np.random.default_rng(3)
    n = 2000
    f_z = G_M_S2 + rng.normal(0.0, 0.3, n)
    f_z[[100, 101, 700]] = np.nan
    t, acc, quat = _rise_inputs(n, f_z)
    t[1200:] += 2 * NS  # a gap: the filter restarts there
    whole = RiseFilter(180.0, 5.0, 1.0).update(t, acc, quat)
    cut = RiseFilter(180.0, 5.0, 1.0)
    bounds = [0, 1, 100, 101, 102, 650, 1200, 1201, 1999, 2000]
    parts = [cut.update(t[a:b], acc[a:b], quat[a:b]) for a, b in itertools.pairwise(bounds)]
    np.testing.assert_array_equal(whole, np.concatenate(parts))
    assert np.isnan(whole[[100, 101, 700]]).all() and np.isfinite(whole[702:]).all()
    assert whole[1200] == 0.0  # restarted after the gap


def test_rise_load_is_m_g_times_the_ground_slope_under_the_wheels() -> None:
    load = rise_load_n(np.array([0.05, np.nan, 0.05]), np.array([0.5, 0.5, 0.0]), 11.0, 0.1)
    assert load[0] == pytest.approx(11.0 * G_M_S2 * 0.1)
    assert load[1] == 0.0 and load[2] == pytest.approx(11.0 * G_M_S2 * 0.5)


def test_fit_on_rough_ground_learns_a_rise_gain_that_explains_the_bumps() -> None:
    logs = [sim_log("fault_free_rough", 240.0, s)[0] for s in (101, 102)]
    table = PitchCurrentStatic.fit(CalibrationData(logs))
    assert table["b"] > 5 * table["b_stderr"] and table["b_unit"] == "A/N"
    without = dict(table, b=0.0)
    data = sim_log("fault_free_rough", 240.0, 103)[0]
    r_with = run(PitchCurrentStatic(calibration=table), data).residuals["current_a"]
    r_without = run(PitchCurrentStatic(calibration=without), data).residuals["current_a"]
    kurt = [np.nanmean((r / np.nanstd(r)) ** 4) for r in (r_with, r_without)]
    assert np.nanstd(r_with) < np.nanstd(r_without) and kurt[0] < kurt[1]
