"""pitch_lift: front / back lifts from the pitch change over short windows."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from mowerwatch.detectors.base import CalibrationData
from mowerwatch.detectors.common import SettingsError
from mowerwatch.detectors.pitch_lift import (
    PitchLiftCalibration,
    PitchLiftDetector,
    parse_windows_s,
)
from mowerwatch.detectors.running import WindowMin, WindowSums
from mowerwatch.errors import CalibrationError
from mowerwatch.signals import FAULT_CODES, Group, GroupChunk
from tests.detectors.detkit import (
    NS,
    assert_identical,
    detections,
    false_onsets,
    onsets_s,
    random_cuts,
    rough_mowing_calibration,
    run,
    sim_log,
)
from tests.detectors.synth import make_log


def _sim_cal() -> dict[str, Any]:
    """Fitted on 4 fault-free minutes over rough ground and 4 mowing with turns on slopes."""
    return rough_mowing_calibration("pitch_lift")


def test_window_sums_match_a_direct_sum_and_do_not_depend_on_the_cut() -> None:
    x = np.random.default_rng(1).standard_normal((50, 2))
    x[20, 1] = np.nan
    whole = WindowSums(5, 2)
    c, k = whole.extend(x)
    w = whole.windows(c, k, 5)
    assert np.isnan(w[:4]).all()  # not full yet
    np.testing.assert_allclose(w[10, 0], x[6:11, 0].sum())
    assert np.isnan(w[20:25, :]).any(axis=1).all()  # a window holding the NaN row
    assert np.isfinite(w[25]).all()
    parts = WindowSums(5, 2)
    pieces = []
    for lo, hi in ((0, 3), (3, 4), (4, 31), (31, 50)):
        c, k = parts.extend(x[lo:hi])
        pieces.append(parts.windows(c, k, 5))
    np.testing.assert_array_equal(np.vstack(pieces), w)


def test_windows_setting_is_parsed_and_checked() -> None:
    assert parse_windows_s("1.0, 0.25,0.5") == (0.25, 0.5, 1.0)
    with pytest.raises(SettingsError, match="windows_s"):
        PitchLiftDetector(windows_s="0,1")
    with pytest.raises(SettingsError, match="windows_s"):
        PitchLiftDetector(windows_s="fast")


@pytest.mark.parametrize(
    ("fault", "label"), [("lift_front", "lift_front"), ("lift_back", "lift_back")]
)
def test_a_synthetic_tilt_while_driving_is_found_with_its_side(fault: str, label: str) -> None:
    log, _ = make_log(
        30.0, seed=3, drive=((2.0, 28.0),), fault=fault, fault_t_s=15.0, fault_deg=10.0
    )
    out = run(PitchLiftDetector(), log)
    t0 = int(log[Group.IMU].t_ns[0])
    found = onsets_s(out, t0)
    assert found, "no alarm"
    onset, got = found[0]
    assert 15.0 <= onset <= 15.3  # the 0.3 s ramp passes the 6 deg threshold within it
    assert got == label
    assert all(14.9 <= s <= 17.5 for s, _ in found)  # nothing outside the lift


def test_a_synthetic_drive_over_a_rolling_lawn_gives_no_alarm() -> None:
    log, _ = make_log(40.0, seed=4, drive=((2.0, 38.0),), slope_deg=8.0, lawn_wavelength_m=4.0)
    out = run(PitchLiftDetector(), log)
    assert not out.alarm.any()


def test_calibration_round_trips_through_its_table() -> None:
    cal = _sim_cal()
    assert cal["dpitch_500ms_peak_up_rad_unit"] == "rad"
    assert 0.005 < cal["dpitch_1000ms_peak_up_rad"] < 0.2  # rough ground: a few degrees
    parsed = PitchLiftCalibration.from_table(cal)
    assert parsed.to_table() == cal
    det = PitchLiftDetector(calibration=parsed)
    assert det.peaks["dpitch_500ms_up"] == cal["dpitch_500ms_peak_up_rad"]
    assert det.scales["dpitch_500ms_up"] >= det.sigmas["dpitch_500ms"]


def test_fit_refuses_a_log_without_pitch_rate() -> None:
    log = sim_log("fault_free_flat", 20.0, 1)[0]
    imu = log[Group.IMU]
    cols = imu.values.copy()
    cols[:, 4] = np.nan  # gyro_y
    broken = {**log, Group.IMU: GroupChunk(Group.IMU, imu.t_ns, cols)}
    with pytest.raises(CalibrationError, match="pitch_lift"):
        PitchLiftDetector.fit(CalibrationData([broken]))


@pytest.mark.parametrize(("scenario", "label"), [("lift_front_driving", "lift_front")])
def test_a_simulated_front_lift_while_driving_is_found_fast(scenario: str, label: str) -> None:
    det = PitchLiftDetector(calibration=_sim_cal())
    for seed in (1, 2, 3):
        data, truth, _ = sim_log(scenario, 40.0, seed)
        out = run(det, data)
        for event, hit in detections(out, truth):
            assert hit is not None, f"seed {seed}: {event.size:.1f} deg missed"
            assert hit.fault == label
            assert (hit.start_ns - event.start_ns) / NS < 0.6


def test_simulated_fault_free_mowing_on_rough_ground_gives_no_alarm() -> None:
    det = PitchLiftDetector(calibration=_sim_cal())
    for scenario, seed in (("fault_free_mowing", 7), ("fault_free_bumps", 8)):
        data, truth, _ = sim_log(scenario, 180.0, seed)
        assert false_onsets(run(det, data), truth) == [], scenario


def test_output_does_not_depend_on_the_batch_cut() -> None:
    det = PitchLiftDetector(calibration=_sim_cal())
    data, _, _ = sim_log("lift_front_driving", 40.0, 2)
    whole = run(det, data)
    assert whole.alarm.any()
    assert_identical(whole, run(det, data, random_cuts(data, seed=9)))


def test_window_min_matches_a_direct_minimum_for_any_cut() -> None:
    x = np.random.default_rng(2).standard_normal((40, 3))
    whole = WindowMin(4, 3).update(x)
    assert np.isnan(whole[:3]).all()
    np.testing.assert_array_equal(whole[10], x[7:11].min(axis=0))
    cut = WindowMin(4, 3)
    parts = [cut.update(x[lo:hi]) for lo, hi in ((0, 2), (2, 2), (2, 9), (9, 40))]
    np.testing.assert_array_equal(np.vstack(parts), whole)


def test_a_short_root_like_nose_up_passes_only_the_fast_tier_threshold() -> None:
    """A 0.3 s nose-up of 4 deg that drops again at once: over the held tier's threshold
    (1.75 x 0.02 rad) while it lasts, but never for ``hold_s``; the fast tier's threshold
    (2 x 0.06 rad) is above it. Held, the same tilt alarms as a front lift."""
    cal = {
        **{f"dpitch_{ms}ms_peak_{s}_rad": 0.06 for ms in (250, 500, 1000) for s in ("up", "down")},
        **{f"dpitch_1000ms_peak_{s}_held_rad": 0.02 for s in ("up", "down")},
    }
    det = PitchLiftDetector(calibration=cal)
    n = 180 * 10
    t = np.arange(n, dtype=np.int64) * NS // 180
    gy = np.zeros(n)
    gy[900:954] = -np.radians(4.0) / 0.3  # 4 deg nose up over 0.3 s ...
    gy[954:972] = np.radians(4.0) / 0.1  # ... and down again in 0.1 s
    imu = np.zeros((n, 10))
    imu[:, 4] = gy
    imu[:, 6] = 1.0
    data = {Group.IMU: GroupChunk(Group.IMU, t, imu)}
    assert not run(det, data).alarm.any()
    gy[954:972] = 0.0  # held: the nose stays up
    imu[:, 4] = gy
    out = run(det, {Group.IMU: GroupChunk(Group.IMU, t, imu)})
    assert set(out.fault_code[out.alarm].tolist()) == {FAULT_CODES.index("lift_front")}


def test_a_nose_up_while_turning_on_the_spot_is_not_tested() -> None:
    """The same held 10 deg nose-up alarms on a straight leg but not while the command is a
    turn on the spot and the body yaws (a wheel climbing a root as the mower pivots)."""
    n = 180 * 10
    t = np.arange(n, dtype=np.int64) * NS // 180
    imu = np.zeros((n, 10))
    imu[900:954, 4] = -np.radians(10.0) / 0.3
    imu[:, 6] = 1.0
    ct = t[::18]
    cmd = np.zeros((ct.shape[0], 2))
    cmd[:, 0] = 0.3
    straight = {
        Group.IMU: GroupChunk(Group.IMU, t, imu.copy()),
        Group.CMD: GroupChunk(Group.CMD, ct, cmd.copy()),
    }
    assert run(PitchLiftDetector(), straight).alarm.any()
    cmd[:, 0] = 0.0
    cmd[:, 1] = 0.8
    imu[:, 5] = 0.8  # yawing at the commanded rate
    spinning = {Group.IMU: GroupChunk(Group.IMU, t, imu), Group.CMD: GroupChunk(Group.CMD, ct, cmd)}
    out = run(PitchLiftDetector(), spinning)
    assert not out.alarm.any()
    assert_identical(out, run(PitchLiftDetector(), spinning, random_cuts(spinning, seed=3)))


def _spin_log(nose_deg: float) -> dict[Group, GroupChunk]:
    """10 s turning on the spot at 0.8 rad/s; at 5 s the nose goes up (``nose_deg`` > 0)
    or down by ``abs(nose_deg)`` over 0.3 s and stays there."""
    n = 180 * 10
    t = np.arange(n, dtype=np.int64) * NS // 180
    imu = np.zeros((n, 10))
    imu[900:954, 4] = -np.radians(nose_deg) / 0.3
    imu[:, 5] = 0.8
    imu[:, 6] = 1.0
    ct = t[::18]
    cmd = np.zeros((ct.shape[0], 2))
    cmd[:, 1] = 0.8
    return {Group.IMU: GroupChunk(Group.IMU, t, imu), Group.CMD: GroupChunk(Group.CMD, ct, cmd)}


def test_a_turn_on_the_spot_is_tested_nose_up_against_its_own_peaks() -> None:
    """Calibrated with spin peaks, a held 10 deg nose-up in a turn is a front lift when the
    turns' own peaks times ``spin_margin`` (3) are below it, not when they are above; the
    nose-down side stays untested in turns."""
    drive = {
        **{f"dpitch_{ms}ms_peak_{s}_rad": 0.06 for ms in (250, 500, 1000) for s in ("up", "down")},
        **{f"dpitch_1000ms_peak_{s}_held_rad": 0.04 for s in ("up", "down")},
    }

    def with_spin(peak_rad: float) -> dict[str, float]:
        return {**drive, **{k.replace("_rad", "_spin_rad"): peak_rad for k in drive}}

    calm = PitchLiftDetector(calibration=with_spin(0.05))  # 3 x 0.05 rad = 8.6 deg
    assert calm.spin_factor["dpitch_1000ms_up"] == pytest.approx(2.0 * 0.06 / (3.0 * 0.05))
    assert calm.spin_factor["dpitch_1000ms_up_held"] == pytest.approx(1.75 * 0.04 / 0.15)
    assert calm.spin_factor["dpitch_1000ms_down"] == 0.0
    quiet = PitchLiftDetector(calibration=with_spin(0.01))
    assert quiet.spin_factor["dpitch_1000ms_up"] == 1.0  # never finer than driving
    out = run(calm, _spin_log(10.0))
    assert set(out.fault_code[out.alarm].tolist()) == {FAULT_CODES.index("lift_front")}
    log = _spin_log(10.0)
    assert_identical(out, run(calm, log, random_cuts(log, seed=4)))
    assert not run(calm, _spin_log(-10.0)).alarm.any()  # nose down: not tested in turns
    rough = PitchLiftDetector(calibration=with_spin(0.08))  # 3 x 0.08 rad = 13.8 deg
    assert not run(rough, _spin_log(10.0)).alarm.any()


def test_fit_writes_spin_peaks_only_with_enough_turning() -> None:
    data = _spin_log(0.0)
    imu = data[Group.IMU]
    values = imu.values.copy()
    values[:, 4] = np.random.default_rng(5).normal(0.0, 0.01, imu.values.shape[0])
    noisy = {**data, Group.IMU: GroupChunk(Group.IMU, imu.t_ns, values)}
    fitted = PitchLiftDetector.fit(CalibrationData([noisy]))
    assert fitted["spin_s"] == pytest.approx(10.0, abs=0.1)
    assert fitted["dpitch_1000ms_peak_up_held_spin_rad"] > 0.0
    # only 10 s of the log can be turning; without commands nothing is
    no_cmd = {Group.IMU: noisy[Group.IMU]}
    fitted = PitchLiftDetector.fit(CalibrationData([no_cmd]))
    assert fitted["spin_s"] == 0.0
    assert not any(k.endswith("_spin_rad") for k in fitted)
