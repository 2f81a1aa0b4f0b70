"""Logs as real robots write them, written with rosbags' writers: header clocks that jump or
run offset from the recording, JointState with positions only, Odometry-only wheels, a
/cmd_vel repeated at one instant, a topic whose every message is rejected."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from mowerwatch.engine.replay import replay
from mowerwatch.engine.setup import make_detectors
from mowerwatch.signals import Group
from mowerwatch.sinks.memory import MemorySink
from mowerwatch.sinks.report import build_report
from mowerwatch.sources.clocks import TopicClock
from mowerwatch.sources.rosbag_source import log_info, open_log
from tests.sources.bagutil import IMU_T, JS_T, T0_NS, TWIST_T, Classes, Msg, typestore, write_log

ODOM_T = "nav_msgs/msg/Odometry"
S = 1_000_000_000


def _imu_msgs(
    c: Classes, seconds: float, hz: float, stamp_of: object = None, topic: str = "/imu/data"
) -> list[Msg]:
    out = []
    for k in range(int(seconds * hz)):
        t = T0_NS + int(k * S / hz)
        stamp = stamp_of(k, t) if callable(stamp_of) else t - 1_000_000
        out.append(
            Msg(topic, t, c.imu(stamp, (0.0, 0.0, 9.82), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)))
        )
    return out


def _odom_msgs(c: Classes, seconds: float, hz: float, stamp_of: object = None) -> list[Msg]:
    out = []
    for k in range(int(seconds * hz)):
        t = T0_NS + int(k * S / hz) + 3
        stamp = stamp_of(k, t) if callable(stamp_of) else t - 2_000_000
        out.append(Msg("/odom", t, c.odometry(stamp, 0.5, 0.1)))
    return out


def _replay(path: Path) -> tuple[object, MemorySink]:
    src = open_log(path)
    dets, skipped = make_detectors(src.available)
    sink = MemorySink()
    return replay(src, dets, sink, skipped=skipped), sink


@pytest.mark.parametrize("kind", ["ros1", "mcap"])
def test_a_header_clock_that_jumps_back_loses_no_sample(tmp_path: Path, kind: str) -> None:
    """Like the ROS 2 MCAP whose IMU stamps jump back 34 s two thirds of the way through."""
    c = Classes(typestore(kind))
    n_imu = 20 * 50

    def stamp(k: int, t: int) -> int:
        return t - 1_000_000 - (34 * S if k >= 2 * n_imu // 3 else 0)

    msgs = _imu_msgs(c, 20, 50, stamp) + _odom_msgs(c, 20, 10)
    msgs.sort(key=lambda m: m.log_ns)
    path = write_log(
        tmp_path / ("jump.bag" if kind == "ros1" else "jump"),
        kind,
        {"/imu/data": IMU_T, "/odom": ODOM_T},
        msgs,
    )
    result, sink = _replay(path)
    imu = result.streams[Group.IMU]
    assert imu.received == n_imu
    assert imu.accepted == n_imu and not imu.rejected
    assert imu.clock_jumps == 1
    jumps = [i for i in sink.issues if i.kind == "clock_jump"]
    assert [i.group for i in jumps] == [Group.IMU] and len(jumps[0].t_ns) == 1
    assert sink.rows(Group.IMU) == n_imu
    t = np.concatenate([ch.t_ns for ch in sink.inputs[Group.IMU]])
    assert np.all(np.diff(t) > 0)
    assert result.t_end_ns - result.t_start_ns < 21 * S  # the replay spans the whole log
    report = build_report(result, input_path=path, sha256=None)
    imu_topic = next(tp for tp in report["topics"] if tp["topic"] == "/imu/data")
    assert imu_topic["clock_jumps"] == 1
    stream = next(s for s in report["streams"] if s["group"] == "imu")
    assert stream["clock_jumps"] == 1


def test_a_header_clock_far_behind_the_recording_is_re_anchored(tmp_path: Path) -> None:
    """Like the MCAP whose stamps run 130,739 s behind the recording time (one group)."""
    c = Classes(typestore("mcap"))
    behind = 130_739 * S
    msgs = _imu_msgs(c, 30, 100, lambda k, t: t - behind + (k % 3) * 1_000_000)
    path = write_log(tmp_path / "offset", "mcap", {"/imu/data": IMU_T}, msgs)
    result, _sink = _replay(path)
    imu = result.streams[Group.IMU]
    assert imu.accepted == 3000 and not imu.rejected
    assert imu.clock_jumps == 0
    st = next(s for s in result.topic_stats if s.topic == "/imu/data")
    assert st.clock_offset_ns == -behind
    assert abs(result.t_start_ns - T0_NS) < S  # now on the recording clock


def test_groups_on_clocks_a_minute_apart_are_aligned(tmp_path: Path) -> None:
    """IMU stamps on the recording clock, odometry stamps 60 s ahead: both end up on the
    recording clock; without the rule the odometry would hold back or lose rows."""
    c = Classes(typestore("ros1"))
    msgs = _imu_msgs(c, 10, 50) + _odom_msgs(c, 10, 10, lambda k, t: t + 60 * S)
    msgs.sort(key=lambda m: m.log_ns)
    path = write_log(tmp_path / "two.bag", "ros1", {"/imu/data": IMU_T, "/odom": ODOM_T}, msgs)
    result, _sink = _replay(path)
    assert result.streams[Group.IMU].accepted == 500
    assert result.streams[Group.WHEELS].accepted == 100
    assert not result.streams[Group.WHEELS].rejected
    assert result.t_end_ns - result.t_start_ns < 11 * S


def test_the_clock_rule_does_not_depend_on_where_the_rows_are_cut() -> None:
    rng = np.random.default_rng(3)
    log = T0_NS + np.cumsum(rng.integers(15_000_000, 25_000_000, 600)).astype(np.int64)
    stamp = log - 5 * S
    stamp[200:] -= 40 * S  # back
    stamp[450:] += 90 * S  # forward
    whole = TopicClock()
    ref, ref_jumps = whole.apply(stamp, log)
    assert whole.report.jumps == 2 and whole.report.offset_ns == -5 * S
    for cuts in ([1, 199, 200, 201], [17, 450], list(range(0, 600, 7))):
        clock = TopicClock()
        parts, jumps = [], []
        for a, b in zip([0, *cuts], [*cuts, 600], strict=True):
            t, j = clock.apply(stamp[a:b], log[a:b])
            parts.append(t)
            jumps.append(j)
        np.testing.assert_array_equal(np.concatenate(parts), ref)
        np.testing.assert_array_equal(np.concatenate(jumps), ref_jumps)
    assert np.all(np.diff(ref) > 0)


def test_a_clock_within_a_second_and_ordinary_gaps_are_left_alone() -> None:
    log = T0_NS + np.arange(100, dtype=np.int64) * 20_000_000
    log[50:] += 30 * S  # the recording paused for 30 s: both clocks step together
    stamp = log - 300_000_000
    clock = TopicClock()
    t, jumps = clock.apply(stamp, log)
    np.testing.assert_array_equal(t, stamp)
    assert jumps.shape[0] == 0 and clock.report.offset_ns == 0


def _joint_positions(c: Classes, stamp_ns: int, pos: list[float]) -> object:
    return c.store.types["sensor_msgs/msg/JointState"](
        header=c.header(stamp_ns),
        name=["wheel_left_joint", "wheel_right_joint"],
        position=np.array(pos),
        velocity=np.zeros(0),
        effort=np.zeros(0),
    )


@pytest.mark.parametrize("kind", ["ros1", "sqlite3"])
def test_jointstate_with_positions_only_gives_wheel_speeds(tmp_path: Path, kind: str) -> None:
    """Like the TurtleBot3 bag: /joint_states positions, empty velocity and effort, plus /odom
    and /cmd_vel commands recorded twice at one instant."""
    c = Classes(typestore(kind))
    wl, wr = 3.0, 4.0  # rad/s
    msgs = _imu_msgs(c, 10, 25, topic="/imu")
    for k in range(300):
        t = T0_NS + k * 33_333_333 + 5
        stamp = t - 1_000_000
        pos = [wl * (stamp - T0_NS) / S, wr * (stamp - T0_NS) / S]
        msgs.append(Msg("/joint_states", t, _joint_positions(c, stamp, pos)))
        msgs.append(Msg("/odom", t + 1, c.odometry(stamp, 0.5, 0.1)))
    for k in range(50):  # commands in pairs at one log time: the second is the newer one
        t = T0_NS + k * 200_000_000 + 9
        msgs.append(Msg("/cmd_vel", t, c.twist(0.1, 0.0)))
        msgs.append(Msg("/cmd_vel", t, c.twist(0.2, 0.3)))
    msgs.sort(key=lambda m: m.log_ns)
    topics = {"/imu": IMU_T, "/joint_states": JS_T, "/odom": ODOM_T, "/cmd_vel": TWIST_T}
    path = write_log(tmp_path / ("tb3.bag" if kind == "ros1" else "tb3"), kind, topics, msgs)
    info = log_info(path)
    assert info.group_topics[Group.WHEELS] == ("/joint_states",)
    assert info.derived[Group.WHEELS] == ("speed_left_rad_s", "speed_right_rad_s")
    assert any("position differences" in n for n in info.notes)
    result, sink = _replay(path)
    st = next(s for s in result.topic_stats if s.topic == "/joint_states")
    assert st.read == 300 and st.decoded == 299 and dict(st.rejected) == {"first_position": 1}
    wheels = np.concatenate([ch.values for ch in sink.inputs[Group.WHEELS]])
    assert wheels.shape[0] == 299
    np.testing.assert_allclose(wheels[:, 0], wl, rtol=1e-6)
    np.testing.assert_allclose(wheels[:, 1], wr, rtol=1e-6)
    cmd = result.streams[Group.CMD]
    assert cmd.accepted == 50 and dict(cmd.rejected) == {"superseded": 50}
    cmd_rows = np.concatenate([ch.values for ch in sink.inputs[Group.CMD]])
    np.testing.assert_allclose(cmd_rows[:, 0], 0.2)  # the newest command of each instant
    assert not [w for w in result.warnings if "rejected" in w or "no input" in w]


def test_odometry_only_wheels_at_50_hz(tmp_path: Path) -> None:
    c = Classes(typestore("ros1"))
    msgs = _imu_msgs(c, 10, 50) + _odom_msgs(c, 10, 50)
    msgs.sort(key=lambda m: m.log_ns)
    path = write_log(tmp_path / "j.bag", "ros1", {"/imu/data": IMU_T, "/odom": ODOM_T}, msgs)
    result, sink = _replay(path)
    assert sink.rows(Group.WHEELS) == 500 == result.streams[Group.WHEELS].accepted
    assert result.streams[Group.WHEELS].nominal_period_s == pytest.approx(0.02, rel=1e-3)


def test_a_topic_whose_every_message_is_rejected_is_a_warning(tmp_path: Path) -> None:
    """A JointState velocity profile on a positions-only topic: every message is rejected,
    and the detectors that need wheels say they got nothing (never a bare "0 alarms")."""
    c = Classes(typestore("ros1"))
    msgs = _imu_msgs(c, 5, 50)
    for k in range(50):
        t = T0_NS + k * 100_000_000 + 5
        msgs.append(Msg("/joint_states", t, _joint_positions(c, t, [0.1 * k, 0.1 * k])))
    msgs.sort(key=lambda m: m.log_ns)
    path = write_log(tmp_path / "r.bag", "ros1", {"/imu/data": IMU_T, "/joint_states": JS_T}, msgs)
    prof = tmp_path / "p.toml"
    prof.write_text(
        '[[topics]]\ngroup = "imu"\ntopic = "/imu/data"\ntype = "sensor_msgs/Imu"\n'
        '[topics.fields]\naccel_x_m_s2 = "linear_acceleration.x"\n'
        'accel_y_m_s2 = "linear_acceleration.y"\naccel_z_m_s2 = "linear_acceleration.z"\n'
        'gyro_x_rad_s = "angular_velocity.x"\ngyro_y_rad_s = "angular_velocity.y"\n'
        'gyro_z_rad_s = "angular_velocity.z"\nquat_w = "orientation.w"\n'
        'quat_x = "orientation.x"\nquat_y = "orientation.y"\nquat_z = "orientation.z"\n'
        '[[topics]]\ngroup = "wheels"\ntopic = "/joint_states"\n'
        'type = "sensor_msgs/JointState"\n[topics.fields]\n'
        'speed_left_rad_s = "velocity[wheel_left_joint]"\n'
        'speed_right_rad_s = "velocity[wheel_right_joint]"\n'
    )
    src = open_log(path, str(prof))
    dets, skipped = make_detectors(src.available)
    result = replay(src, dets, None, skipped=skipped)
    assert any(
        w.startswith("topic /joint_states (wheels): all 50 messages rejected (missing_field 50)")
        for w in result.warnings
    )
    no_input = [w for w in result.warnings if "got no input" in w]
    assert no_input and all("group wheels" in w for w in no_input)
    report = build_report(result, input_path=path, sha256=None)
    assert report["warnings"] == result.warnings


def test_the_replay_summary_names_the_clock_rule_s_work(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from mowerwatch.cli import _register_all, app

    c = Classes(typestore("ros1"))
    msgs = _imu_msgs(c, 5, 50, lambda k, t: t - 100 * S - (20 * S if k >= 120 else 0))
    path = write_log(tmp_path / "c.bag", "ros1", {"/imu/data": IMU_T}, msgs)
    _register_all()
    out = CliRunner().invoke(app, ["replay", str(path)]).output
    assert "clock: /imu/data header stamps -100.000 s from the recording clock" in out
    assert "1 jump(s) re-anchored" in out


@pytest.mark.parametrize("chunk_messages", [1, 7, 333])
def test_source_state_does_not_depend_on_how_the_log_is_chunked(
    tmp_path: Path, chunk_messages: int
) -> None:
    """Clock corrections, position differences and the estimated attitude carry their state
    across the source's chunks: any chunk size gives the same rows."""
    c = Classes(typestore("ros1"))
    msgs = []
    for k in range(400):
        t = T0_NS + k * 10_000_000
        stamp = t - 7 * S - (30 * S if k >= 250 else 0)
        m = c.imu(
            stamp,
            (0.3 * math.sin(k / 20), 0.0, 9.8),
            (0.0, 0.05 * math.cos(k / 20), 0.0),
            (1, 0, 0, 0),
        )
        m.orientation_covariance[0] = -1.0
        msgs.append(Msg("/imu", t, m))
    for k in range(120):
        t = T0_NS + k * 33_333_333 + 5
        msgs.append(
            Msg("/joint_states", t, _joint_positions(c, t, [0.1 * k, 0.12 * k + 0.001 * k * k]))
        )
    msgs.sort(key=lambda m: m.log_ns)
    path = write_log(tmp_path / "s.bag", "ros1", {"/imu": IMU_T, "/joint_states": JS_T}, msgs)

    def rows(n: int) -> dict[Group, tuple[np.ndarray, np.ndarray]]:
        sink = MemorySink()
        replay(open_log(path, chunk_messages=n), [], sink)
        return {
            g: (
                np.concatenate([ch.t_ns for ch in chs]),
                np.concatenate([ch.values for ch in chs]),
            )
            for g, chs in sink.inputs.items()
        }

    ref, got = rows(4096), rows(chunk_messages)
    assert set(ref) == set(got) == {Group.IMU, Group.WHEELS}
    for g in ref:
        np.testing.assert_array_equal(got[g][0], ref[g][0])  # int64 times, exact
        np.testing.assert_array_equal(got[g][1], ref[g][1])
    assert ref[Group.IMU][0].shape[0] == 400 and np.isfinite(ref[Group.IMU][1][:, 6:10]).all()
    assert np.all(np.diff(ref[Group.IMU][0]) > 0)  # the 30 s jump back was re-anchored


def test_one_stamp_far_in_the_future_neither_blinds_the_replay_nor_stretches_the_log(
    tmp_path: Path,
) -> None:
    """Issue 9: one IMU stamp 400 Ms in the future used to make the rest `out_of_order` and
    report a 400,000,005 s duration. Now it is two clock jumps (out and back) and no loss."""
    c = Classes(typestore("ros1"))
    n_imu = 20 * 100

    def stamp(k: int, t: int) -> int:
        return t - 1_000_000 + (400_000_000 * S if k == 300 else 0)

    msgs = _imu_msgs(c, 20, 100, stamp) + _odom_msgs(c, 20, 10)
    msgs.sort(key=lambda m: m.log_ns)
    path = write_log(tmp_path / "future.bag", "ros1", {"/imu/data": IMU_T, "/odom": ODOM_T}, msgs)
    result, _sink = _replay(path)
    imu = result.streams[Group.IMU]
    assert imu.received == n_imu
    assert imu.accepted + sum(imu.rejected.values()) == n_imu
    assert imu.accepted >= n_imu - 1  # at most the one bad sample is lost
    assert result.t_end_ns - result.t_start_ns < 21 * S
