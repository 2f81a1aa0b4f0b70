"""Each external force shows its thesis ch. 3 signature in the simulated signals."""

from __future__ import annotations

import numpy as np
import pytest

from mowerwatch.signals import G_M_S2, Fault, Group
from mowerwatch.sim import simulate
from mowerwatch.sim.events import SimEvent

from .helpers import first_seed, hold_window, measured_pitch_roll, window

DUR_S = 30.0
FREE_SPIN_A = 0.12  # well above the 0.06 A a free wheel needs, well below 0.28 A cruise


def _run(scenario: str, ok: object = lambda ev: True, **kw: object):  # type: ignore[no-untyped-def]
    seed = first_seed(scenario, DUR_S, ok)
    res = simulate(scenario, DUR_S, seed=seed, terrain="flat", **kw)  # type: ignore[arg-type]
    ev = res.plan.events[0]
    return res, ev


def _before(ev: SimEvent) -> tuple[float, float]:
    return ev.start_s - 3.0, ev.start_s - 0.2


@pytest.mark.parametrize("mode", ["standing", "driving"])
def test_front_lift_changes_pitch_while_the_imu_stays_at_its_height(mode: str) -> None:
    res, ev = _run(f"lift_front_{mode}", lambda e: e.size > 12.0)
    t = res.t_s(Group.IMU)
    pitch, _ = measured_pitch_roll(res)
    before, held = window(t, *_before(ev)), window(t, *hold_window(ev))
    d_pitch = np.degrees(pitch[held].mean() - pitch[before].mean())
    assert d_pitch < -0.6 * ev.size  # nose up = negative pitch
    z = res.states["z_m"]
    assert abs(z[held].mean() - z[before].mean()) < 0.01  # rotation about the rear axle
    # and the gravity vector tilts in the IMU: f_x = +g sin(|pitch|)
    acc_x = res.groups[Group.IMU].col("accel_x_m_s2")
    assert acc_x[held].mean() - acc_x[before].mean() > 0.5 * G_M_S2 * np.sin(np.radians(ev.size))


def test_back_lift_raises_the_imu_and_the_rear_wheels_spin_free() -> None:
    res, ev = _run("lift_back_driving", lambda e: e.size > 12.0)
    t, t_w = res.t_s(Group.IMU), res.t_s(Group.WHEELS)
    before, held = window(t, *_before(ev)), window(t, *hold_window(ev))
    z = res.states["z_m"]
    assert z[held].mean() - z[before].mean() > 0.4 * 0.4 * np.sin(np.radians(ev.size))
    pitch, _ = measured_pitch_roll(res)
    assert np.degrees(pitch[held].mean() - pitch[before].mean()) > 0.6 * ev.size  # nose down
    w = res.groups[Group.WHEELS]
    held_w, before_w = window(t_w, *hold_window(ev)), window(t_w, *_before(ev))
    speed = w.col("speed_left_rad_s")
    assert speed[held_w].mean() == pytest.approx(0.3 / 0.1225, rel=0.1)  # still at set speed
    cur = 0.5 * (w.col("current_left_a") + w.col("current_right_a"))
    assert cur[before_w].mean() > 0.2
    assert cur[held_w].mean() < FREE_SPIN_A


@pytest.mark.parametrize("mode", ["standing", "driving"])
def test_whole_lift_gives_a_vertical_pulse_without_tilt(mode: str) -> None:
    res, ev = _run(f"lift_whole_{mode}", lambda e: e.size > 0.1 and e.rise_s < 0.8)
    t = res.t_s(Group.IMU)
    acc_z = res.groups[Group.IMU].col("accel_z_m_s2")
    rising = window(t, ev.start_s, ev.start_s + ev.rise_s)
    # peak upward acceleration of a raised-cosine lift of height h over T: pi^2 h / (2 T^2)
    expected = np.pi**2 * ev.size / (2 * ev.rise_s**2)
    assert acc_z[rising].max() - G_M_S2 > 0.5 * expected
    pitch, roll = measured_pitch_roll(res)
    before, held = window(t, *_before(ev)), window(t, *hold_window(ev))
    assert abs(np.degrees(pitch[held].mean() - pitch[before].mean())) < 3.0
    assert abs(np.degrees(roll[held].mean() - roll[before].mean())) < 3.0
    if mode == "driving":
        w = res.groups[Group.WHEELS]
        t_w = res.t_s(Group.WHEELS)
        held_w = window(t_w, *hold_window(ev))
        cur = 0.5 * (w.col("current_left_a") + w.col("current_right_a"))
        assert cur[held_w].mean() < FREE_SPIN_A  # down to free-spin level


@pytest.mark.parametrize("side", ["left", "right"])
def test_side_lift_drops_the_lifted_wheels_current_and_rolls_the_body(side: str) -> None:
    res, ev = _run("lift_side_driving", lambda e: e.side == side and e.size > 10.0)
    t, t_w = res.t_s(Group.IMU), res.t_s(Group.WHEELS)
    _, roll = measured_pitch_roll(res)
    before, held = window(t, *_before(ev)), window(t, *hold_window(ev))
    d_roll = np.degrees(roll[held].mean() - roll[before].mean())
    sign = 1.0 if side == "left" else -1.0  # left side up = positive roll (REP-103)
    assert sign * d_roll > 0.6 * ev.size
    w = res.groups[Group.WHEELS]
    held_w = window(t_w, *hold_window(ev))
    lifted = w.col(f"current_{side}_a")[held_w].mean()
    other = w.col(f"current_{'right' if side == 'left' else 'left'}_a")[held_w].mean()
    assert lifted < FREE_SPIN_A
    assert other > lifted + 0.1


def test_driving_collision_gives_a_braking_spike_and_rising_currents() -> None:
    res, ev = _run("collision_driving", lambda e: abs(e.direction_rad) < 0.1)
    t, t_w = res.t_s(Group.IMU), res.t_s(Group.WHEELS)
    acc_x = res.groups[Group.IMU].col("accel_x_m_s2")
    before = window(t, *_before(ev))
    impact = window(t, ev.start_s, ev.start_s + 0.3)
    assert acc_x[impact].min() < acc_x[before].mean() - 2.0
    cur = 0.5 * (
        res.groups[Group.WHEELS].col("current_left_a")
        + res.groups[Group.WHEELS].col("current_right_a")
    )
    pushing = window(t_w, ev.start_s + 0.3, ev.end_s)
    assert cur[pushing].max() > cur[window(t_w, *_before(ev))].mean() + 0.3
    assert res.states["speed_m_s"][window(t, ev.start_s + 0.3, ev.end_s)].mean() < 0.1


def test_standing_collision_moves_the_mower_in_the_push_direction() -> None:
    res, ev = _run("collision_standing", lambda e: abs(e.direction_rad) > 2.8 and e.size > 0.5)
    t = res.t_s(Group.IMU)
    acc_x = res.groups[Group.IMU].col("accel_x_m_s2")
    hit = window(t, ev.start_s, ev.end_s)
    # pushed from behind: forward acceleration beyond anything standing still shows
    assert acc_x[hit].max() > acc_x[window(t, *_before(ev))].mean() + 2.0


def test_wheel_slip_keeps_wheel_speed_while_the_body_slows_and_current_drops() -> None:
    res, ev = _run("wheel_slip_driving", lambda e: e.side == "" and e.size < 0.1)
    t, t_w = res.t_s(Group.IMU), res.t_s(Group.WHEELS)
    slipping = (ev.start_s + 0.8, ev.end_s)
    w = res.groups[Group.WHEELS]
    speed = w.col("speed_left_rad_s")
    assert speed[window(t_w, *slipping)].mean() == pytest.approx(0.3 / 0.1225, rel=0.1)
    body = res.states["speed_m_s"]
    assert body[window(t, *slipping)].mean() < 0.15
    cur = 0.5 * (w.col("current_left_a") + w.col("current_right_a"))
    assert cur[window(t_w, *slipping)].mean() < cur[window(t_w, *_before(ev))].mean() - 0.1


def test_standing_wheel_slip_slides_the_mower_down_its_slope_with_wheels_still() -> None:
    seed = first_seed("wheel_slip_standing", DUR_S, lambda e: e.end_s - e.start_s > 1.5)
    res = simulate("wheel_slip_standing", DUR_S, seed=seed)
    ev = res.plan.events[0]
    t = res.t_s(Group.IMU)
    sliding = window(t, ev.start_s + 0.5, ev.end_s)
    assert np.abs(res.states["speed_m_s"][sliding]).max() > 0.05
    t_w = res.t_s(Group.WHEELS)
    wheels = res.groups[Group.WHEELS].col("speed_left_rad_s")[
        window(t_w, ev.start_s + 0.5, ev.end_s)
    ]
    body_as_wheel = np.abs(res.states["speed_m_s"][sliding]).max() / 0.1225
    assert np.abs(wheels).mean() < 0.5 * body_as_wheel


def test_every_fault_scenario_labels_its_events() -> None:
    for kind in Fault:
        if kind == Fault.EXTERNAL_FORCE:
            continue
        for mode in ("standing", "driving"):
            res = simulate(f"{kind.value}_{mode}", 25.0, seed=0)
            assert res.truth, f"{kind}_{mode} has no event"
            ev = res.truth[0]
            assert ev.kind == kind.value and ev.mode == mode
            assert res.t0_ns < ev.start_ns < ev.end_ns <= res.t0_ns + 25 * 10**9
            assert ev.size > 0 and ev.size_unit in ("deg", "m", "m_s", "ratio")
            assert (ev.side != "") == (kind == Fault.LIFT_SIDE) or kind == Fault.WHEEL_SLIP
