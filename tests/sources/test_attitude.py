"""Attitude from raw IMU data (mowerwatch.sources.attitude): accuracy against the simulator's
true attitude, cut-invariance, the "no usable orientation" rule, OpenMower-layout logs on
which every detector that needs an orientation then runs, and the mounting warning."""

from __future__ import annotations

import math
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mowerwatch.engine.replay import replay
from mowerwatch.engine.setup import make_detectors
from mowerwatch.signals import GROUP_FIELDS, Group
from mowerwatch.sim import simulate
from mowerwatch.sim.api import SimResult
from mowerwatch.sim.core import quat_to_pitch_roll
from mowerwatch.sinks.memory import MemorySink
from mowerwatch.sources.attitude import QUAT, AttitudeEstimator, orientation_problem
from mowerwatch.sources.rosbag_source import log_info, open_log
from tests.sources.bagutil import IMU_T, Classes, Msg, typestore, write_log, write_openmower_log

IMU_COLS = GROUP_FIELDS[Group.IMU]
WHEEL_COLS = GROUP_FIELDS[Group.WHEELS]


@lru_cache(maxsize=4)
def _sim(name: str, seconds: float, seed: int) -> SimResult:
    return simulate(name, seconds, seed=seed)


def _estimate(values: np.ndarray, period_s: float, cuts: list[int]) -> np.ndarray:
    est = AttitudeEstimator(period_s)
    out = values.copy()
    for a, b in zip([0, *cuts], [*cuts, values.shape[0]], strict=True):
        part = out[a:b]
        est.apply(part)
    return out[:, QUAT]


@pytest.mark.parametrize("scenario", ["fault_free_slopes", "fault_free_mixed"])
def test_estimated_pitch_and_roll_follow_the_true_attitude(scenario: str) -> None:
    res = _sim(scenario, 90.0, 1)
    imu = res.groups[Group.IMU]
    vals = imu.values.copy()
    vals[:, QUAT] = np.nan  # the log gives none
    q = _estimate(vals, 1 / 180, [])
    pitch, roll = quat_to_pitch_roll(q)
    skip = 5 * 180
    e_p = np.degrees(pitch - res.states["pitch_rad"])[skip:]
    e_r = np.degrees(roll - res.states["roll_rad"])[skip:]
    assert math.sqrt(float(np.mean(e_p**2))) < 1.5
    assert math.sqrt(float(np.mean(e_r**2))) < 1.5
    assert float(np.abs(np.degrees(res.states["pitch_rad"])).max()) > 3.0  # it does tilt


@settings(max_examples=15, deadline=None)
@given(st.lists(st.integers(1, 5399), min_size=1, max_size=8, unique=True))
def test_the_estimate_does_not_depend_on_where_the_rows_are_cut(cuts: list[int]) -> None:
    vals = _sim("fault_free_mixed", 30.0, 2).groups[Group.IMU].values.copy()
    vals[::97, 3] = np.nan  # a few unusable rows keep the filter state
    whole = _estimate(vals, 1 / 180, [])
    np.testing.assert_array_equal(_estimate(vals, 1 / 180, sorted(cuts)), whole)


def test_the_usable_orientation_rule() -> None:
    live = [[1.0, 1e-4 * k, 0.0, 0.0] for k in range(20)]
    assert orientation_problem(live) == ""
    assert "placeholder" in orientation_problem([[1.0, 0.0, 0.0, 0.0]] * 20)
    assert orientation_problem([[1.0, 0.0, 0.0, 0.0]] * 5) == ""  # too few to say
    assert "unit" in orientation_problem([[0.0, 0.0, 0.0, 0.0]] * 20)


def _openmower_log(path: Path, res: SimResult, *, placeholder: bool = False) -> Path:
    return write_openmower_log(path, res, placeholder=placeholder)


def test_every_orientation_detector_runs_on_an_openmower_layout_log(tmp_path: Path) -> None:
    res = _sim("lift_front_driving", 40.0, 0)
    path = _openmower_log(tmp_path / "om.bag", res)
    info = log_info(path, "openmower")
    assert info.available[Group.IMU] == IMU_COLS
    assert any("estimated: VQF" in n for n in info.notes)
    src = open_log(path, "openmower")
    assert src.orientation_source.startswith("estimated: VQF")
    assert "the profile maps no orientation" in src.orientation_source
    dets, skipped = make_detectors(src.available)
    needing = [d.name for d in dets if "quat_w" in d.requires.get(Group.IMU, ())]
    assert {"odometry", "odometry_kf", "pitch_current_static"} <= set(needing)
    assert not [n for n, why in skipped.items() if "quat" in why]
    sink = MemorySink()
    result = replay(src, dets, sink, skipped=skipped)
    assert result.streams[Group.IMU].accepted == res.groups[Group.IMU].t_ns.shape[0]
    q = np.concatenate([ch.values for ch in sink.inputs[Group.IMU]])[:, QUAT]
    assert np.isfinite(q).all()
    pitch, _roll = quat_to_pitch_roll(q)
    err = np.degrees(pitch - res.states["pitch_rad"])[900:]
    assert math.sqrt(float(np.mean(err**2))) < 1.5  # the lift's tilt is in the estimate
    assert not [w for w in result.warnings if "no input" in w or "rejected" in w]


def test_a_constant_identity_orientation_is_replaced_by_the_estimate(tmp_path: Path) -> None:
    res = _sim("fault_free_slopes", 30.0, 0)
    path = _openmower_log(tmp_path / "ph.bag", res, placeholder=True)
    src = open_log(path, "auto")
    assert "placeholder" in src.orientation_source
    sink = MemorySink()
    replay(src, [], sink)
    q = np.concatenate([ch.values for ch in sink.inputs[Group.IMU]])[:, QUAT]
    assert float(np.ptp(q[:, 1:], axis=0).max()) > 0.01  # no longer constant


def test_a_log_that_gives_orientation_keeps_it(tmp_path: Path) -> None:
    from tests.sources.bagutil import DEFAULT_TOPICS, default_messages

    c = typestore("ros1")
    msgs = default_messages(3.0, store=c)
    # a live filter: the quaternion moves a little from message to message
    for k, m in enumerate(x for x in msgs if x.topic == "/imu/data"):
        m.msg.orientation.x = 1e-4 * (k % 7)
        m.msg.orientation.w = math.sqrt(1 - m.msg.orientation.x**2)
    path = write_log(tmp_path / "d.bag", "ros1", DEFAULT_TOPICS, msgs, c)
    assert open_log(path).orientation_source == "log"


def test_replay_warns_when_gravity_at_rest_is_not_on_plus_z(tmp_path: Path) -> None:
    """Like the Husky bag (gravity +9.8 on the IMU's y axis)."""
    res = _sim("fault_free_standing", 10.0, 0)
    imu = res.groups[Group.IMU]
    rot = imu.values.copy()
    rot[:, 1], rot[:, 2] = imu.values[:, 2], -imu.values[:, 1]  # accel: z -> y
    rot[:, 4], rot[:, 5] = imu.values[:, 5], -imu.values[:, 4]
    store = typestore("ros1")
    c = Classes(store)
    msgs = [
        Msg("/imu/data", int(lt), c.imu(int(t), tuple(r[0:3]), tuple(r[3:6]), (1.0, 0, 0, 0)))
        for t, r, lt in zip(imu.t_ns, rot, res.log_ns[Group.IMU], strict=True)
    ]
    path = write_log(tmp_path / "rot.bag", "ros1", {"/imu/data": IMU_T}, msgs, store)
    result = replay(open_log(path), [], None)
    (warn,) = [w for w in result.warnings if "not mounted z-up" in w]
    assert 85 <= int(warn.split(" deg from +z")[0].rsplit(" ", 1)[1]) <= 95
    upright = write_log(
        tmp_path / "up.bag",
        "ros1",
        {"/imu/data": IMU_T},
        [
            Msg("/imu/data", int(lt), c.imu(int(t), tuple(r[0:3]), tuple(r[3:6]), (1.0, 0, 0, 0)))
            for t, r, lt in zip(imu.t_ns, imu.values, res.log_ns[Group.IMU], strict=True)
        ],
        store,
    )
    assert not [w for w in replay(open_log(upright), [], None).warnings if "z-up" in w]


def test_rep145_no_orientation_is_estimated(tmp_path: Path) -> None:
    from tests.sources.bagutil import DEFAULT_TOPICS, default_messages

    c = typestore("ros1")
    msgs = default_messages(3.0, store=c)
    for m in msgs:
        if m.topic == "/imu/data":
            m.msg.orientation_covariance[0] = -1.0
    path = write_log(tmp_path / "d.bag", "ros1", DEFAULT_TOPICS, msgs, c)
    src = open_log(path)
    assert "orientation_covariance[0] = -1" in src.orientation_source
    assert src.derived[Group.IMU] == ("quat_w", "quat_x", "quat_y", "quat_z")
    assert src.available[Group.IMU] == IMU_COLS
