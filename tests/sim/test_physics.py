"""Physics of the fault-free mower: gravity, slope current, speed loop, turning."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import median_filter
from scipy.signal import find_peaks

from mowerwatch.errors import SimulationError
from mowerwatch.geometry import gravity_load_n
from mowerwatch.signals import G_M_S2, Group
from mowerwatch.sim import simulate
from mowerwatch.sim.params import CAL_FLAT_CURRENT_A, CAL_SLOPE_A_PER_N, MowerParams
from mowerwatch.sim.terrain import TERRAINS, Terrain

from .helpers import mean_current_a, measured_pitch_roll, window


def _straight_mask(res: object, t_s: np.ndarray, settle_s: float = 3.0) -> np.ndarray:
    """Samples taken while told to drive straight, ``settle_s`` after the command began."""
    cmd = res.plan.cmd  # type: ignore[attr-defined]
    ok = np.zeros(len(t_s), dtype=bool)
    for i, c in enumerate(cmd):
        t_end = cmd[i + 1].t0_s if i + 1 < len(cmd) else np.inf
        if c.linear_m_s > 0 and c.angular_rad_s == 0:
            ok |= window(t_s, c.t0_s + settle_s, t_end)
    return ok


def test_specific_force_at_rest_is_g_on_plus_z() -> None:
    res = simulate("fault_free_standing", 10.0, seed=3)
    acc = res.groups[Group.IMU].cols("accel_x_m_s2", "accel_y_m_s2", "accel_z_m_s2")
    assert np.linalg.norm(acc, axis=1).mean() == pytest.approx(G_M_S2, abs=0.05)
    assert acc[:, 2].mean() > 9.7  # REP-145: +g on z when level
    gyro = res.groups[Group.IMU].cols("gyro_x_rad_s", "gyro_y_rad_s", "gyro_z_rad_s")
    assert np.abs(gyro.mean(axis=0)).max() < 0.02  # only the bias


def test_standing_signals_are_constant_apart_from_noise() -> None:
    res = simulate("fault_free_standing", 20.0, seed=1)
    w = res.groups[Group.WHEELS]
    assert np.all(w.cols("speed_left_rad_s", "speed_right_rad_s") == 0.0)
    assert w.col("current_left_a").std() < 0.02
    assert res.states["speed_m_s"].std() < 1e-3


def test_flat_cruise_current_matches_thesis_and_speed_is_held() -> None:
    res = simulate("fault_free_bumps", 120.0, seed=2, terrain="flat")
    t_w = res.t_s(Group.WHEELS)
    ok = _straight_mask(res, t_w)
    cur = mean_current_a(res)[ok]
    assert cur.mean() == pytest.approx(CAL_FLAT_CURRENT_A, abs=0.015)
    speed = res.groups[Group.WHEELS].col("speed_left_rad_s")[ok] * res.params.wheel_radius_m
    assert speed.mean() == pytest.approx(0.3, abs=0.01)


def test_static_pitch_current_fit_recovers_thesis_slope_and_offset() -> None:
    res = simulate("fault_free_slopes", 600.0, seed=4)
    t_w = res.t_s(Group.WHEELS)
    ok = _straight_mask(res, t_w)
    cur = mean_current_a(res)[ok]
    # with the true gravity load the fit is the model itself: a = r/(2 kt), F = F0 a
    true_load = res.wheel_states["gravity_load_n"][ok]
    h = np.column_stack([true_load, np.ones_like(true_load)])
    (a_true, f_true), *_ = np.linalg.lstsq(h, cur, rcond=None)
    assert a_true == pytest.approx(CAL_SLOPE_A_PER_N, rel=0.05)
    assert f_true == pytest.approx(CAL_FLAT_CURRENT_A, abs=0.01)
    # as the thesis did it: pitch from the IMU's own quaternion (its bias shifts F a little)
    pitch, _ = measured_pitch_roll(res)
    pitch_w = pitch[::10][: len(t_w)]
    assert np.ptp(np.degrees(pitch_w[ok])) > 15.0  # the hills really are hilly
    a_n = gravity_load_n(pitch_w, res.params.mass_kg)[ok]
    h = np.column_stack([a_n, np.ones_like(a_n)])
    (a_fit, f_fit), *_ = np.linalg.lstsq(h, cur, rcond=None)
    assert a_fit == pytest.approx(CAL_SLOPE_A_PER_N, rel=0.12)
    assert f_fit == pytest.approx(CAL_FLAT_CURRENT_A, abs=0.03)
    sigma = (cur - h @ np.array([a_fit, f_fit])).std()
    assert 0.015 < sigma < 0.06  # tens of mA, as in the thesis


def test_driving_uphill_needs_more_current_than_downhill() -> None:
    res = simulate("fault_free_slopes", 300.0, seed=5)
    t_w = res.t_s(Group.WHEELS)
    ok = _straight_mask(res, t_w)
    pitch, _ = measured_pitch_roll(res)
    pitch_w = pitch[::10][: len(t_w)]
    cur = mean_current_a(res)
    uphill = ok & (pitch_w < -np.radians(5.0))  # nose up
    downhill = ok & (pitch_w > np.radians(5.0))
    assert uphill.sum() > 50 and downhill.sum() > 50
    assert cur[uphill].mean() > cur[downhill].mean() + 0.2


def test_heavier_mower_needs_more_current_on_slopes() -> None:
    # seed 8: a run that climbs for a while (some seeds stay on gentle ground for 200 s)
    light = simulate("fault_free_slopes", 200.0, seed=8, mass_kg=9.0)
    heavy = simulate("fault_free_slopes", 200.0, seed=8, mass_kg=13.0)
    up_l = light.wheel_states["gravity_load_n"] > 10.0
    up_h = heavy.wheel_states["gravity_load_n"] > 10.0
    assert up_l.sum() > 100 and up_h.sum() > 100
    assert mean_current_a(heavy)[up_h].mean() > mean_current_a(light)[up_l].mean()


def test_turning_on_the_spot_runs_the_wheels_in_opposite_directions() -> None:
    res = simulate("fault_free_turns", 60.0, seed=1, terrain="flat")
    w = res.groups[Group.WHEELS]
    t_w = res.t_s(Group.WHEELS)
    spins = [c for c in res.plan.cmd if c.linear_m_s == 0 and c.angular_rad_s != 0]
    assert spins
    c = spins[0]
    i = int(np.searchsorted(t_w, c.t0_s + 1.5))
    left, right = w.col("speed_left_rad_s")[i], w.col("speed_right_rad_s")[i]
    assert np.sign(left) == -np.sign(right) == -np.sign(c.angular_rad_s)
    gz = res.groups[Group.IMU].col("gyro_z_rad_s")[i * 10]
    kin = res.params.wheel_radius_m * (right - left) / res.params.track_width_m  # eq. 2.5
    assert gz == pytest.approx(kin, abs=0.1)


def test_bump_pitches_nose_up_first_then_nose_down_one_wheelbase_later() -> None:
    res = simulate("fault_free_bumps", 200.0, seed=7)
    assert np.allclose(res.states["pitch_rad"], res.states["ground_pitch_rad"])  # no lift
    pitch_deg = np.degrees(res.states["ground_pitch_rad"])
    detrended = pitch_deg - median_filter(pitch_deg, 540)  # remove the hills (3 s median)
    # casters climb a root/tussock: nose up (negative pitch) ...
    nose_up, _ = find_peaks(-detrended, height=1.5, distance=180)
    driving = res.states["speed_m_s"] > 0.25
    lag = round(res.params.wheelbase_m / 0.3 * res.params.imu_rate_hz)
    nose_up = [i for i in nose_up if driving[i] and i + lag + 300 < len(detrended)]
    assert len(nose_up) >= 4
    # ... then the rear wheels climb it one wheelbase later: nose down
    later = np.mean([detrended[i + lag - 30 : i + lag + 30].max() for i in nose_up])
    control = np.mean([detrended[i + lag + 200 : i + lag + 260].max() for i in nose_up])
    assert later > 0.8
    assert later > control + 0.8


def test_parameters_outside_the_model_are_rejected() -> None:
    with pytest.raises(SimulationError, match="mass"):
        MowerParams(mass_kg=20.0)
    with pytest.raises(SimulationError, match="unknown simulator parameter"):
        simulate("fault_free_flat", 1.0, seed=0, wheel_count=4)
    with pytest.raises(SimulationError, match="unknown scenario"):
        simulate("lift_everything", 1.0, seed=0)
    with pytest.raises(SimulationError, match="unknown terrain"):
        simulate("fault_free_flat", 1.0, seed=0, terrain="moon")


def test_scalar_and_vectorised_terrain_heights_agree() -> None:
    terrain = Terrain(TERRAINS["rough"], seed=3, scenario="fault_free_rough")
    rng = np.random.default_rng(0)
    x, y = rng.uniform(-40, 40, 5000), rng.uniform(-40, 40, 5000)
    vec = terrain.height_m(x, y)
    scalar = np.array([terrain.height_at(a, b) for a, b in zip(x, y, strict=True)])
    np.testing.assert_allclose(scalar, vec, atol=1e-12)
    hills = Terrain(TERRAINS["rough"].scaled(0.0), seed=3, scenario="fault_free_rough")
    hills_only = hills.height_m(x, y)
    assert np.mean(vec != hills_only) > 0.02  # bumps cover a real share of the lawn
