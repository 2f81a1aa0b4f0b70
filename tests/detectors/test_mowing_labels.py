"""Detection while mowing (issue 12): odometry_kf's labels when the wheels lose their grip
in a turn, and standstill's wheel channels at a stop on a slope."""

from __future__ import annotations

import math

import pytest

from mowerwatch.detectors import standstill as standstill_mod
from mowerwatch.detectors.odometry import kf_label
from mowerwatch.detectors.standstill import Standstill
from mowerwatch.signals import Fault
from tests.detectors.detkit import intervals, run, sim_calibration

TILT = math.radians(2.0)
TURN = {"vx": 0.3, "vy": 0.05, "dz": 0.3, "yaw_rate": 2.0}


def test_a_yaw_mismatch_with_the_body_turned_by_something_else_is_a_collision() -> None:
    assert kf_label(TURN, 0.0, 0.0, TILT) == Fault.COLLISION
    assert kf_label(TURN, 0.0, 0.0, TILT, wheels_turn_more=False) == Fault.COLLISION


@pytest.mark.parametrize(
    ("d_pitch_deg", "dz_ratio", "label"),
    [
        (1.6, 0.3, Fault.LIFT_BACK),  # nose down while the wheels spin free
        (0.5, 0.3, Fault.WHEEL_SLIP),  # below half the tilt: a slip on uneven ground
        (0.2, 0.7, Fault.LIFT_WHOLE),  # rising while the wheels spin free
        (0.2, 0.1, Fault.WHEEL_SLIP),  # neither: the wheels slide
        (-1.0, 0.1, Fault.WHEEL_SLIP),
    ],
)
def test_wheels_turning_more_than_the_body_name_the_lift_or_the_slip(
    d_pitch_deg: float, dz_ratio: float, label: Fault
) -> None:
    ratios = {**TURN, "dz": dz_ratio}
    got = kf_label(ratios, math.radians(d_pitch_deg), 0.0, TILT, wheels_turn_more=True)
    assert got == label


def test_an_impact_stays_a_collision_and_a_tilt_stays_a_lift() -> None:
    assert kf_label(TURN, 0.0, 0.0, TILT, impact=True, wheels_turn_more=True) == Fault.COLLISION
    side = kf_label(TURN, 0.0, math.radians(3.0), TILT, wheels_turn_more=True)
    assert side == Fault.LIFT_SIDE
    small = kf_label(TURN, 0.0, math.radians(1.5), TILT, wheels_turn_more=True)
    assert small == Fault.LIFT_SIDE  # one driven wheel up: it spins free as that side rises
    assert kf_label(TURN, 0.0, math.radians(1.5), TILT) == Fault.COLLISION


def test_standstill_ignores_the_creep_after_a_stop_on_a_steep_slope(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """fault_free_mowing on steep_rough, seed 1102: the mower stops at 98.7 s and its wheels
    creep by one encoder tick per sample for ~3 s (measured: 0.055 rad/s)."""
    from mowerwatch.sim import simulate

    res = simulate("fault_free_mowing", 110.0, seed=1102, terrain="steep_rough")
    cal = sim_calibration()["standstill"]
    t0 = res.t0_ns

    def slips() -> list[float]:
        out = run(Standstill(calibration=cal), res.groups)
        return [(iv.start_ns - t0) / 1e9 for iv in intervals(out) if iv.fault == "wheel_slip"]

    assert slips() == []
    # the same log with the wheels' old 0.5-sigma drift alarms as the mower creeps
    for c in ("wheel_left", "wheel_right"):
        monkeypatch.delitem(standstill_mod.MIN_DRIFT_SIGMA, c)
    assert any(98.7 < t < 104.0 for t in slips())
