"""Writing logs: round trip through rosbags, byte layout, determinism, truth, CLI, suites."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from typer.testing import CliRunner

from mowerwatch.cli import get_app
from mowerwatch.errors import SimulationError
from mowerwatch.signals import Group
from mowerwatch.sim import simulate
from mowerwatch.sim.params import MowerParams
from mowerwatch.sim.source import SimSource
from mowerwatch.sim.suites import SUITE_FILE, write_suite
from mowerwatch.sim.writer import (
    CMD_TOPIC,
    IMU_TOPIC,
    WHEELS_TOPIC,
    imu_messages,
    write_log,
)
from mowerwatch.truth import TRUTH_TOPIC, TruthEvent, load_truth, sidecar_path


@pytest.mark.parametrize("fmt", ["bag", "mcap"])
def test_written_log_reads_back_with_anyreader_and_matches_the_arrays(
    tmp_path: Path, fmt: str
) -> None:
    path = tmp_path / f"run.{fmt}"
    summary = write_log(path, "lift_side_driving", 25.0, seed=2)
    res = simulate("lift_side_driving", 25.0, seed=2)
    imu_t, acc_z, wheel_eff, truth_json, log_times = [], [], [], [], []
    with AnyReader([path]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics == {
            IMU_TOPIC: "sensor_msgs/msg/Imu",
            WHEELS_TOPIC: "sensor_msgs/msg/JointState",
            CMD_TOPIC: "geometry_msgs/msg/Twist",
            TRUTH_TOPIC: "std_msgs/msg/String",
        }
        for con, log_ns, raw in reader.messages():
            log_times.append(log_ns)
            msg = reader.deserialize(raw, con.msgtype)
            if con.topic == IMU_TOPIC:
                stamp = msg.header.stamp  # type: ignore[attr-defined]
                imu_t.append(stamp.sec * 10**9 + stamp.nanosec)
                acc_z.append(msg.linear_acceleration.z)  # type: ignore[attr-defined]
                assert msg.header.frame_id == "imu_link"  # type: ignore[attr-defined]
            elif con.topic == WHEELS_TOPIC:
                assert list(msg.name) == ["left_wheel", "right_wheel"]  # type: ignore[attr-defined]
                wheel_eff.append(list(msg.effort))  # type: ignore[attr-defined]
            elif con.topic == TRUTH_TOPIC:
                truth_json.append(msg.data)  # type: ignore[attr-defined]
    assert np.all(np.diff(log_times) >= 0)  # receive-time order
    np.testing.assert_array_equal(imu_t, res.groups[Group.IMU].t_ns)
    np.testing.assert_array_equal(acc_z, res.groups[Group.IMU].col("accel_z_m_s2"))
    np.testing.assert_array_equal(
        wheel_eff, res.groups[Group.WHEELS].cols("current_left_a", "current_right_a")
    )
    from_topic = [TruthEvent.from_dict(json.loads(d)) for d in truth_json]
    assert from_topic == res.truth == summary.truth == load_truth(sidecar_path(path))
    assert summary.messages[IMU_TOPIC] == 25 * 180


@pytest.mark.parametrize("ros2", [False, True])
def test_vectorised_imu_bytes_equal_rosbags_serialiser(ros2: bool) -> None:
    res = simulate("lift_back_driving", 2.0, seed=1)
    imu = res.groups[Group.IMU]
    ours = imu_messages(imu.t_ns[:5], imu.values[:5], MowerParams(), ros2=ros2, seq0=7)
    store = get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)
    for i, raw in enumerate(ours):
        typ = "sensor_msgs/msg/Imu"
        msg = (store.deserialize_cdr if ros2 else store.deserialize_ros1)(raw, typ)
        again = (store.serialize_cdr if ros2 else store.serialize_ros1)(msg, typ)
        assert bytes(again) == raw
        q = msg.orientation  # type: ignore[attr-defined]
        np.testing.assert_array_equal([q.w, q.x, q.y, q.z], imu.values[i, 6:10])
        if not ros2:
            assert msg.header.seq == 7 + i  # type: ignore[attr-defined]


@pytest.mark.parametrize("fmt", ["bag", "mcap"])
def test_same_seed_gives_a_byte_identical_log_and_another_seed_does_not(
    tmp_path: Path, fmt: str
) -> None:
    a, b, c = (tmp_path / f"{n}.{fmt}" for n in "abc")
    write_log(a, "collision_driving", 15.0, seed=3)
    write_log(b, "collision_driving", 15.0, seed=3)
    write_log(c, "collision_driving", 15.0, seed=4)
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()


def test_lz4_compressed_bag_is_smaller_and_reads_back(tmp_path: Path) -> None:
    plain, small = tmp_path / "p.bag", tmp_path / "s.bag"
    write_log(plain, "fault_free_flat", 10.0, seed=1)
    write_log(small, "fault_free_flat", 10.0, seed=1, compression="lz4")
    assert small.stat().st_size < 0.6 * plain.stat().st_size
    with AnyReader([small]) as reader:
        assert sum(c.msgcount for c in reader.connections) == 10 * (180 + 18 + 10)
    with pytest.raises(SimulationError, match="compression"):
        write_log(tmp_path / "x.mcap", "fault_free_flat", 1.0, seed=1, compression="lz4")


def test_writer_refuses_to_overwrite_and_needs_a_known_suffix(tmp_path: Path) -> None:
    path = tmp_path / "a.bag"
    write_log(path, "fault_free_standing", 1.0, seed=0)
    with pytest.raises(SimulationError, match="exists"):
        write_log(path, "fault_free_standing", 1.0, seed=0)
    with pytest.raises(SimulationError, match="format"):
        write_log(tmp_path / "a.txt", "fault_free_standing", 1.0, seed=0)
    with pytest.raises(SimulationError, match="does not match"):
        write_log(tmp_path / "b.bag", "fault_free_standing", 1.0, seed=0, fmt="mcap")
    with pytest.raises(SimulationError, match="seed"):
        write_log(tmp_path / "c.bag", "fault_free_standing", 1.0, seed=-1)


def test_sim_source_gives_the_same_rows_as_simulate_in_bounded_chunks() -> None:
    src = SimSource("lift_whole_driving", 35.0, seed=5)
    chunks = list(src.chunks())
    res = simulate("lift_whole_driving", 35.0, seed=5)
    for g in Group:
        rows = [c for c in chunks if c.group == g]
        assert max(len(c) for c in rows) <= 1800
        np.testing.assert_array_equal(np.concatenate([c.t_ns for c in rows]), res.groups[g].t_ns)
        np.testing.assert_array_equal(
            np.concatenate([c.values for c in rows]), res.groups[g].values
        )
        np.testing.assert_array_equal(np.concatenate([c.log_ns for c in rows]), res.log_ns[g])
    assert src.truth == res.truth
    stats = {s.topic: s for s in src.topic_stats()}
    assert stats[IMU_TOPIC].decoded == 35 * 180 and not stats[IMU_TOPIC].rejected


def test_realtime_sim_source_waits_for_the_log_clock() -> None:
    now = [0.0]
    slept: list[float] = []

    def sleep(dt: float) -> None:
        slept.append(dt)
        now[0] += dt

    src = SimSource(
        "fault_free_flat", 3.0, seed=1, realtime=True, clock=lambda: now[0], sleep=sleep
    )
    n = sum(len(c) for c in src.chunks())
    assert n == 3 * (180 + 18 + 10)
    assert sum(slept) == pytest.approx(3.0, abs=0.1)


def test_cli_lists_scenarios_writes_a_log_and_reports_bad_input(tmp_path: Path) -> None:
    app = get_app()
    runner = CliRunner()
    listing = runner.invoke(app, ["simulate", "--list"])
    assert listing.exit_code == 0 and "lift_front_driving" in listing.output
    out = tmp_path / "x.bag"
    ok = runner.invoke(
        app,
        [
            "simulate",
            "lift_front_standing",
            "--duration",
            "20",
            "--seed",
            "1",
            "--out",
            str(out),
            "--mass",
            "12",
        ],
    )
    assert ok.exit_code == 0, ok.output
    assert out.exists() and sidecar_path(out).exists()
    assert load_truth(sidecar_path(out))[0].kind == "lift_front"
    bad = runner.invoke(app, ["simulate", "lift_nothing", "--out", str(tmp_path / "y.bag")])
    assert bad.exit_code == 2 and "ERROR: unknown scenario" in bad.output
    heavy = runner.invoke(
        app, ["simulate", "fault_free_flat", "--out", str(tmp_path / "z.bag"), "--mass", "30"]
    )
    assert heavy.exit_code == 2 and "ERROR:" in heavy.output


@pytest.mark.slow
def test_smoke_suite_writes_every_case_and_one_truth_file(tmp_path: Path) -> None:
    suite_path = write_suite("smoke", tmp_path, compression="lz4")
    doc = json.loads(suite_path.read_text())
    assert suite_path.name == SUITE_FILE
    assert len(doc["logs"]) == 13
    kinds = {(e["kind"], e["mode"]) for log in doc["logs"] for e in log["events"]}
    assert len(kinds) == 12
    for log in doc["logs"]:
        assert (tmp_path / log["path"]).exists()
    free = [log for log in doc["logs"] if not log["events"]]
    assert free and free[0]["fault_free_s"] == free[0]["duration_s"]
