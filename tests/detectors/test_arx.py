"""Dynamic pitch-current ARX detector: order search, coefficient recovery, detection."""

from __future__ import annotations

import numpy as np
import pytest

from mowerwatch.detectors.base import CalibrationData
from mowerwatch.detectors.pitch_current import (
    DEFAULT_A_A_PER_N,
    DEFAULT_F_A,
    PitchCurrentStatic,
)
from mowerwatch.detectors.pitch_current_arx import (
    PitchCurrentArxDetector,
    arx_regressors,
    run_lengths,
)
from mowerwatch.errors import CalibrationError
from mowerwatch.geometry import gravity_load_n
from mowerwatch.signals import FAULT_CODES
from mowerwatch.sim import simulate
from tests.detectors.detkit import assert_identical, random_cuts, run
from tests.detectors.synth import MASS_KG, ArxTruth, make_arx_log


def test_run_lengths_continue_across_batches() -> None:
    valid = np.array([True, True, False, True, True, True])
    np.testing.assert_array_equal(run_lengths(valid, carried=3), [4, 5, 0, 1, 2, 3])


def test_regressors_hold_negated_past_currents_delayed_inputs_and_a_constant() -> None:
    i_a = np.arange(10.0)
    u1 = 100.0 + np.arange(10.0)
    phi = arx_regressors(i_a, u1, np.array([6]), na=2, nb=2, nk=1)
    np.testing.assert_array_equal(phi, [[-5.0, -4.0, 105.0, 104.0, 1.0]])


@pytest.mark.slow
def test_fit_recovers_a_known_arx_model_within_its_standard_errors() -> None:
    truth = ArxTruth()  # na = 2, nb = 2, nk = 1
    logs = [make_arx_log(seed=s, duration_s=150.0, ground_a=0.0, arx=truth).chunks for s in (1, 2)]
    cal = PitchCurrentArxDetector.fit(CalibrationData(logs, mass_kg=MASS_KG))
    assert (cal["na"], cal["nb"], cal["nk"]) == (2, 2, 1)
    for key, true in (("a", truth.a), ("b_a_per_n", truth.b)):
        err = np.abs(np.asarray(cal[key]) - np.asarray(true))
        assert (err < 3.0 * np.asarray(cal[f"{key}_stderr"])).all(), key
    assert abs(cal["c_a"] - truth.c_a) < 3.0 * cal["c_a_stderr"]
    assert cal["residual_sigma_a"] == pytest.approx(truth.noise_a, rel=0.1)
    assert cal["b_a_per_n_unit"] == "A/N" and cal["n_samples"] > 3000


def test_uncalibrated_detector_is_the_thesis_static_model() -> None:
    det = PitchCurrentArxDetector()
    assert (det.na, det.nb, det.nk) == (0, 1, 0)
    pitch = np.deg2rad(np.array([-5.0, 0.0, 5.0]))  # uphill, level, downhill
    u1 = gravity_load_n(pitch, det.mass_kg)
    straight = np.array([True, True, True])
    res = det._predict(np.array([0.5, 0.5, 0.5]), u1, straight)
    np.testing.assert_allclose(res, 0.5 - (DEFAULT_A_A_PER_N * u1 + DEFAULT_F_A))
    assert res[0] < res[2]  # uphill needs more current, so less is left over


def _sim_calibration() -> dict[str, object]:
    logs = [simulate("fault_free_mixed", 200.0, seed=s).groups for s in (11, 12)]
    return PitchCurrentArxDetector.fit(CalibrationData(logs))


@pytest.fixture(scope="module")
def sim_cal() -> dict[str, object]:
    return _sim_calibration()


@pytest.mark.slow
@pytest.mark.parametrize(
    "scenario", ["lift_whole_driving", "lift_back_driving", "collision_driving"]
)
def test_arx_finds_the_first_simulated_event_while_driving(
    scenario: str, sim_cal: dict[str, object]
) -> None:
    res = simulate(scenario, 30.0, seed=2)
    out = run(PitchCurrentArxDetector(calibration=sim_cal), res.groups)
    event = res.truth[0]
    onsets = np.flatnonzero(out.alarm & ~np.concatenate(([False], out.alarm[:-1])))
    assert onsets.size and out.t_ns[onsets[0]] >= event.start_ns - 100_000_000
    assert (out.t_ns[onsets[0]] - event.start_ns) / 1e9 < 0.5
    label = FAULT_CODES[out.fault_code[onsets[0]]]
    assert label == ("collision" if scenario.startswith("collision") else scenario[:-8])


@pytest.mark.slow
def test_arx_steady_state_gain_matches_the_static_pitch_current_fit(
    sim_cal: dict[str, object],
) -> None:
    logs = [simulate("fault_free_mixed", 200.0, seed=s).groups for s in (11, 12)]
    static = PitchCurrentStatic.fit(CalibrationData(logs))
    gain = float(sim_cal["static_gain_a_per_n"])  # type: ignore[arg-type]
    gain_se = float(sim_cal["static_gain_a_per_n_stderr"])  # type: ignore[arg-type]
    assert abs(gain - static["a"]) < 4.0 * np.hypot(gain_se, static["a_stderr"])
    assert int(sim_cal["na"]) > 0  # type: ignore[call-overload]  # the PID makes it dynamic


def test_arx_stays_quiet_on_simulated_fault_free_mowing(sim_cal: dict[str, object]) -> None:
    res = simulate("fault_free_mixed", 150.0, seed=8)
    out = run(PitchCurrentArxDetector(calibration=sim_cal), res.groups)
    assert np.isfinite(out.residuals["current_a"]).sum() > 1000
    assert not out.alarm.any()


def test_arx_residual_recovers_after_a_fault_because_it_predicts_from_measured_current(
    sim_cal: dict[str, object],
) -> None:
    res = simulate("lift_whole_driving", 50.0, seed=2)
    out = run(PitchCurrentArxDetector(calibration=sim_cal), res.groups)
    first, second = res.truth[0], res.truth[1]
    r = out.residuals["current_a"]
    sigma_a = float(sim_cal["residual_sigma_a"])  # type: ignore[arg-type]
    hit = (out.t_ns >= first.start_ns) & (out.t_ns < first.start_ns + 1_000_000_000)
    after = (out.t_ns > first.end_ns + 3_000_000_000) & (out.t_ns < second.start_ns)
    assert np.nanmax(np.abs(r[hit])) > 6.0 * sigma_a
    assert np.isfinite(r[after]).sum() > 18
    assert np.nanmax(np.abs(r[after])) < 5.0 * sigma_a


def test_fit_without_straight_driving_names_what_is_missing() -> None:
    standing = simulate("fault_free_standing", 20.0, seed=1).groups
    with pytest.raises(CalibrationError, match="straight-driving"):
        PitchCurrentArxDetector.fit(CalibrationData([standing]))


def test_arx_output_does_not_depend_on_how_the_log_is_cut(sim_cal: dict[str, object]) -> None:
    groups = simulate("lift_back_driving", 30.0, seed=3).groups
    whole = run(PitchCurrentArxDetector(calibration=sim_cal), groups)
    assert whole.alarm.any()
    cut = run(PitchCurrentArxDetector(calibration=sim_cal), groups, random_cuts(groups, seed=4))
    assert_identical(whole, cut)
