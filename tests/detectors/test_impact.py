"""impact: collisions as a horizontal acceleration impulse."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from mowerwatch.detectors.base import CalibrationData
from mowerwatch.detectors.common import SettingsError
from mowerwatch.detectors.impact import ImpactCalibration, ImpactDetector
from mowerwatch.errors import CalibrationError
from mowerwatch.signals import Group, GroupChunk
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
    return rough_mowing_calibration("impact")


def test_settings_are_checked() -> None:
    with pytest.raises(SettingsError, match="reference_s"):
        ImpactDetector(reference_s=0.01, impulse_s=0.02)
    with pytest.raises(SettingsError, match="impulse_s"):
        ImpactDetector(impulse_s=0.0)


def test_a_slow_imu_still_gets_one_sample_windows() -> None:
    det = ImpactDetector(imu_rate_hz=20.0)  # 0.02 s is less than one sample at 20 Hz
    log, _ = make_log(20.0, seed=3, drive=((2.0, 18.0),))
    assert len(run(det, log)) > 0


def test_a_synthetic_spike_while_driving_is_a_collision_at_once() -> None:
    log, _ = make_log(30.0, seed=3, drive=((2.0, 28.0),), fault="collision", fault_t_s=15.0)
    out = run(ImpactDetector(), log)
    found = onsets_s(out, int(log[Group.IMU].t_ns[0]))
    assert [label for _, label in found] == ["collision"]
    assert 15.0 <= found[0][0] <= 15.05


def test_synthetic_driving_and_tilting_without_impact_give_no_alarm() -> None:
    for fault in ("", "lift_front", "lift_side"):
        log, _ = make_log(30.0, seed=4, drive=((2.0, 28.0),), fault=fault, fault_t_s=15.0)
        assert not run(ImpactDetector(), log).alarm.any(), fault


def test_calibration_round_trips_through_its_table() -> None:
    cal = _sim_cal()
    assert cal["impulse_peak_m_s2_unit"] == "m/s^2"
    assert 0.0 < cal["impulse_sigma_m_s2"] < cal["impulse_peak_m_s2"] < 5.0
    parsed = ImpactCalibration.from_table(cal)
    assert parsed.to_table() == cal
    det = ImpactDetector(calibration=parsed)
    assert det.peak_m_s2 == cal["impulse_peak_m_s2"]
    assert det.settings()["impulse_scale_m_s2"] == det.scale_m_s2


def test_fit_refuses_logs_without_attitude() -> None:
    log = sim_log("fault_free_flat", 20.0, 1)[0]
    imu = log[Group.IMU]
    cols = imu.values.copy()
    cols[:, 6:10] = np.nan  # quaternion
    broken = {**log, Group.IMU: GroupChunk(Group.IMU, imu.t_ns, cols)}
    with pytest.raises(CalibrationError, match="impact"):
        ImpactDetector.fit(CalibrationData([broken]))


def test_simulated_collisions_while_driving_are_found_within_a_tenth_of_a_second() -> None:
    det = ImpactDetector(calibration=_sim_cal())
    n = 0
    for seed in (1, 2, 3):
        data, truth, _ = sim_log("collision_driving", 30.0, seed)
        for event, hit in detections(run(det, data), truth):
            assert hit is not None, f"seed {seed}: collision at {event.size:.2f} m/s missed"
            assert hit.fault == "collision"
            assert (hit.start_ns - event.start_ns) / NS < 0.1
            n += 1
    assert n >= 3


def test_simulated_fault_free_mowing_with_turns_gives_no_alarm() -> None:
    det = ImpactDetector(calibration=_sim_cal())
    for scenario, seed in (("fault_free_mowing", 7), ("fault_free_bumps", 8)):
        data, truth, _ = sim_log(scenario, 180.0, seed)
        assert false_onsets(run(det, data), truth) == [], scenario


def test_output_does_not_depend_on_the_batch_cut() -> None:
    det = ImpactDetector(calibration=_sim_cal())
    data, _, _ = sim_log("collision_driving", 30.0, 2)
    whole = run(det, data)
    assert whole.alarm.any()
    assert_identical(whole, run(det, data, random_cuts(data, seed=9)))
