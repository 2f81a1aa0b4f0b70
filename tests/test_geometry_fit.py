"""The geometry fit of ``calibrate`` (wheel radius, track, IMU lever arm) and its use on replay.

Tolerances are from measurements (``scripts/geometry_fit_accuracy.py``, seeds 1-6 of 10-min
logs; docs/detectors.md "Geometry estimation"): on ``fault_free_mowing`` (steep, rough) the
radius and track come out 0.1-1.5 % high, on ``fault_free_flat`` within 0.8 %; the lever arm
within 5 mm.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from mowerwatch.calibration import calibrate, calibrate_logs
from mowerwatch.config import MOWER_FIT_TABLE, MOWER_TABLE
from mowerwatch.detectors.base import CalibrationData
from mowerwatch.detectors.common import MowerGeometry
from mowerwatch.detectors.odometry import OdometryDetector, OdometryKalmanDetector
from mowerwatch.engine.batching import make_chunk
from mowerwatch.engine.setup import make_detectors
from mowerwatch.geometry_fit import attitude_filter_tau, fit_geometry
from mowerwatch.signals import G_M_S2, GROUP_FIELDS, Group, GroupChunk
from mowerwatch.sim import simulate
from tests.detectors.detkit import assert_identical, intervals, random_cuts, run

T0 = 1_000_000_000


def _offset_log(
    scenario: str, seconds: float, seed: int, x_m: float, y_m: float = 0.0, **overrides: Any
) -> dict[Group, GroupChunk]:
    """A simulated log whose IMU sits at ``(x_m, y_m)`` m from the rear-axle midpoint."""
    res = simulate(
        scenario, seconds, seed=seed, imu_offset_x_m=x_m, imu_offset_y_m=y_m, **overrides
    )
    return dict(res.groups)


# -- synthetic arrays: the model itself ------------------------------------------------------


def _synthetic(
    *,
    r: float,
    b: float,
    x: float,
    y: float,
    turns: bool,
    tau_s: float | None = None,
    noise_m_s2: float = 0.0,
) -> dict[Group, GroupChunk]:
    """A noise-free differential-drive log, IMU at ``(x, y)``, level ground, 100 Hz IMU and
    20 Hz wheels: speed and yaw-rate steps smoothed over ~1 s. ``tau_s``: the orientation is
    pulled by the acceleration as a complementary filter of that time constant would.
    ``noise_m_s2``: slow (about 3 s) acceleration errors of that spread, the model knows
    nothing of."""
    dt = 0.01
    t = np.arange(0.0, 300.0, dt)
    rng = np.random.default_rng(1)
    k = np.ones(100) / 100

    def steps(levels: np.ndarray) -> np.ndarray:
        raw = np.repeat(levels, len(t) // len(levels) + 1)[: len(t)]
        return np.convolve(np.convolve(raw, k, "same"), k, "same")

    v = steps(rng.uniform(0.0, 0.5, 60))
    wz = steps(rng.uniform(-1.0, 1.0, 60)) if turns else np.zeros_like(t)
    dv, dwz = np.gradient(v, dt), np.gradient(wz, dt)
    ax = dv - x * wz**2 - y * dwz
    ay = v * wz + x * dwz - y * wz**2
    if noise_m_s2:
        ax = ax + noise_m_s2 * steps(rng.normal(0.0, 1.0, 100)) * 1.5
        ay = ay + noise_m_s2 * steps(rng.normal(0.0, 1.0, 100)) * 1.5
    roll = pitch = np.zeros_like(t)
    if tau_s is not None:  # a complementary filter: gyro-propagated, pulled to the accel's tilt
        alpha = tau_s / (tau_s + dt)
        norm = np.sqrt(ax**2 + ay**2 + G_M_S2**2)
        roll_acc, pitch_acc = np.arctan2(ay, G_M_S2), np.arcsin(-ax / norm)
        roll, pitch = np.zeros_like(t), np.zeros_like(t)
        ro, pi = float(roll_acc[0]), float(pitch_acc[0])
        for i in range(t.shape[0]):
            sr, cr = math.sin(ro), math.cos(ro)
            ro_rate = wz[i] * cr * math.tan(pi)  # gyro (0, 0, wz) as Euler-angle rates
            pi_rate = -wz[i] * sr
            ro = alpha * (ro + ro_rate * dt) + (1 - alpha) * roll_acc[i]
            pi = alpha * (pi + pi_rate * dt) + (1 - alpha) * pitch_acc[i]
            roll[i], pitch[i] = ro, pi
    from mowerwatch.geometry import quat_from_rpy

    q = quat_from_rpy(roll, pitch, np.zeros_like(t))
    t_ns = T0 + np.round(t * 1e9).astype(np.int64)
    # true body tilt is zero: gravity stays on z, the accelerometer reads a + g up
    wheel = slice(None, None, 5)
    w_l = (v - wz * b / 2.0) / r
    w_r = (v + wz * b / 2.0) / r
    imu = make_chunk(
        Group.IMU,
        t_ns,
        {
            "accel_x_m_s2": ax,
            "accel_y_m_s2": ay,
            "accel_z_m_s2": np.full_like(t, G_M_S2),
            "gyro_x_rad_s": np.zeros_like(t),
            "gyro_y_rad_s": np.zeros_like(t),
            "gyro_z_rad_s": wz,
            "quat_w": q[:, 0],
            "quat_x": q[:, 1],
            "quat_y": q[:, 2],
            "quat_z": q[:, 3],
        },
    )
    wheels = make_chunk(
        Group.WHEELS,
        t_ns[wheel],
        {"speed_left_rad_s": w_l[wheel], "speed_right_rad_s": w_r[wheel]},
    )
    return {Group.IMU: imu, Group.WHEELS: wheels}


def test_fit_recovers_radius_track_and_lever_arm_of_an_exact_rigid_body() -> None:
    fit = fit_geometry([_synthetic(r=0.15, b=0.55, x=0.12, y=-0.04, turns=True)])
    e = fit.estimates
    assert math.isinf(fit.tau_s)  # the orientation does not follow the accelerometer
    assert e["wheel_radius_m"].value == pytest.approx(0.15, rel=0.003)
    assert e["track_width_m"].value == pytest.approx(0.55, rel=0.003)
    assert e["imu_offset_x_m"].value == pytest.approx(0.12, abs=0.002)
    assert e["imu_offset_y_m"].value == pytest.approx(-0.04, abs=0.002)
    assert all(e[k].kept for k in ("wheel_radius_m", "track_width_m", "imu_offset_x_m"))
    assert fit.geometry.wheel_radius_m == e["wheel_radius_m"].value
    assert not e["imu_offset_z_m"].kept


def test_an_attitude_filter_that_takes_acceleration_for_tilt_is_identified_and_modelled() -> None:
    log = _synthetic(r=0.15, b=0.55, x=0.1, y=0.0, turns=True, tau_s=1.5)
    assert attitude_filter_tau([log]) == pytest.approx(1.5, rel=0.05)
    fit = fit_geometry([log])
    assert fit.estimates["wheel_radius_m"].value == pytest.approx(0.15, rel=0.01)
    assert fit.estimates["imu_offset_x_m"].value == pytest.approx(0.1, abs=0.005)


def test_a_robot_that_never_turns_keeps_the_default_track_and_lever_arm() -> None:
    base = MowerGeometry(track_width_m=0.5, imu_offset_x_m=0.07)
    fit = fit_geometry([_synthetic(r=0.15, b=0.55, x=0.0, y=0.0, turns=False)], base)
    e = fit.estimates
    assert e["wheel_radius_m"].kept
    assert e["wheel_radius_m"].value == pytest.approx(0.15, rel=0.01)
    for key in ("track_width_m", "imu_offset_x_m", "imu_offset_y_m"):
        assert not e[key].kept and e[key].source.startswith("not estimated: "), key
    assert "turn" in e["imu_offset_x_m"].source
    assert fit.geometry.track_width_m == 0.5 and fit.geometry.imu_offset_x_m == 0.07
    assert "track_width_m" not in fit.mower_table()
    assert fit.fit_table()["imu_offset_x_m_source"].startswith("not estimated")


def test_a_lever_arm_is_not_kept_when_the_accelerations_are_not_explained() -> None:
    fit = fit_geometry([_synthetic(r=0.15, b=0.55, x=0.1, y=0.0, turns=True, noise_m_s2=0.08)])
    x = fit.estimates["imu_offset_x_m"]
    assert fit.residual_sigma_m_s2 > 0.03
    assert not x.kept and "not explained" in x.source
    assert fit.geometry.imu_offset_x_m == 0.0


def test_a_log_without_wheels_estimates_nothing_and_says_why() -> None:
    log = _synthetic(r=0.15, b=0.55, x=0.0, y=0.0, turns=True)
    fit = fit_geometry([{Group.IMU: log[Group.IMU]}])
    assert not fit.mower_table()
    assert all("not estimated" in e.source for e in fit.estimates.values())
    assert fit.geometry == MowerGeometry()


# -- the simulator ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def other_mower() -> dict[Group, GroupChunk]:
    """10 min of fault-free mowing by a mower with bigger wheels and a wider track."""
    res = simulate("fault_free_mowing", 600.0, seed=1, wheel_radius_m=0.15, track_width_m=0.55)
    return dict(res.groups)


def test_fit_recovers_the_simulated_wheel_radius_and_track_within_3_percent(
    other_mower: dict[Group, GroupChunk],
) -> None:
    fit = fit_geometry([other_mower])
    e = fit.estimates
    assert fit.tau_s == pytest.approx(1.0, rel=0.05)  # the simulator's attitude filter
    assert e["wheel_radius_m"].kept and e["track_width_m"].kept
    assert e["wheel_radius_m"].value == pytest.approx(0.15, rel=0.03)
    assert e["track_width_m"].value == pytest.approx(0.55, rel=0.03)
    for key in ("wheel_radius_m", "track_width_m", "imu_offset_x_m"):
        assert 0.0 < e[key].stderr < 0.01, key
    assert e["imu_offset_x_m"].value == pytest.approx(0.0, abs=0.01)  # the IMU is on the axle
    table = fit.fit_table()
    assert table["wheel_radius_m_stderr"] == e["wheel_radius_m"].stderr


def test_fit_finds_an_imu_10_cm_ahead_of_the_axle_within_2_cm() -> None:
    fit = fit_geometry([_offset_log("fault_free_mowing", 600.0, 2, 0.10, 0.03)])
    e = fit.estimates
    assert e["imu_offset_x_m"].kept and e["imu_offset_y_m"].kept
    assert e["imu_offset_x_m"].value == pytest.approx(0.10, abs=0.02)
    assert e["imu_offset_y_m"].value == pytest.approx(0.03, abs=0.02)


# -- replay applies it -----------------------------------------------------------------------


def _alarms(config: dict[str, Any], log: dict[Group, GroupChunk]) -> int:
    available = {g: GROUP_FIELDS[g] for g in log}
    dets, _ = make_detectors(available, config, ["odometry_kf"])
    return len(intervals(run(dets[0], log)))


def test_replay_with_the_fitted_track_raises_fewer_alarms_than_with_a_wrong_one(
    other_mower: dict[Group, GroupChunk],
) -> None:
    fit = fit_geometry([other_mower])
    cal = calibrate_logs([other_mower], detectors=["odometry_kf"], geometry=fit.geometry)
    fitted = {MOWER_TABLE: fit.mower_table(), **cal}
    wrong = {MOWER_TABLE: {**fit.mower_table(), "track_width_m": 0.46}, **cal}
    dets, _ = make_detectors({g: GROUP_FIELDS[g] for g in other_mower}, fitted, ["odometry_kf"])
    assert dets[0].geometry.track_width_m == fit.estimates["track_width_m"].value
    test_log = dict(
        simulate("fault_free_mowing", 300.0, seed=7, wheel_radius_m=0.15, track_width_m=0.55).groups
    )
    n_fitted, n_wrong = _alarms(fitted, test_log), _alarms(wrong, test_log)
    assert n_wrong > n_fitted + 3, (n_wrong, n_fitted)


def test_an_imu_ahead_of_the_axle_raises_no_more_lateral_alarms_in_turns_once_compensated() -> None:
    """Thresholds from an axle IMU's calibration; the same turns driven with the IMU on the
    axle, 10 cm ahead, and 10 cm ahead with ``[mower] imu_offset_x_m = 0.1``. Measured
    (seeds 21-23): samples over the ``vy`` threshold at a 1.25 margin 0 / 20 / 0 (at the
    default 1.5: none in any), largest ``|vy|`` 0.075 / 0.093 / 0.075 m/s."""
    cal_logs = [dict(simulate("fault_free_turns", 300.0, seed=s).groups) for s in (11, 12)]
    cal = OdometryKalmanDetector.fit(CalibrationData(cal_logs))
    assert cal["imu_filter_tau_s"] == pytest.approx(1.0, rel=0.05)
    over = {"axle": 0, "ahead": 0, "compensated": 0}
    peak = dict.fromkeys(over, 0.0)
    for seed in (21, 22, 23):
        axle = dict(simulate("fault_free_turns", 300.0, seed=seed).groups)
        ahead = _offset_log("fault_free_turns", 300.0, seed, 0.10)
        for name, log, geo in (
            ("axle", axle, MowerGeometry()),
            ("ahead", ahead, MowerGeometry()),
            ("compensated", ahead, MowerGeometry(imu_offset_x_m=0.10)),
        ):
            det = OdometryKalmanDetector(calibration=cal, geometry=geo, vy_tail_factor=1.0)
            out = run(det, log)
            over[name] += int(np.nansum(out.statistics["vy"] > out.thresholds["vy"]))
            peak[name] = max(peak[name], float(np.nanmax(np.abs(out.residuals["vy_m_s"]))))
    assert over["ahead"] > over["axle"] + 5, over
    assert over["compensated"] <= over["axle"], over
    assert peak["ahead"] > 1.15 * peak["axle"], peak
    assert peak["compensated"] < 1.03 * peak["axle"], peak


def test_the_compensated_filter_gives_the_same_output_however_the_log_is_cut() -> None:
    log = _offset_log("fault_free_turns", 60.0, 5, 0.10, 0.02)
    cal = {"imu_filter_tau_s": 1.0}
    det = OdometryKalmanDetector(calibration=cal, geometry=MowerGeometry(imu_offset_x_m=0.1))
    whole = run(det, log)
    assert_identical(whole, run(det, log, random_cuts(log, seed=3)))
    plain = OdometryDetector(
        calibration={"accel_bias_m_s2": [0.0, 0.0, 0.0]}, geometry=MowerGeometry(imu_offset_x_m=0.1)
    )
    assert_identical(run(plain, log), run(plain, log, random_cuts(log, seed=4)))


# -- calibrate writes it ---------------------------------------------------------------------


def test_calibrate_writes_the_geometry_with_standard_errors_and_replay_reads_it(
    tmp_path: Any,
) -> None:
    from typer.testing import CliRunner

    from mowerwatch.cli import get_app
    from mowerwatch.config import load_config
    from mowerwatch.engine.setup import mower_geometry
    from mowerwatch.sim.writer import write_log

    path = tmp_path / "lawn.bag"
    write_log(path, "fault_free_turns", 150.0, 3, track_width_m=0.52)
    out = tmp_path / "mower.toml"
    result = CliRunner().invoke(get_app(), ["calibrate", str(path), "--out", str(out)])
    assert result.exit_code == 0, result.output
    back = load_config(out)
    mower, fit = back[MOWER_TABLE], back[MOWER_FIT_TABLE]
    assert mower["track_width_m"] == pytest.approx(0.52, rel=0.03)
    assert fit["track_width_m_stderr"] > 0
    assert fit["imu_offset_z_m_source"].startswith("not estimated")
    assert f"track_width_m={mower['track_width_m']:.4g} ± " in result.output
    assert "imu_offset_z_m: not estimated: planar driving" in result.output
    geo = mower_geometry(back)
    assert geo.track_width_m == mower["track_width_m"]
    dets, _ = make_detectors({g: GROUP_FIELDS[g] for g in Group}, back, ["odometry_kf"])
    assert dets[0].geometry == geo


# -- public robot bags (skipped when absent, see tests/data/LICENSES.md) ----------------------


def _combined_alarms(path: Any, config: dict[str, Any]) -> int:
    from mowerwatch.engine.replay import replay
    from mowerwatch.engine.setup import source_profile
    from mowerwatch.sources.rosbag_source import open_log

    src = open_log(path)
    dets, skipped = make_detectors(src.available, config, profile=source_profile(src))
    return len(replay(src, dets, None, skipped=skipped).alarms)


@pytest.mark.parametrize("name", ["robot_localization_test1.bag", "fuse_turtlebot3.bag"])
def test_real_bags_calibrate_a_track_with_its_stderr_and_replay_no_worse(name: str) -> None:
    """Husky: track 0.462 ± 0.006 m (wheel speeds derived from its odometry twist with the
    default radius, so this is the default radius over the gyro-to-odometry yaw ratio);
    TurtleBot3: 1.09 ± 0.03 m with the default 0.1225 m radius, i.e. r / b = 0.112 (a
    Waffle's 0.033 / 0.287 = 0.115). Neither shows its radius or lever arm (too little
    acceleration against the noise); alarms equal with and without the geometry fit
    (scripts/geometry_alarms.py)."""
    from unittest import mock

    from mowerwatch.geometry_fit import GeometryFit
    from tests.sources.test_real_logs import real_log

    path = real_log(name)
    doc = calibrate([path], strict=False)
    fit = doc[MOWER_FIT_TABLE]
    assert doc[MOWER_TABLE]["track_width_m"] > 0
    assert 0 < fit["track_width_m_stderr"] < 0.03 * doc[MOWER_TABLE]["track_width_m"]
    assert fit["imu_offset_z_m_source"].startswith("not estimated")

    def keep_nothing(logs: Any, base: MowerGeometry) -> GeometryFit:
        return GeometryFit(geometry=base, estimates={})

    with mock.patch("mowerwatch.calibration.fit_geometry", keep_nothing):
        plain = calibrate([path], strict=False)
    assert MOWER_TABLE not in plain
    assert _combined_alarms(path, doc) <= _combined_alarms(path, plain)


def test_a_wheel_radius_not_told_from_zero_says_the_accelerometer_has_no_signal() -> None:
    # the TurtleBot3 bag's fit: r = -0.0037 +- 0.0048 m, a meaningless value not to be quoted
    from mowerwatch.geometry_fit import _AccFit, _decide

    acc = _AccFit(1.0, np.array([-0.0037, 0.0, 0.0]), np.array([0.0048, 0.02, 0.04]), 1.0, 900)
    fit = _decide(MowerGeometry(), 1.0, 0.01, acc, 100.0, 900, [])
    radius = fit.estimates["wheel_radius_m"]
    assert not radius.kept
    assert "accelerometer carries no usable signal" in radius.source
    assert "-0.0037" not in radius.source and "0.0037" not in radius.source
    assert fit.geometry.wheel_radius_m == MowerGeometry().wheel_radius_m
