"""Odometry detectors: gravity removal, eq. 4.6 integration, the velocity Kalman filter."""

from __future__ import annotations

import numpy as np
import pytest

from mowerwatch.detectors.base import CalibrationData, DetectorOutput
from mowerwatch.detectors.common import MowerGeometry
from mowerwatch.detectors.odometry import (
    DEFAULT_KF_SIGMA,
    MODES,
    WHEEL_DELAY_MIN_GAIN,
    OdometryDetector,
    OdometryKalmanDetector,
    wheel_delay_s,
)
from mowerwatch.engine.batching import make_chunk
from mowerwatch.errors import CalibrationError, ConfigError
from mowerwatch.geometry import QUAT_FIELDS, gravity_free_accel, pitch_roll_rad
from mowerwatch.signals import (
    FAULT_CODES,
    G_M_S2,
    GROUP_FIELDS,
    TRACK_WIDTH_M,
    WHEEL_RADIUS_M,
    F64Array,
    Group,
    GroupChunk,
    I64Array,
)
from mowerwatch.sim import simulate
from tests.detectors.detkit import assert_identical, random_cuts, run
from tests.detectors.synth import make_arx_log, make_log

T0 = 1_000_000_000
WHEEL_COLS = GROUP_FIELDS[Group.WHEELS]


def test_gravity_free_accel_is_zero_for_a_mower_resting_nose_down() -> None:
    pitch = np.deg2rad(10.0)
    quat = np.array([[np.cos(pitch / 2), 0.0, np.sin(pitch / 2), 0.0]])
    # REP-145 specific force at rest: world up in body axes times g
    f = G_M_S2 * np.array([[-np.sin(pitch), 0.0, np.cos(pitch)]])
    np.testing.assert_allclose(gravity_free_accel(f, quat), 0.0, atol=1e-12)
    p, r = pitch_roll_rad(quat)
    assert p[0] == pytest.approx(pitch)  # positive pitch = nose down
    assert r[0] == pytest.approx(0.0)


def _still_imu(accel_extra: tuple[float, float, float], seconds: float) -> dict[Group, GroupChunk]:
    n = int(seconds * 180)
    t = T0 + np.arange(n, dtype=np.int64) * 5_555_556
    cols = {
        "quat_w": np.ones(n),
        "quat_x": np.zeros(n),
        "quat_y": np.zeros(n),
        "quat_z": np.zeros(n),
        "accel_x_m_s2": np.full(n, accel_extra[0]),
        "accel_y_m_s2": np.full(n, accel_extra[1]),
        "accel_z_m_s2": np.full(n, G_M_S2 + accel_extra[2]),
    }
    return {Group.IMU: make_chunk(Group.IMU, t, cols)}


def test_plain_integrator_follows_eq_4_6_for_a_constant_acceleration() -> None:
    cal = {"accel_bias_m_s2": [0.0, 0.0, 0.0]}
    det = OdometryDetector(calibration=cal)
    out = run(det, _still_imu((0.0, 0.2, -0.1), 2.0))
    elapsed_s = (out.t_ns - out.t_ns[0]) / 1e9
    np.testing.assert_allclose(out.residuals["vy_m_s"], 0.2 * elapsed_s, atol=1e-6)
    np.testing.assert_allclose(out.residuals["vz_m_s"], -0.1 * elapsed_s, atol=1e-6)


def test_leaky_integrator_settles_at_acceleration_times_time_constant() -> None:
    det = OdometryDetector(leak_tau_s=0.5, calibration={"accel_bias_m_s2": [0.0, 0.0, 0.0]})
    out = run(det, _still_imu((0.0, 0.2, 0.0), 5.0))
    assert out.residuals["vy_m_s"][-1] == pytest.approx(0.2 * 0.5, rel=0.01)


def test_plain_integrator_removes_the_bias_learned_from_the_first_standing_seconds() -> None:
    det = OdometryDetector(bias_window_s=1.0, settle_s=0.2)
    imu = _still_imu((0.05, 0.07, -0.03), 4.0)
    cmd = make_chunk(
        Group.CMD,
        np.array([T0 - 1], dtype=np.int64),
        {"linear_m_s": np.zeros(1), "angular_rad_s": np.zeros(1)},
    )
    out = run(det, {**imu, Group.CMD: cmd})
    vy = out.residuals["vy_m_s"]
    assert np.isnan(vy[:100]).all()  # no bias yet: no residual
    np.testing.assert_allclose(vy[np.isfinite(vy)], 0.0, atol=1e-9)


def test_plain_integrator_learns_its_bias_from_a_standstill_shorter_than_its_window() -> None:
    det = OdometryDetector(bias_window_s=2.0, bias_min_s=0.5, settle_s=0.2)
    imu = _still_imu((0.05, 0.07, -0.03), 4.0)
    # stands still for 1 s (0.8 s settled), then a drive command; the IMU stays still
    cmd = make_chunk(
        Group.CMD,
        np.array([T0 - 1, T0 + 1_000_000_000], dtype=np.int64),
        {"linear_m_s": np.array([0.0, 0.3]), "angular_rad_s": np.zeros(2)},
    )
    groups = {**imu, Group.CMD: cmd}
    out = run(det, groups)
    vy = out.residuals["vy_m_s"]
    elapsed_s = (out.t_ns - T0) / 1e9
    assert np.isnan(vy[elapsed_s < 0.99]).all()
    assert np.isfinite(vy[elapsed_s > 1.01]).all()  # not blind for the rest of the log
    np.testing.assert_allclose(vy[elapsed_s > 1.01], 0.0, atol=1e-9)
    for seed in (1, 2):
        assert_identical(
            out,
            run(
                OdometryDetector(bias_window_s=2.0, bias_min_s=0.5, settle_s=0.2),
                groups,
                random_cuts(groups, seed=seed),
            ),
        )


def _stop_go_stop(accel_y_m_s2: float) -> dict[Group, GroupChunk]:
    """6 s of IMU at rest plus ``accel_y_m_s2`` across (a bias), 0.1 m/s^2 more across while
    a drive command runs (1.5-3.5 s), standing commands before and after."""
    imu = _still_imu((0.0, accel_y_m_s2, 0.0), 6.0)[Group.IMU]
    elapsed_s = (imu.t_ns - T0) / 1e9
    names = ("quat_w", "quat_x", "quat_y", "quat_z", "accel_x_m_s2", "accel_z_m_s2")
    cols = {c: imu.col(c) for c in names}
    driving = (elapsed_s >= 1.5) & (elapsed_s < 3.5)
    cols["accel_y_m_s2"] = imu.col("accel_y_m_s2") + np.where(driving, 0.1, 0.0)
    t_cmd = T0 + np.arange(60, dtype=np.int64) * 100_000_000  # 10 Hz, never stale
    drive_cmd = (t_cmd >= T0 + 1_500_000_000) & (t_cmd < T0 + 3_500_000_000)
    cmd = make_chunk(
        Group.CMD,
        t_cmd,
        {"linear_m_s": np.where(drive_cmd, 0.3, 0.0), "angular_rad_s": np.zeros(60)},
    )
    return {Group.IMU: make_chunk(Group.IMU, imu.t_ns, cols), Group.CMD: cmd}


def test_zero_velocity_update_uses_the_logs_own_bias_and_restarts_at_each_standstill() -> None:
    # the calibrated bias (zero) is another power-up's: this log's is 0.05 m/s^2 across
    cal = {"accel_bias_m_s2": [0.0, 0.0, 0.0]}
    groups = _stop_go_stop(0.05)
    elapsed_s = (groups[Group.IMU].t_ns - T0) / 1e9
    zupt = run(OdometryDetector(calibration=cal, zero_at_standstill=True), groups)
    zupt = zupt.residuals["vy_m_s"]
    thesis = run(OdometryDetector(calibration=cal), groups)
    # one integral: the bias error and the drive's 0.2 m/s stay in it for good
    assert thesis.residuals["vy_m_s"][-1] == pytest.approx(0.05 * 6.0 + 0.1 * 2.0, rel=0.01)
    # the first standstill (settled 0.5-1.5 s) gives the bias, then only the drive counts
    drive = (elapsed_s > 1.51) & (elapsed_s < 3.5)
    np.testing.assert_allclose(zupt[drive], 0.1 * (elapsed_s[drive] - 1.5), atol=0.003)
    # back to zero once the next standstill has settled (3.5 s + settle_s 0.5 s)
    np.testing.assert_allclose(zupt[elapsed_s > 4.01], 0.0, atol=1e-9)
    assert zupt[(elapsed_s > 3.6) & (elapsed_s < 3.9)].min() > 0.19  # not before
    for seed in (1, 2):
        det = OdometryDetector(calibration=cal, zero_at_standstill=True)
        cut = run(det, groups, random_cuts(groups, seed=seed))
        np.testing.assert_array_equal(cut.residuals["vy_m_s"], zupt)


def test_plain_integrator_drifts_on_fault_free_mowing_as_the_thesis_found() -> None:
    res = simulate("fault_free_mixed", 60.0, seed=5)
    vy = run(OdometryDetector(), res.groups).residuals["vy_m_s"]
    assert np.nanmax(np.abs(vy)) > 0.1  # m/s of lateral "velocity" that is not there
    leaky = run(OdometryDetector(leak_tau_s=1.0, zero_at_standstill=False), res.groups).residuals[
        "vy_m_s"
    ]
    assert np.nanmax(np.abs(leaky)) < np.nanmax(np.abs(vy)) / 3


SIM_CASES = [
    ("lift_whole_driving", {"lift_whole"}),
    ("lift_back_driving", {"lift_back"}),
    ("lift_side_driving", {"lift_side"}),
    ("collision_driving", {"collision", "wheel_slip"}),
    ("lift_whole_standing", {"lift_whole"}),
    ("collision_standing", {"collision", "lift_front", "lift_back"}),
]


@pytest.mark.parametrize("scenario, labels", SIM_CASES)
def test_kalman_odometry_finds_the_first_simulated_event_within_a_quarter_second(
    scenario: str, labels: set[str]
) -> None:
    res = simulate(scenario, 30.0, seed=1)
    out = run(OdometryKalmanDetector(), res.groups)
    event = res.truth[0]
    onsets = np.flatnonzero(out.alarm & ~np.concatenate(([False], out.alarm[:-1])))
    assert onsets.size and out.t_ns[onsets[0]] >= event.start_ns - 100_000_000  # none before
    delay_s = (out.t_ns[onsets[0]] - event.start_ns) / 1e9
    assert delay_s < 0.3
    assert FAULT_CODES[out.fault_code[onsets[0]]] in labels


@pytest.mark.parametrize(
    "scenario, label", [("collision_standing", "collision"), ("wheel_slip_standing", "wheel_slip")]
)
def test_kalman_odometry_tells_a_push_from_a_slide_by_the_acceleration_spike(
    scenario: str, label: str
) -> None:
    # seed 1: a push straight from behind (no turn) and a slow slide down a steep slope
    res = simulate(scenario, 30.0, seed=1)
    out = run(OdometryKalmanDetector(), res.groups)
    onsets = np.flatnonzero(out.alarm & ~np.concatenate(([False], out.alarm[:-1])))
    first = onsets[out.t_ns[onsets] >= res.truth[0].start_ns - 100_000_000][0]
    assert FAULT_CODES[out.fault_code[first]] == label


def _wheels_turning_alone(at_s: float) -> dict[Group, GroupChunk]:
    """A straight drive from 6 s (standing before) whose wheels say 0.15 rad/s of yaw that
    the gyro does not see for 0.4 s from ``at_s`` (a wheel slide), forward speed unchanged."""
    groups, _ = make_log(drive=((6.0, 26.0),), seed=3)
    w = groups[Group.WHEELS]
    elapsed_s = w.t_ns / 1e9
    d = 0.15 * TRACK_WIDTH_M / (2.0 * WHEEL_RADIUS_M)  # rad/s on each wheel, opposite ways
    slide = np.where((elapsed_s >= at_s) & (elapsed_s < at_s + 0.4), d, 0.0)
    cols = {c: w.col(c) for c in ("current_left_a", "current_right_a")}
    cols["speed_left_rad_s"] = w.col("speed_left_rad_s") - slide
    cols["speed_right_rad_s"] = w.col("speed_right_rad_s") + slide
    return {**groups, Group.WHEELS: make_chunk(Group.WHEELS, w.t_ns, cols)}


@pytest.mark.parametrize(
    "at_s, yaw_while_starting, alarms",
    [(6.2, False, False), (6.2, True, True), (16.2, False, True)],
)
def test_kalman_odometry_does_not_test_the_yaw_rate_as_a_straight_run_starts(
    at_s: float, yaw_while_starting: bool, alarms: bool
) -> None:
    # 0.2 s into the run (the 'starting' mode: its first settle_s = 1 s) the yaw rate is not
    # tested; 10 s into it (driving) the same mismatch crosses the threshold (the synthetic
    # log's IMU does not see the start-up acceleration, so vx alarms as the run starts)
    def yaw_ratio(out: DetectorOutput) -> float:
        return float(np.nanmax(out.statistics["yaw_rate"] / out.thresholds["yaw_rate"]))

    det = OdometryKalmanDetector(yaw_while_starting=yaw_while_starting)
    assert yaw_ratio(run(OdometryKalmanDetector(), _wheels_turning_alone(40.0))) < 0.5
    assert (yaw_ratio(run(det, _wheels_turning_alone(at_s))) > 1.0) == alarms


def _bump_launch(at_s: float) -> dict[Group, GroupChunk]:
    """A straight drive (6-26 s) launched by a bump at ``at_s``: 0.1 s falling at 3.5 m/s^2
    while both wheels, unloaded, spin 1.5 rad/s faster, then 0.1 s of landing (+3.5 m/s^2)."""
    groups, _ = make_log(drive=((6.0, 26.0),), seed=4)
    imu, w = groups[Group.IMU], groups[Group.WHEELS]
    t_imu, t_w = imu.t_ns / 1e9, w.t_ns / 1e9
    fall = (t_imu >= at_s) & (t_imu < at_s + 0.1)
    land = (t_imu >= at_s + 0.1) & (t_imu < at_s + 0.2)
    names = [c for c in GROUP_FIELDS[Group.IMU] if c != "accel_z_m_s2"]
    cols = {c: imu.col(c) for c in names}
    cols["accel_z_m_s2"] = imu.col("accel_z_m_s2") - 3.5 * fall + 3.5 * land
    spin = np.where((t_w >= at_s) & (t_w < at_s + 0.1), 1.5, 0.0)
    wcols = {c: w.col(c) for c in ("current_left_a", "current_right_a")}
    wcols["speed_left_rad_s"] = w.col("speed_left_rad_s") + spin
    wcols["speed_right_rad_s"] = w.col("speed_right_rad_s") + spin
    return {
        **groups,
        Group.IMU: make_chunk(Group.IMU, imu.t_ns, cols),
        Group.WHEELS: make_chunk(Group.WHEELS, w.t_ns, wcols),
    }


@pytest.mark.parametrize("unloaded_accel_m_s2, quiet", [(2.5, True), (1e9, False)])
def test_kalman_odometry_does_not_compare_with_wheels_off_the_ground(
    unloaded_accel_m_s2: float, quiet: bool
) -> None:
    # the wheel periods in free fall get no wheel update: the landing cancels the launch in
    # the prediction, and the spinning wheels are not compared (1e9: never unloaded); every
    # channel at the 1.25 margin, where the ungated launch crosses (at 1.5 it peaks at 0.98)
    flat = dict.fromkeys(("vy_tail_factor", "dz_tail_factor", "yaw_rate_tail_factor"), 1.0)
    det = OdometryKalmanDetector(unloaded_accel_m_s2=unloaded_accel_m_s2, **flat)
    out = run(det, _bump_launch(16.0))
    t_s = out.t_ns / 1e9
    near = (t_s > 15.5) & (t_s < 17.5)
    peak = max(
        float(np.nanmax((out.statistics[c] / out.thresholds[c])[near])) for c in out.statistics
    )
    assert (peak < 1.0) == quiet
    assert out.alarm[near].any() != quiet


@pytest.mark.parametrize("scenario", ["fault_free_mixed", "fault_free_rough"])
def test_kalman_odometry_stays_quiet_on_simulated_fault_free_mowing(scenario: str) -> None:
    res = simulate(scenario, 120.0, seed=7)
    out = run(OdometryKalmanDetector(), res.groups)
    assert len(out) > 2000
    assert not out.alarm.any()


def test_kalman_fit_recovers_the_accelerometer_bias_and_the_channel_spreads() -> None:
    logs = [make_arx_log(seed=s, duration_s=40.0, stand_s=10.0).chunks for s in (31, 32)]
    cal = OdometryKalmanDetector.fit(CalibrationData(logs))
    true_bias = np.array([0.03, -0.02, 0.05])
    err = np.abs(np.asarray(cal["accel_bias_m_s2"]) - true_bias)
    assert (err < 4 * np.asarray(cal["accel_bias_m_s2_stderr"])).all()
    for c in ("vx", "vy", "dz"):
        for mode in ("standing", "driving"):
            assert 0 < cal[f"{c}_{mode}_sigma"] <= cal[f"{c}_{mode}_peak"]
    # the synthetic IMU has more vibration while driving than while standing
    assert cal["vx_driving_sigma"] > cal["vx_standing_sigma"]
    det = OdometryKalmanDetector(calibration=cal)
    assert det.settings()["calibrated"] is True
    assert not run(det, make_arx_log(seed=33).chunks).alarm.any()


def test_kalman_fit_without_a_standing_segment_learns_the_bias_online() -> None:
    # a robot that never stands still in its log (e.g. a public Husky bag): the bias starts
    # at zero (the filter learns it in bias_learn_s) and the driving spreads are still fitted
    log = make_arx_log(seed=3, duration_s=10.0, stand_s=0.2).chunks
    with pytest.raises(CalibrationError, match="standing-still"):
        OdometryDetector.fit(CalibrationData([log]))
    out = OdometryKalmanDetector.fit(CalibrationData([log]))
    assert out["accel_bias_m_s2"] == [0.0, 0.0, 0.0]
    assert out["vx_driving_sigma"] > 0 and out["vx_driving_sigma"] != DEFAULT_KF_SIGMA["vx"][1]


def _wheels_stamped_late(
    groups: dict[Group, GroupChunk], delay_s: float
) -> dict[Group, GroupChunk]:
    """``groups`` with every wheel message stamped ``delay_s`` later than the motion it
    describes (as a robot whose odometry leaves its controller late)."""
    w = groups[Group.WHEELS]
    late = GroupChunk(Group.WHEELS, w.t_ns + round(delay_s * 1e9), w.values)
    return {**groups, Group.WHEELS: late}


def test_wheel_delay_is_found_and_zero_when_there_is_none() -> None:
    groups = simulate("fault_free_mowing", 90.0, seed=3, terrain="gentle").groups
    geo = MowerGeometry()
    assert wheel_delay_s([dict(groups)], geo)[0] == 0.0
    delay, gain = wheel_delay_s([_wheels_stamped_late(dict(groups), 0.25)], geo)
    assert abs(delay - 0.25) <= 1.0 / 180.0 + 1e-9
    assert gain > WHEEL_DELAY_MIN_GAIN
    # wheels stamped early (the IMU behind them) are not searched: that would need IMU rows
    # from after each wheel sample
    assert wheel_delay_s([_wheels_stamped_late(dict(groups), -0.25)], geo)[0] == 0.0


def test_a_negative_wheel_delay_is_refused() -> None:
    with pytest.raises(ConfigError, match="wheel_delay_s"):
        OdometryKalmanDetector(calibration={"wheel_delay_s": -0.1})


def test_a_fitted_wheel_delay_realigns_the_yaw_test_and_keeps_cut_invariance() -> None:
    groups = _wheels_stamped_late(
        dict(simulate("fault_free_mowing", 60.0, seed=4, terrain="gentle").groups), 0.25
    )
    plain = run(OdometryKalmanDetector(), groups)
    aligned = run(OdometryKalmanDetector(calibration={"wheel_delay_s": 0.25}), groups)
    rms = {
        k: float(np.sqrt(np.nanmean(o.residuals["yaw_rate_rad_s"] ** 2)))
        for k, o in (("plain", plain), ("aligned", aligned))
    }
    assert rms["aligned"] < 0.5 * rms["plain"]
    for seed in (1, 2):
        cut = run(
            OdometryKalmanDetector(calibration={"wheel_delay_s": 0.25}),
            groups,
            random_cuts(groups, seed=seed),
        )
        assert_identical(aligned, cut)


@pytest.mark.parametrize("cls", [OdometryDetector, OdometryKalmanDetector])
def test_odometry_output_does_not_depend_on_how_the_log_is_cut(
    cls: type[OdometryDetector] | type[OdometryKalmanDetector],
) -> None:
    groups = simulate("lift_back_standing", 25.0, seed=4).groups
    whole = run(cls(), groups)
    assert np.isfinite(next(iter(whole.residuals.values()))).sum() > 200
    for seed in (1, 2):
        assert_identical(whole, run(cls(), groups, random_cuts(groups, seed=seed)))


def test_plain_integrator_is_cut_invariant_when_its_bias_window_closes_at_a_batch_end() -> None:
    from tests.detectors.detkit import sim_log

    data = sim_log("fault_free_mixed", 40.0, 2)[0]
    whole = run(OdometryDetector(), data)
    first = int(np.flatnonzero(np.isfinite(whole.residuals["vy_m_s"]))[0])
    # cut right after the sample that completes the bias window (found in CI by hypothesis)
    cut = run(OdometryDetector(), data, [int(whole.t_ns[first - 1])])
    assert_identical(whole, cut)


def _orientation_tilted(
    groups: dict[Group, GroupChunk], rotvec_rad: tuple[float, float, float]
) -> dict[Group, GroupChunk]:
    """``groups`` with the IMU's orientation off by a constant body-frame rotation
    ``rotvec_rad`` (an attitude filter's tilt error, or its frame mounted askew), the
    accelerometer and gyro untouched."""
    from scipy.spatial.transform import Rotation

    imu = groups[Group.IMU]
    names = GROUP_FIELDS[Group.IMU]
    cols = [names.index(f) for f in QUAT_FIELDS]
    q = imu.values[:, cols]
    rot = Rotation.from_quat(q[:, [1, 2, 3, 0]]) * Rotation.from_rotvec(rotvec_rad)
    values = imu.values.copy()
    values[:, cols] = rot.as_quat()[:, [3, 0, 1, 2]]
    return {**groups, Group.IMU: GroupChunk(Group.IMU, imu.t_ns, values)}


def test_kalman_odometry_learns_a_tilted_orientation_from_the_slopes() -> None:
    # a tilt error of the orientation adds g * tilt * (world up along body x, for a tilt
    # about body y) to the vertical gravity-free acceleration: nothing on flat ground, a
    # sign that flips with the heading on a slope. Mowing up and down 15-20 deg slopes, the
    # filter's (opt-in) tilt terms learn it and the unexplained height change stays smaller
    # than without them. A prior for a few mrad (0.03 m/s^2) learns a 1.7 deg tilt slowly;
    # the wide one, for an IMU mounted askew, fast (measured: dz RMS after two minutes
    # 0.0038 m wide, 0.0054 narrow, 0.0058 without)
    groups = dict(simulate("fault_free_mowing", 240.0, seed=2, terrain="steep_rough").groups)
    tilt = 0.03  # rad about body y
    tilted = _orientation_tilted(groups, (0.0, tilt, 0.0))
    wide = {"tilt_sigma0_m_s2": 0.1, "tilt_walk_m_s2_sqrt_s": 0.001}
    narrow = {"tilt_sigma0_m_s2": 0.03, "tilt_walk_m_s2_sqrt_s": 0.0003}
    dz: dict[str, float] = {}
    learnt: dict[str, F64Array] = {}
    for name, g, settings in (
        ("wide", tilted, wide),
        ("narrow", tilted, narrow),
        ("without", tilted, {}),
        ("reference", groups, wide),
    ):
        det = OdometryKalmanDetector(**settings)
        out = run(det, g)
        late = out.t_ns >= out.t_ns[0] + 120 * 1_000_000_000  # after two minutes
        dz[name] = float(np.sqrt(np.nanmean(out.residuals["dz_m"][late] ** 2)))
        learnt[name] = det._c.copy()
    assert np.all(learnt["without"] == 0.0)  # the default: no tilt terms
    assert dz["wide"] < 0.75 * dz["without"]
    assert dz["wide"] < dz["narrow"] < dz["without"]
    # against the untilted log, the term of up along x moved by most of -g * tilt (measured
    # 70 % in four minutes, 80 % in ten: the slopes teach it slowly), the other hardly
    change = (learnt["wide"] - learnt["reference"]) / (G_M_S2 * tilt)
    assert -1.1 < change[0] < -0.5
    assert abs(change[1]) < 0.3


def test_lone_peak_reports_one_excursion_standing_alone() -> None:
    from mowerwatch.detectors.odometry import lone_peak

    rng = np.random.default_rng(5)
    t = np.arange(2000) * 0.05
    dev = np.abs(rng.normal(0.0, 0.03, t.shape[0]))
    logs = np.repeat(np.array([0, 1]), 1000)
    spike = dev.copy()
    spike[1500] = 1.0  # log 1 (the second), 75 s into the concatenation
    found = lone_peak(spike, t, logs)
    assert found is not None and found[0] == 1 and found[1] == pytest.approx(75.0)
    assert found[2] > 3.0
    twice = spike.copy()
    twice[200] = 0.9  # a second excursion in the other log: no longer alone
    assert lone_peak(twice, t, logs) is None
    near = spike.copy()
    near[1540] = 0.9  # 2 s later in the same log: the same excursion, still alone
    assert lone_peak(near, t, logs) is not None
    assert lone_peak(dev, t, logs) is None  # noise only


def test_calibration_names_a_collision_left_in_its_logs() -> None:
    """A hit left in the calibration logs would set the thresholds of ``odometry_kf`` and
    ``impact``: their tables say where it is (``*_source``) and ``calibrate`` prints it as
    a warning; fault-free logs say nothing."""
    from mowerwatch.calibration import calibrate_logs
    from mowerwatch.cli.calibrate import _lone_peak_lines
    from tests.detectors.detkit import sim_log

    quiet = sim_log("fault_free_mowing", 120.0, 7)[0]
    hit = sim_log("collision_driving", 40.0, 2)[0]
    names = ["odometry_kf", "impact"]
    clean = calibrate_logs([quiet], detectors=names, strict=False)
    assert not [k for n in names for k in clean[n] if k.endswith("_source")]
    tables = calibrate_logs([quiet, hit], detectors=names, strict=False)
    sources = {k: v for n in names for k, v in tables[n].items() if k.endswith("_source")}
    assert {"vx_driving_peak_source", "impulse_peak_m_s2_source"} <= set(sources)
    assert all("log 2 of 2 at 8." in v for v in sources.values())  # the hit: 8.2 s in
    lines = _lone_peak_lines(tables)
    assert len(lines) == len(sources) and all(line.startswith("  warning: ") for line in lines)
    assert any(line.startswith("  warning: impact.impulse_peak_m_s2 = ") for line in lines)


def test_each_channel_clears_its_peak_by_its_own_margin() -> None:
    """``tail_margin`` times ``<channel>_tail_factor``: vx (the slip channel) at 1.25 by
    default, the others at 1.5; a factor moves its own channel only."""
    cal = {f"{c}_{m}_peak": 1.0 for c in OdometryKalmanDetector.CHANNELS for m in MODES}
    cal |= {f"{c}_{m}_sigma": 1e-6 for c in OdometryKalmanDetector.CHANNELS for m in MODES}
    base = OdometryKalmanDetector(calibration=cal)
    threshold = base._tests["vx"].threshold  # the test's threshold in scaled units
    margins = {c: float(base.scale[c][1]) * threshold for c in base.CHANNELS}
    assert margins == pytest.approx({"vx": 1.25, "vy": 1.5, "dz": 1.5, "yaw_rate": 1.5})
    wider = OdometryKalmanDetector(calibration=cal, dz_tail_factor=2.0)
    assert float(wider.scale["dz"][1]) * threshold == pytest.approx(2.5)
    for c in ("vx", "vy", "yaw_rate"):
        assert np.array_equal(wider.scale[c], base.scale[c])


def _slide(slope_deg: float, current_a: float | None) -> dict[Group, GroupChunk]:
    """:func:`_wheels_turning_alone` at 16.2 s (driving), on a lawn whose pitch peaks at
    ``slope_deg`` there (negative: climbing, nose up), both wheels drawing ``current_a``
    during the slide (None: the log's own currents)."""
    groups, _ = make_log(drive=((6.0, 26.0),), seed=3, slope_deg=slope_deg, lawn_wavelength_m=12.0)
    w = groups[Group.WHEELS]
    elapsed_s = w.t_ns / 1e9
    on = (elapsed_s >= 16.2) & (elapsed_s < 16.6)
    d = np.where(on, 0.15 * TRACK_WIDTH_M / (2.0 * WHEEL_RADIUS_M), 0.0)
    cols = {c: w.col(c).copy() for c in ("current_left_a", "current_right_a")}
    if current_a is not None:
        for c in cols.values():
            c[on] = current_a
    cols["speed_left_rad_s"] = w.col("speed_left_rad_s") - d
    cols["speed_right_rad_s"] = w.col("speed_right_rad_s") + d
    return {**groups, Group.WHEELS: make_chunk(Group.WHEELS, w.t_ns, cols)}


@pytest.mark.parametrize(
    "slope_deg, current_a, settings, alarms",
    [
        (-8.0, 0.9, {}, False),  # climbing at the traction limit: held
        (0.0, 0.9, {}, True),  # the same current on the level (a push): tested
        (-8.0, None, {}, True),  # climbing at the log's own ~0.48 A: tested
        (-8.0, 0.9, {"climb_gate_current_factor": 0.0}, True),  # gate off
        (-8.0, 0.9, {"climb_gate_grade": 0.25}, True),  # an 8 deg climb is below 14.5 deg
    ],
)
def test_the_climb_gate_holds_the_test_only_on_a_climb_at_the_traction_limit(
    slope_deg: float, current_a: float | None, settings: dict[str, float], alarms: bool
) -> None:
    on = {"climb_gate_current_factor": 1.0, **settings}  # opt-in
    det = OdometryKalmanDetector(calibration={"drive_current_p999_a": 0.72}, **on)
    out = run(det, _slide(slope_deg, current_a))
    t_s = out.t_ns / 1e9
    near = (t_s > 16.0) & (t_s < 17.0)
    assert out.alarm[near].any() == alarms
    held = (t_s >= 16.25) & (t_s < 16.55)
    # a held sample has no statistic on any channel: the blind time counts it
    assert np.isnan(out.statistics["yaw_rate"][held]).all() != alarms


def test_without_a_calibrated_current_or_by_default_there_is_no_climb_gate() -> None:
    for det in (
        OdometryKalmanDetector(climb_gate_current_factor=1.0),  # no drive_current_p999_a
        OdometryKalmanDetector(calibration={"drive_current_p999_a": 0.72}),  # default: off
    ):
        out = run(det, _slide(-8.0, 0.9))
        assert out.alarm[(out.t_ns / 1e9 > 16.0) & (out.t_ns / 1e9 < 17.0)].any()


def test_fit_writes_the_drive_current_and_leaves_held_samples_out_of_the_peaks() -> None:
    logs = [make_log(seed=s, slope_deg=-8.0, lawn_wavelength_m=12.0)[0] for s in (31, 32)]
    base = OdometryKalmanDetector.fit(CalibrationData(logs))
    w = np.concatenate([g[Group.WHEELS].values for g in logs])
    cols = [GROUP_FIELDS[Group.WHEELS].index(c) for c in ("current_left_a", "current_right_a")]
    assert 0.5 < base["drive_current_p999_a"] <= float(w[:, cols].max())
    # the same logs with a slide at the traction limit on the climb: held, so the fitted
    # yaw-rate peak stays; without the gate the slide sets it
    slid = [_slide(-8.0, 0.9), *logs[1:]]
    held = OdometryKalmanDetector.fit(
        CalibrationData(slid), settings={"climb_gate_current_factor": 1.0}
    )
    ungated = OdometryKalmanDetector.fit(CalibrationData(slid))  # the default: no gate
    assert held["yaw_rate_driving_peak"] < 0.5 * ungated["yaw_rate_driving_peak"]
    no_current = {
        **logs[0],
        Group.WHEELS: make_chunk(
            Group.WHEELS,
            logs[0][Group.WHEELS].t_ns,
            {c: logs[0][Group.WHEELS].col(c) for c in ("speed_left_rad_s", "speed_right_rad_s")},
        ),
    }
    assert OdometryKalmanDetector.fit(CalibrationData([no_current]))["drive_current_p999_a"] == -1.0


def _gate_inputs(up_x: F64Array) -> tuple[F64Array, GroupChunk, I64Array]:
    """Quaternions nose up by ``asin(up_x)`` and wheels at 0.9 A, 20 Hz from 0 s."""
    t_ns = np.arange(up_x.shape[0], dtype=np.int64) * 50_000_000
    pitch = -np.arcsin(up_x)
    zero = np.zeros_like(pitch)
    quat = np.column_stack((np.cos(pitch / 2), zero, np.sin(pitch / 2), zero))
    cols = {c: np.full(t_ns.shape[0], 0.9) for c in ("current_left_a", "current_right_a")}
    cols |= {c: np.full(t_ns.shape[0], 2.0) for c in ("speed_left_rad_s", "speed_right_rad_s")}
    return quat, make_chunk(Group.WHEELS, t_ns, cols), t_ns


def _pitching(up_x: F64Array) -> F64Array:
    """Per-sample pitch (rad, about body y) of a body whose climb is ``up_x``, all of it the
    nose turning against the ground."""
    return np.diff(-np.arcsin(up_x), prepend=0.0)


@pytest.mark.parametrize("cut", [7, 40, 99, 150])
def test_the_climb_gate_holds_only_while_the_body_does_not_rotate(cut: int) -> None:
    """A slope coming on at 0.008/s of world up along body x (0.012 rad of pitch in the
    1.5 s window) is held once it reaches the 0.05 grade (6.25 s). A nose coming up by 0.2
    at once (a front lift at 1 s) is tested until the step has left the window (1.5 s after
    the last level sample), and again for 1.5 s from its first sample back down (put down to
    0.1 at 8 s). A turn across a plane slope swings the climb from 0.2 to -0.2 and back
    without pitching the body: held wherever it climbs at the grade. The same
    however the samples are cut into batches."""
    n = 300  # 15 s
    ms = np.arange(n) * 50
    slow = 0.008 * ms / 1000.0
    lift = np.where((ms >= 1000) & (ms < 8000), 0.2, 0.0) + np.where(ms >= 8000, 0.1, 0.0)
    turn = 0.2 * np.cos(2.0 * np.pi * ms / 10_000.0)
    det = OdometryKalmanDetector(
        calibration={"drive_current_p999_a": 0.72}, climb_gate_current_factor=1.0
    )
    for up_x, rot, held in (
        (slow, _pitching(slow), ms >= 6250),
        (lift, _pitching(lift), ((ms >= 2450) & (ms < 8000)) | (ms >= 9450)),
        (turn, np.zeros(n), turn >= 0.05),
    ):
        quat, wheels, t_ns = _gate_inputs(up_x)
        det.reset()
        whole = det._climb_gated(quat, rot, wheels)
        assert np.array_equal(whole, held)
        det.reset()
        parts = [
            det._climb_gated(
                quat[a:b],
                rot[a:b],
                make_chunk(Group.WHEELS, t_ns[a:b], {c: wheels.col(c)[a:b] for c in WHEEL_COLS}),
            )
            for a, b in ((0, cut), (cut, n))
        ]
        assert np.array_equal(np.concatenate(parts), whole)


def test_the_climb_gate_does_not_hold_a_turn_on_the_spot() -> None:
    """A steady climb at the gate's current is held while both wheels turn forward; with one
    wheel turning backward (a turn on the spot: a wheel pushing into an obstacle meets no
    slope to explain it) or standing still, it is tested."""
    up_x = np.full(100, 0.2)
    quat, wheels, t_ns = _gate_inputs(up_x)
    det = OdometryKalmanDetector(
        calibration={"drive_current_p999_a": 0.72}, climb_gate_current_factor=1.0
    )
    assert det._climb_gated(quat, np.zeros(100), wheels).all()
    for right_rad_s in (-2.0, 0.0):
        cols = {c: wheels.col(c) for c in WHEEL_COLS}
        cols["speed_right_rad_s"] = np.full(100, right_rad_s)
        det.reset()
        spun = make_chunk(Group.WHEELS, t_ns, cols)
        assert not det._climb_gated(quat, np.zeros(100), spun).any()


def test_the_climb_gate_keeps_the_output_independent_of_the_cuts() -> None:
    groups = simulate("fault_free_mowing", 90.0, seed=4, terrain="steep_rough").groups
    # a low gate current, so that the gate holds on this short log's climbs
    cal = {"drive_current_p999_a": 0.4}
    whole = run(OdometryKalmanDetector(calibration=cal, climb_gate_current_factor=1.0), groups)
    ungated = run(OdometryKalmanDetector(), groups)
    held = np.isnan(whole.statistics["vx"]) & np.isfinite(ungated.statistics["vx"])
    assert held.sum() > 9  # over half a second of wheel samples held (20 here)
    for seed in (1, 2):
        det = OdometryKalmanDetector(calibration=cal, climb_gate_current_factor=1.0)
        cut = run(det, groups, random_cuts(groups, seed=seed))
        assert_identical(whole, cut)


def test_calibrate_prints_the_climb_gate_it_fitted() -> None:
    from mowerwatch.cli.calibrate import _climb_gate_line

    on = {"drive_current_p999_a": 0.72, "climb_gate_current_factor": 1.0}
    (line,) = _climb_gate_line({"odometry_kf": on})
    assert line.startswith("  odometry_kf climb gate: no test while a wheel draws >= 0.72 A")
    assert "climb of >= 2.9 deg" in line
    doubled = {"drive_current_p999_a": 0.72, "climb_gate_current_factor": 2.0}
    assert ">= 1.44 A" in _climb_gate_line({"odometry_kf": doubled})[0]
    assert _climb_gate_line({"odometry_kf": {"drive_current_p999_a": -1.0}}) == [
        "  odometry_kf climb gate: off (the logs hold no wheel currents)"
    ]
    off = {"drive_current_p999_a": 0.72, "climb_gate_current_factor": 0.0}
    assert "off (climb_gate_current_factor = 0; with 1" in _climb_gate_line({"odometry_kf": off})[0]
    assert "off (" in _climb_gate_line({"odometry_kf": {"drive_current_p999_a": 0.72}})[0]
    assert _climb_gate_line({"standstill": {}}) == []
