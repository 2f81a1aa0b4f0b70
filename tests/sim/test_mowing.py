"""The mowing scenarios: events in turns, arcs, at start and stop, in pauses, small lifts on
steep and rough ground, and fault-free mowing on every terrain (cheap, seeded)."""

from __future__ import annotations

import dataclasses
import math
from collections import Counter

import numpy as np
import pytest

from mowerwatch.signals import Fault, Group
from mowerwatch.sim import MowerParams, make_plan, simulate
from mowerwatch.sim.core import LOG_EPOCH_NS, Simulator
from mowerwatch.sim.events import (
    HULL_CENTRE_X_M,
    hull_closing_speed,
    hull_normal,
    hull_point,
)
from mowerwatch.sim.scenarios import FAULT_CASES, Plan
from mowerwatch.sim.suites import MOWING_TERRAINS, SUITES
from mowerwatch.sim.terrain import TERRAINS

from .helpers import hold_window, measured_pitch_roll, window


def _situation(plan: Plan, t_s: float) -> str:
    """What the mower is commanded to do at ``t_s``."""
    c = plan.cmd_at(t_s)
    if c.linear_m_s > 0.0:
        return "arc" if c.angular_rad_s != 0.0 else "straight"
    return "turn" if c.angular_rad_s != 0.0 else "stand"


@pytest.mark.parametrize("kind", FAULT_CASES)
def test_mowing_events_fall_in_turns_arcs_starts_stops_and_pauses(kind: Fault) -> None:
    seen: Counter[str] = Counter()
    for seed in range(10, 16):
        plan = make_plan(f"mowing_{kind.value}", 150.0, seed)
        assert len(plan.events) >= 4
        for ev in plan.events:
            seen[_situation(plan, ev.start_s)] += 1
            after = _situation(plan, ev.start_s + 0.5)
            if after != _situation(plan, ev.start_s):
                seen["change"] += 1  # a start or stop right after the onset
            mode = "standing" if _situation(plan, ev.start_s) == "stand" else "driving"
            assert ev.mode == mode
        starts = [ev.start_s for ev in plan.events]
        ends = [ev.end_s for ev in plan.events]
        assert all(b > a + 5.0 for a, b in zip(ends, starts[1:], strict=False))
    assert seen["straight"] and seen["turn"] and seen["arc"] and seen["change"]
    assert bool(seen["stand"]) == (kind != Fault.WHEEL_SLIP)


def test_mowing_lifts_reach_down_to_5_deg_and_3_cm() -> None:
    tilts = [
        ev.size
        for k in ("lift_front", "lift_back", "lift_side")
        for seed in range(10, 50)
        for ev in make_plan(f"mowing_{k}", 150.0, seed).events
    ]
    heights = [
        ev.size for seed in range(10, 50) for ev in make_plan("mowing_lift_whole", 150, seed).events
    ]
    assert min(tilts) >= 5.0 and min(tilts) < 6.0
    assert min(heights) >= 0.03 and min(heights) < 0.04


def test_back_lift_in_a_turn_on_a_steep_rough_slope_spins_the_wheels_free() -> None:
    seed = next(
        s
        for s in range(10, 110)
        if (p := make_plan("mowing_lift_back", 90.0, s)).events
        and any(_situation(p, e.start_s) == "turn" and e.size > 10 for e in p.events)
    )
    res = simulate("mowing_lift_back", 90.0, seed=seed, terrain="steep_rough")
    ev = next(
        e for e in res.plan.events if _situation(res.plan, e.start_s) == "turn" and e.size > 10
    )
    t_w = res.t_s(Group.WHEELS)
    w = res.groups[Group.WHEELS]
    cur = 0.5 * (np.abs(w.col("current_left_a")) + np.abs(w.col("current_right_a")))
    held = window(t_w, *hold_window(ev))
    before = window(t_w, ev.start_s - 0.6, ev.start_s - 0.05)
    assert cur[held].mean() < 0.6 * cur[before].mean()
    t = res.t_s(Group.IMU)
    pitch, _ = measured_pitch_roll(res)
    d = np.degrees(
        pitch[window(t, *hold_window(ev))].mean()
        - pitch[window(t, ev.start_s - 0.5, ev.start_s)].mean()
    )
    assert d > 0.5 * ev.size  # nose down


@pytest.mark.parametrize("terrain", MOWING_TERRAINS)
def test_fault_free_mowing_turns_pauses_and_terrain(terrain: str) -> None:
    res = simulate("fault_free_mowing", 240.0, seed=100, terrain=terrain)
    plan = res.plan
    assert not plan.events
    kinds = {_situation(plan, c.t0_s) for c in plan.cmd}
    assert {"straight", "turn", "arc", "stand"} <= kinds
    pitch, roll = measured_pitch_roll(res)
    tilt = np.degrees(np.maximum(np.abs(pitch), np.abs(roll)))
    steepest = TERRAINS[terrain].slope_max_deg
    assert np.percentile(tilt, 99) < steepest + 8.0
    if steepest >= 15.0:
        assert np.percentile(tilt, 99) > 0.4 * steepest  # it does climb and cross the hills


def test_mowing_suite_seeds_are_held_out_and_names_unique() -> None:
    _, entries = SUITES["mowing"]
    names = [e.file_name("bag") for e in entries]
    assert len(set(names)) == len(names)
    fault = {e.seed for e in entries if e.scenario.startswith("mowing_")}
    free = [e for e in entries if e.scenario == "fault_free_mowing"]
    assert min(fault) >= 10 and max(fault) < 100
    assert {e.terrain for e in free} == set(MOWING_TERRAINS)
    cal = {e.seed for e in free if e.seed < 200}
    held = {e.seed for e in free if e.seed >= 200}
    assert len(cal) == len(held) == len(MOWING_TERRAINS)
    assert not cal & held and not (cal | held) & fault


def test_mowing_tune_suite_shares_no_fault_or_held_out_seed_with_mowing() -> None:
    _, mowing = SUITES["mowing"]
    _, tune = SUITES["mowing_tune"]
    assert [e.scenario for e in tune] == [e.scenario for e in mowing]
    held = {e.seed for e in mowing if e.seed < 100 or e.seed >= 200}
    tune_own = {e.seed for e in tune if e.seed < 100 or e.seed >= 200}
    assert tune_own and not held & tune_own


def test_the_replicates_share_no_fault_or_held_out_seed_with_the_other_mowing_suites() -> None:
    _, mowing = SUITES["mowing"]
    names = ("mowing", "mowing_tune", "mowing_replicate", "mowing_replicate2")
    own = {}
    for name in names:
        _, entries = SUITES[name]
        assert [e.scenario for e in entries] == [e.scenario for e in mowing]
        assert [e.terrain for e in entries] == [e.terrain for e in mowing]
        own[name] = {e.seed for e in entries if e.seed < 100 or e.seed >= 200}
    for name in names:
        others = set().union(*(own[n] for n in names if n != name))
        assert own[name] and not own[name] & others, name


def test_a_collision_in_a_turn_on_the_spot_touches_the_leading_side_and_stops_the_turn() -> None:
    def static_turn_hit(plan: Plan) -> bool:
        return any(
            _situation(plan, e.start_s) == "turn" and e.obstacle_speed_m_s == 0.0
            for e in plan.events
        )

    seed = next(s for s in range(10, 60) if static_turn_hit(make_plan("mowing_collision", 60.0, s)))
    res = simulate("mowing_collision", 60.0, seed=seed, terrain="gentle")
    ev = next(
        e
        for e in res.plan.events
        if _situation(res.plan, e.start_s) == "turn" and e.obstacle_speed_m_s == 0.0
    )
    w_cmd = res.plan.cmd_at(ev.start_s).angular_rad_s
    # the contact point is on the side the nose swings to, 0.5-1.6 rad off the nose
    assert 0.5 <= ev.direction_rad * np.sign(w_cmd) <= 1.6
    truth = next(tr for tr in res.truth if abs(tr.start_ns / 1e9 - 1.7e9 - ev.start_s) < 0.2)
    contact_s = truth.start_ns / 1e9 - 1.7e9
    assert ev.start_s <= contact_s < ev.start_s + 0.1  # truth = first contact
    assert 0.05 < truth.size < 0.25  # the hull side closes at ~0.2 x the yaw rate
    t = res.t_s(Group.IMU)
    yaw_rate = res.states["yaw_rate_rad_s"]
    before = window(t, ev.start_s - 0.05, ev.start_s)
    against = window(t, contact_s + 0.3, ev.end_s)
    assert abs(yaw_rate[before].mean()) > 0.2  # it was turning ...
    assert abs(yaw_rate[against].mean()) < 0.1  # ... and the static obstacle stops the turn
    cur = np.abs(res.groups[Group.WHEELS].col("current_left_a"))
    t_w = res.t_s(Group.WHEELS)
    assert cur[window(t_w, contact_s + 0.3, ev.end_s)].max() > (
        cur[window(t_w, ev.start_s - 0.4, ev.start_s)].mean() + 0.3
    )  # the stalled wheel's current rises


def test_every_mowing_collision_is_labelled_from_its_first_contact() -> None:
    for terrain, seed in (("gentle", 10), ("slopes", 11), ("steep_rough", 14)):
        res = simulate("mowing_collision", 150.0, seed=seed, terrain=terrain)
        assert len(res.truth) == len(res.plan.events)
        for ev, tr in zip(res.plan.events, res.truth, strict=True):
            start_s = (tr.start_ns - LOG_EPOCH_NS) / 1e9
            assert ev.start_s <= start_s < ev.start_s + 0.3
            assert (tr.end_ns - LOG_EPOCH_NS) / 1e9 == pytest.approx(ev.end_s, abs=1e-6)
            assert tr.size >= 0.0


def test_a_collision_that_never_touches_the_hull_is_not_labelled() -> None:
    plan = make_plan("collision_standing", 20.0, seed=0)
    ev = plan.events[0]
    # a static obstacle beside a mower that stands still: no contact, no force, no label
    plan.events = [dataclasses.replace(ev, obstacle_speed_m_s=0.0)]
    assert [tr for c in Simulator(plan, MowerParams(), 0).chunks() for tr in c.truth] == []
    plan.events = [ev]
    assert len([tr for c in Simulator(plan, MowerParams(), 0).chunks() for tr in c.truth]) == 1


@pytest.mark.parametrize("direction", [0.0, 0.3, -0.8, 1.2, math.pi / 2, -2.5, math.pi])
def test_hull_normal_is_the_outline_normal_and_closing_speed_its_rate(direction: float) -> None:
    # the normal is a unit vector perpendicular to the outline's tangent, pointing outward
    nx, ny = hull_normal(direction)
    h = 1e-6
    (xa, ya), (xb, yb) = hull_point(direction - h), hull_point(direction + h)
    tx, ty = xb - xa, yb - ya
    px, py = hull_point(direction)
    assert math.hypot(nx, ny) == pytest.approx(1.0)
    assert (nx * tx + ny * ty) / math.hypot(tx, ty) == pytest.approx(0.0, abs=1e-6)
    assert nx * (px - HULL_CENTRE_X_M) + ny * py > 0.0
    # closing speed = rate of the hull point along that normal for a body moving at (v, w)
    # about the rear-axle midpoint (integrated over a small step in the world frame)
    for v, w in ((0.3, 0.0), (0.0, 0.7), (0.0, -0.6), (0.3, 0.4)):
        dt = 1e-6
        yaw = w * dt
        c, s = math.cos(yaw), math.sin(yaw)
        moved = (v * dt + c * px - s * py, s * px + c * py)
        rate = ((moved[0] - px) * nx + (moved[1] - py) * ny) / dt
        assert hull_closing_speed(direction, v, w) == pytest.approx(rate, abs=1e-5)


def test_a_static_obstacle_pushes_along_the_hull_normal_at_its_contact_point() -> None:
    plan = make_plan("collision_driving", 20.0, seed=0)
    ev = dataclasses.replace(plan.events[0], direction_rad=0.9, obstacle_speed_m_s=0.0)
    plan.events = [ev]
    sim = Simulator(plan, MowerParams(), 0)
    sim._s.hand[ev.start_s] = sim._anchor(ev, 0.0, 0.0, 0.0, 0.3)
    # the hull 5 mm past the surface along its normal, at rest: a pure spring force
    nx, ny = hull_normal(ev.direction_rad)
    fx, fy, mz = sim._obstacle(ev, ev.start_s + 0.05, 0.005 * nx, 0.005 * ny, 0.0, 0, 0, 0)
    assert math.hypot(fx, fy) == pytest.approx(20000.0 * 0.005, rel=1e-6)
    assert (fx, fy) == pytest.approx((-100.0 * nx, -100.0 * ny), rel=1e-6)  # inward normal
    px, py = hull_point(ev.direction_rad)
    assert mz == pytest.approx(px * fy - py * fx, rel=1e-6)  # applied at the contact point
    # moved away from the surface: no force (one-sided)
    assert sim._obstacle(ev, ev.start_s + 0.05, -0.01 * nx, -0.01 * ny, 0.0, 0, 0, 0) == (
        0.0,
        0.0,
        0.0,
    )
