"""Reading logs into signal rows: formats, units, profiles, stamps, damage, counts."""

from __future__ import annotations

import math
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2

from mowerwatch.errors import LogReadError, ProfileError
from mowerwatch.signals import GROUP_FIELDS, TRACK_WIDTH_M, WHEEL_RADIUS_M, Group
from mowerwatch.sources.base import RawChunk
from mowerwatch.sources.rosbag_source import LogSource, open_log
from mowerwatch.truth import TRUTH_TOPIC, TruthEvent, save_truth, sidecar_path
from tests.sources.bagutil import (
    DEFAULT_TOPICS,
    ESC_TYPE,
    IMU_T,
    JS_T,
    T0_NS,
    TWIST_T,
    Classes,
    Msg,
    default_messages,
    typestore,
    write_log,
)

KINDS = [
    ("ros1", "log.bag"),
    ("mcap", "log_mcap"),
    ("sqlite3", "log_sqlite"),
    ("mcap-file", "log.mcap"),
]


def collect(src: LogSource) -> dict[Group, RawChunk]:
    """All chunks of a source concatenated per group."""
    parts: dict[Group, list[RawChunk]] = {}
    for chunk in src.chunks():
        parts.setdefault(chunk.group, []).append(chunk)
    return {
        g: RawChunk(
            g,
            np.concatenate([c.t_ns for c in cs]),
            np.concatenate([c.log_ns for c in cs]),
            np.concatenate([c.values for c in cs]),
        )
        for g, cs in parts.items()
    }


def col(chunk: RawChunk, name: str) -> np.ndarray:
    return chunk.values[:, GROUP_FIELDS[chunk.group].index(name)]


def write_default(tmp_path: Path, kind: str, name: str, seconds: float = 2.0, **kw: bool) -> Path:
    store = typestore(kind)
    return write_log(
        tmp_path / name,
        kind,
        DEFAULT_TOPICS,
        default_messages(seconds, store=store, **kw),
        store=store,
    )


@pytest.mark.parametrize(("kind", "name"), KINDS)
def test_default_log_decodes_to_si_values_in_every_format(
    tmp_path: Path, kind: str, name: str
) -> None:
    src = open_log(write_default(tmp_path, kind, name))
    data = collect(src)
    assert src.profile_name == "default"
    imu, wheels, cmd = data[Group.IMU], data[Group.WHEELS], data[Group.CMD]
    assert (len(imu), len(wheels), len(cmd)) == (360, 36, 20)
    k = np.arange(360)
    np.testing.assert_allclose(col(imu, "accel_x_m_s2"), 0.01 * k)
    np.testing.assert_allclose(col(imu, "accel_z_m_s2"), 9.82)
    np.testing.assert_allclose(col(imu, "gyro_z_rad_s"), 0.001 * k)
    np.testing.assert_allclose(col(imu, "quat_w"), 1.0)
    # header stamp (log time - 1 ms) wins over log time
    np.testing.assert_array_equal(imu.t_ns, imu.log_ns - 1_000_000)
    assert imu.log_ns[0] == T0_NS
    j = np.arange(36)
    np.testing.assert_allclose(col(wheels, "speed_left_rad_s"), 2.0 + 0.01 * j)
    np.testing.assert_allclose(col(wheels, "speed_right_rad_s"), 2.5 + 0.01 * j)
    np.testing.assert_allclose(col(wheels, "current_right_a"), 1.5)
    np.testing.assert_allclose(col(cmd, "linear_m_s"), 0.3)
    np.testing.assert_allclose(col(cmd, "angular_rad_s"), 0.1)
    np.testing.assert_array_equal(cmd.t_ns, cmd.log_ns)  # Twist has no header
    for st in src.topic_stats():
        assert st.read == st.decoded + sum(st.rejected.values())
        assert st.decoded == {"/imu/data": 360, "/wheels/state": 36, "/cmd_vel": 20}[st.topic]
    assert src.available[Group.WHEELS] == GROUP_FIELDS[Group.WHEELS]
    assert src.warnings() == []


def test_joint_state_is_read_by_name_not_position(tmp_path: Path) -> None:
    data = collect(open_log(write_default(tmp_path, "mcap", "sw", swapped_joints=True)))
    wheels = data[Group.WHEELS]
    np.testing.assert_allclose(col(wheels, "speed_left_rad_s")[:3], [2.0, 2.01, 2.02])
    np.testing.assert_allclose(col(wheels, "current_left_a"), 1.0)
    np.testing.assert_allclose(col(wheels, "current_right_a"), 1.5)


def test_zero_header_stamp_falls_back_to_log_time_and_bad_rows_are_rejected(
    tmp_path: Path,
) -> None:
    store = typestore("ros1")
    c = Classes(store)
    msgs = [
        Msg("/imu/data", T0_NS, c.imu(0, (0.0, 0.0, 9.8), (0, 0, 0), (1, 0, 0, 0))),
        Msg(
            "/imu/data",
            T0_NS + 10,
            c.imu(T0_NS + 5, (float("nan"), 0.0, 9.8), (0, 0, 0), (1, 0, 0, 0)),
        ),
        Msg("/imu/data", T0_NS + 20, c.imu(T0_NS + 15, (0.0, 0.0, 9.8), (0, 0, 0), (1, 0, 0, 0))),
        Msg(
            "/wheels/state",
            T0_NS + 30,
            c.joints(0, ["left_wheel", "right_wheel"], [1.0, 1.0], [0.5, 0.5]),
        ),
        Msg(
            "/wheels/state",
            T0_NS + 40,
            c.joints(0, ["left_wheel", "castor"], [1.0, 1.0], [0.5, 0.5]),
        ),
    ]
    src = open_log(write_log(tmp_path / "z.bag", "ros1", DEFAULT_TOPICS, msgs, store=store))
    data = collect(src)
    np.testing.assert_array_equal(data[Group.IMU].t_ns, [T0_NS, T0_NS + 15])
    np.testing.assert_array_equal(data[Group.WHEELS].t_ns, [T0_NS + 30])
    stats = {s.topic: s for s in src.topic_stats()}
    assert stats["/imu/data"].rejected == {"non_finite": 1}
    assert stats["/wheels/state"].rejected == {"missing_joint": 1}
    assert stats["/imu/data"].read == 3


def test_imu_without_orientation_gets_an_estimated_quaternion(tmp_path: Path) -> None:
    store = typestore("mcap")
    c = Classes(store)
    msgs = [
        Msg(
            "/imu/data",
            T0_NS + i,
            c.imu(T0_NS + i, (0, 0, 9.8), (0, 0, 0), (1, 0, 0, 0), orientation=False),
        )
        for i in range(5)
    ]
    msgs.append(
        Msg(
            "/wheels/state",
            T0_NS + 9,
            c.joints(T0_NS, ["left_wheel", "right_wheel"], [0, 0], [0, 0]),
        )
    )
    src = open_log(write_log(tmp_path / "o", "mcap", DEFAULT_TOPICS, msgs, store=store))
    assert "quat_w" in src.available[Group.IMU] and "quat_w" in src.derived[Group.IMU]
    assert "orientation_covariance[0] = -1" in src.orientation_source
    assert "accel_z_m_s2" in src.available[Group.IMU]
    imu = collect(src)[Group.IMU]
    assert len(imu) == 5
    np.testing.assert_allclose(col(imu, "quat_w"), 1.0, atol=1e-6)  # level, at rest
    np.testing.assert_allclose(col(imu, "accel_z_m_s2"), 9.8)


OPENMOWER_TOPICS = {
    "ll/imu/data_raw": IMU_T,
    "/ll/diff_drive/left_esc_status": ESC_TYPE,
    "ll/diff_drive/right_esc_status": ESC_TYPE,
    "ll/diff_drive/measured_twist": "geometry_msgs/msg/TwistStamped",
}


@pytest.mark.parametrize(("kind", "name"), [("ros1", "om.bag"), ("mcap", "om")])
def test_openmower_custom_esc_type_decodes_and_a_cycle_of_both_escs_is_one_row(
    tmp_path: Path, kind: str, name: str
) -> None:
    store = typestore(kind)  # the writer knows ESCStatus; the reader only the log's own defs
    c = Classes(store)
    msgs = [
        Msg("ll/imu/data_raw", T0_NS, c.imu(T0_NS, (0, 0, 9.8), (0, 0, 0), (1, 0, 0, 0))),
        Msg("/ll/diff_drive/left_esc_status", T0_NS + 10, c.esc(60, 1.25)),
        Msg("ll/diff_drive/right_esc_status", T0_NS + 20, c.esc(-30, 2.5)),
        Msg("/ll/diff_drive/left_esc_status", T0_NS + 30, c.esc(120, 1.5)),
        Msg("ll/diff_drive/measured_twist", T0_NS + 40, c.twist_stamped(T0_NS, 0.1, 0.0)),
    ]
    src = open_log(write_log(tmp_path / name, kind, OPENMOWER_TOPICS, msgs, store=store))
    assert src.profile_name == "openmower"
    wheels = collect(src)[Group.WHEELS]
    rad_s = 2 * math.pi / 60
    # left + right of one cycle -> one row at the right's time; the last left waits for its
    # partner and is released at the end of the log with the right side held
    np.testing.assert_array_equal(wheels.t_ns, [T0_NS + 20, T0_NS + 30])
    np.testing.assert_allclose(col(wheels, "speed_left_rad_s"), [60 * rad_s, 120 * rad_s])
    np.testing.assert_allclose(col(wheels, "speed_right_rad_s"), [-30 * rad_s, -30 * rad_s])
    np.testing.assert_allclose(col(wheels, "current_left_a"), [1.25, 1.5])
    np.testing.assert_allclose(col(wheels, "current_right_a"), [2.5, 2.5])
    assert "quat_w" in src.derived[Group.IMU]  # raw IMU: estimated
    stats = {s.topic: s for s in src.topic_stats()}
    assert stats["ll/diff_drive/measured_twist"].rejected == {"not_mapped": 1}


def test_esc_pairs_do_not_depend_on_chunking_and_a_lone_message_still_gives_a_row(
    tmp_path: Path,
) -> None:
    store = typestore("ros1")
    c = Classes(store)
    ms = 1_000_000
    left, right = "/ll/diff_drive/left_esc_status", "ll/diff_drive/right_esc_status"
    msgs = [Msg("ll/imu/data_raw", T0_NS, c.imu(T0_NS, (0, 0, 9.8), (0, 0, 0), (1, 0, 0, 0)))]
    for k in range(6):
        t = T0_NS + k * 55 * ms
        if k != 3:  # cycle 3 lost its left message
            msgs.append(Msg(left, t + 1, c.esc(10 + k, 1.0 + k)))
        if k != 4:  # cycle 4 lost its right message
            msgs.append(Msg(right, t + 2, c.esc(20 + k, 2.0 + k)))
    msgs.append(Msg(left, T0_NS + 5 * 55 * ms + 3, c.esc(99, 9.0)))  # repeats before a partner
    path = write_log(tmp_path / "om.bag", "ros1", OPENMOWER_TOPICS, msgs, store=store)
    whole = collect(open_log(path))[Group.WHEELS]
    one_by_one = collect(open_log(path, chunk_messages=1))[Group.WHEELS]
    np.testing.assert_array_equal(whole.t_ns, one_by_one.t_ns)
    np.testing.assert_array_equal(whole.values, one_by_one.values)
    rpm_left = np.round(col(whole, "speed_left_rad_s") * 60 / (2 * math.pi))
    rpm_right = np.round(col(whole, "speed_right_rad_s") * 60 / (2 * math.pi))
    # cycles 0-2 paired; 3: right alone (left held from 2); 4: left alone; 5: pair; then a
    # left of cycle 5 again (closes nothing open: the pair was complete) released at the end
    np.testing.assert_array_equal(rpm_left, [10, 11, 12, 12, 14, 15, 99])
    np.testing.assert_array_equal(rpm_right, [20, 21, 22, 23, 23, 25, 25])
    assert whole.t_ns.shape[0] == 7  # 11 ESC messages: every value reached a row


def test_generic_robot_bag_with_imu_and_odometry_derives_wheel_speeds(tmp_path: Path) -> None:
    store = typestore("ros1")
    c = Classes(store)
    topics = {"/base/imu": IMU_T, "/odom": "nav_msgs/msg/Odometry", "/cmd_vel": TWIST_T}
    msgs = [
        Msg(
            "/base/imu",
            T0_NS + i * 25_000_000,
            c.imu(T0_NS + i * 25_000_000, (0.1, 0, 9.8), (0, 0, 0.2), (1, 0, 0, 0)),
        )
        for i in range(80)
    ]  # 40 Hz for 2 s
    msgs += [
        Msg("/odom", T0_NS + i * 50_000_000 + 1, c.odometry(T0_NS + i * 50_000_000 + 1, 0.5, 0.2))
        for i in range(40)
    ]
    msgs += [Msg("/cmd_vel", T0_NS + i * 100_000_000 + 2, c.twist(0.5, 0.2)) for i in range(20)]
    msgs.sort(key=lambda m: m.log_ns)
    src = open_log(write_log(tmp_path / "robot.bag", "ros1", topics, msgs, store=store))
    assert src.profile_name == "auto"
    assert src.group_topics[Group.WHEELS] == ("/odom",)
    assert src.available[Group.WHEELS] == ("speed_left_rad_s", "speed_right_rad_s")
    assert src.derived[Group.WHEELS] == ("speed_left_rad_s", "speed_right_rad_s")
    data = collect(src)
    wheels = data[Group.WHEELS]
    half = TRACK_WIDTH_M / 2
    np.testing.assert_allclose(col(wheels, "speed_left_rad_s"), (0.5 - 0.2 * half) / WHEEL_RADIUS_M)
    np.testing.assert_allclose(
        col(wheels, "speed_right_rad_s"), (0.5 + 0.2 * half) / WHEEL_RADIUS_M
    )
    assert np.isnan(col(wheels, "current_left_a")).all()
    assert len(data[Group.IMU]) == 80
    np.testing.assert_allclose(col(data[Group.CMD], "angular_rad_s"), 0.2)


def test_explicit_profile_that_does_not_fit_names_the_logs_topics(tmp_path: Path) -> None:
    path = write_default(tmp_path, "mcap", "d", seconds=0.5)
    with pytest.raises(ProfileError) as err:
        open_log(path, "openmower")
    text = str(err.value)
    assert "\n" not in text
    assert "ll/imu/data_raw" in text and "/wheels/state (sensor_msgs/msg/JointState)" in text


def test_truth_topic_and_sidecar_are_read(tmp_path: Path) -> None:
    store = typestore("mcap")
    c = Classes(store)
    ev = TruthEvent("lift_front", "driving", T0_NS + 100, T0_NS + 900, size=10, size_unit="deg")
    msgs = default_messages(1.0, store=store)
    msgs.append(Msg(TRUTH_TOPIC, T0_NS + 100, c.string(ev.to_json())))
    msgs.append(Msg(TRUTH_TOPIC, T0_NS + 200, c.string("{not json")))
    msgs.sort(key=lambda m: m.log_ns)
    topics = {**DEFAULT_TOPICS, TRUTH_TOPIC: "std_msgs/msg/String"}
    src = open_log(write_log(tmp_path / "t", "mcap", topics, msgs, store=store))
    collect(src)
    assert src.truth == [ev]
    st = next(s for s in src.topic_stats() if s.topic == TRUTH_TOPIC)
    assert (st.read, st.decoded, dict(st.rejected)) == (2, 1, {"bad_truth": 1})

    plain = write_default(tmp_path, "ros1", "s.bag", seconds=0.5)
    save_truth(sidecar_path(plain), [ev])
    src2 = open_log(plain)
    collect(src2)
    assert src2.truth == [ev]


def test_chunks_are_bounded_and_promise_read_progress(tmp_path: Path) -> None:
    src = open_log(write_default(tmp_path, "ros1", "c.bag", seconds=3.0), chunk_messages=100)
    chunks = list(src.chunks())
    assert max(len(c) for c in chunks) <= 100
    promises = [c.read_upto_ns for c in chunks if c.read_upto_ns is not None]
    assert len(promises) >= 6 and promises == sorted(promises)
    for c in chunks:  # a promise covers every row yielded so far
        if c.read_upto_ns is not None:
            assert c.log_ns.max() <= c.read_upto_ns
    assert sum(len(c) for c in chunks) == 540 + 54 + 30


def test_text_file_named_bag_is_not_a_log(tmp_path: Path) -> None:
    path = tmp_path / "notes.bag"
    path.write_text("hello, this is not a bag\n")
    with pytest.raises(LogReadError, match="not a ROS1 bag"):
        open_log(path)
    with pytest.raises(LogReadError, match="does not exist"):
        open_log(tmp_path / "missing.bag")


@pytest.mark.parametrize(("kind", "name"), [("ros1", "cut.bag"), ("mcap-file", "cut.mcap")])
def test_truncated_log_fails_with_position_or_replays_readable_part_with_salvage(
    tmp_path: Path, kind: str, name: str
) -> None:
    path = write_default(tmp_path, kind, name, seconds=20.0)  # several chunks
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * 0.6)])
    with pytest.raises(LogReadError) as err:
        open_log(path)
    text = str(err.value)
    assert "truncated or corrupt" in text and "--salvage" in text and "\n" not in text
    assert "readable messages" in text
    src = open_log(path, salvage=True)
    data_s = collect(src)
    n_imu = len(data_s[Group.IMU])
    assert 0.3 * 3600 < n_imu < 0.7 * 3600  # roughly the 60 % before the cut
    np.testing.assert_allclose(col(data_s[Group.IMU], "accel_x_m_s2"), 0.01 * np.arange(n_imu))
    assert len(src.warnings()) == 1 and "damaged" in src.warnings()[0]
    for st in src.topic_stats():
        assert st.read == st.decoded + sum(st.rejected.values())


def test_unknown_profile_lists_builtins(tmp_path: Path) -> None:
    with pytest.raises(ProfileError, match="default, openmower, auto"):
        open_log(write_default(tmp_path, "ros1", "u.bag", seconds=0.2), "nosuch")


def test_user_toml_profile_maps_renamed_topics_with_scale(tmp_path: Path) -> None:
    store = typestore("mcap")
    c = Classes(store)
    topics = {"/sensors/imu": IMU_T, "/drive/joints": JS_T}
    msgs = [
        Msg("/sensors/imu", T0_NS + i, c.imu(T0_NS + i, (0, 0, 1.0), (0, 0, 0), (1, 0, 0, 0)))
        for i in range(3)
    ]
    msgs.append(
        Msg(
            "/drive/joints",
            T0_NS + 5,
            c.joints(T0_NS + 5, ["wl", "wr"], [10.0, 20.0], [100.0, 200.0]),
        )
    )
    log = write_log(tmp_path / "user", "mcap", topics, msgs, store=store)
    prof = tmp_path / "my.toml"
    prof.write_text(
        'name = "mine"\n'
        '[[topics]]\ngroup = "imu"\ntopic = "sensors/imu"\ntype = "sensor_msgs/Imu"\n'
        '[topics.fields]\naccel_z_m_s2 = { path = "linear_acceleration.z", scale = 9.82 }\n'
        '[[topics]]\ngroup = "wheels"\ntopic = "/drive/joints"\ntype = "sensor_msgs/JointState"\n'
        '[topics.fields]\nspeed_left_rad_s = "velocity[wl]"\n'
        'current_right_a = { path = "effort[wr]", scale = 0.01 }\n'
    )
    src = open_log(log, prof)
    assert src.profile_name == "mine"
    data = collect(src)
    np.testing.assert_allclose(col(data[Group.IMU], "accel_z_m_s2"), 9.82)
    assert np.isnan(col(data[Group.IMU], "accel_x_m_s2")).all()
    np.testing.assert_allclose(col(data[Group.WHEELS], "current_right_a"), 2.0)
    assert src.available[Group.WHEELS] == ("speed_left_rad_s", "current_right_a")


def test_corrupt_record_mid_file_names_where_and_salvage_keeps_the_part_before(
    tmp_path: Path,
) -> None:
    path = write_default(tmp_path, "ros1", "mid.bag", seconds=20.0)
    data = bytearray(path.read_bytes())
    at = data.find(b"op=\x02", len(data) // 3)  # a message record header inside a chunk
    data[at - 30 : at + 30] = b"\xff" * 60
    path.write_bytes(bytes(data))
    with pytest.raises(LogReadError) as err:
        collect(open_log(path))
    text = str(err.value)
    assert "is corrupt" in text and "readable messages (last: /" in text and "\n" not in text
    src = open_log(path, salvage=True)
    rows = sum(len(c) for c in collect(src).values())
    assert 500 < rows < 4160
    assert f"after {rows} readable messages" in src.warnings()[0]


def test_messages_that_do_not_deserialize_are_rejected_as_decode_error(tmp_path: Path) -> None:
    store = typestore("mcap")
    msgs = default_messages(0.2, store=store)
    out = tmp_path / "g2"  # JointState messages after the 6th are cut to 9 bytes
    with Writer2(out, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {t: w.add_connection(t, ty, typestore=store) for t, ty in DEFAULT_TOPICS.items()}
        for i, m in enumerate(msgs):
            raw = bytes(store.serialize_cdr(m.msg, DEFAULT_TOPICS[m.topic]))
            if m.topic == "/wheels/state" and i > 5:
                raw = raw[:9]
            w.write(conns[m.topic], m.log_ns, raw)
    src = open_log(out)
    data = collect(src)
    stats = {s.topic: s for s in src.topic_stats()}
    assert stats["/wheels/state"].rejected["decode_error"] >= 1
    assert stats["/wheels/state"].decoded + stats["/wheels/state"].rejected["decode_error"] == 3
    assert len(data[Group.IMU]) == 36


def test_ros2_sqlite_bag_without_definitions_uses_the_default_typestore(tmp_path: Path) -> None:
    path = write_default(tmp_path, "sqlite3", "nodefs", seconds=0.5)
    (db,) = path.glob("*.db3")
    con = sqlite3.connect(db)
    con.execute("DELETE FROM message_definitions")
    con.commit()
    con.close()
    data = collect(open_log(path))
    assert len(data[Group.IMU]) == 90
    np.testing.assert_allclose(col(data[Group.WHEELS], "current_left_a"), 1.0)
