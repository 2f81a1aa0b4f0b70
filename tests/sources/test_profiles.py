"""Profiles: built-ins, TOML files, matching against a log's topics, auto-detection."""

from __future__ import annotations

from pathlib import Path

import pytest

from mowerwatch.errors import ProfileError
from mowerwatch.signals import Group
from mowerwatch.sources.profiles import (
    BODY_LINEAR,
    FieldMap,
    Profile,
    TopicMap,
    auto_profile,
    builtin_match,
    get_profile,
    load_profile_file,
    normalize_msgtype,
    resolve,
)

EXAMPLE = Path(__file__).resolve().parents[2] / "docs" / "profile_example.toml"


def test_unknown_profile_name_lists_the_builtins() -> None:
    with pytest.raises(ProfileError) as err:
        get_profile("roomba")
    assert "default, openmower, auto" in str(err.value)


def test_documented_example_profile_loads_with_its_conversions() -> None:
    prof = load_profile_file(EXAMPLE)
    assert prof.name == "example_robot"
    imu = prof.topics[0]
    assert imu.topics == ("/robot/imu", "/imu/data")
    assert imu.msgtype == "sensor_msgs/msg/Imu"
    accel = next(f for f in imu.fields if f.signal == "accel_z_m_s2")
    assert accel.scale == pytest.approx(9.82)
    wheels = prof.topics[1]
    assert next(f for f in wheels.fields if f.signal == "current_left_a").scale == 0.001
    assert not prof.topics[2].required


def test_profile_file_errors_are_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(
        '[[topics]]\ngroup = "imu"\ntopic = "/i"\ntype = "sensor_msgs/Imu"\n'
        '[topics.fields]\nspeed_left_rad_s = "x"\n'
    )
    with pytest.raises(ProfileError) as err:
        get_profile(bad)
    assert "not a field of group imu" in str(err.value) and "\n" not in str(err.value)
    bad.write_text("name = [unclosed")
    with pytest.raises(ProfileError, match="not valid TOML"):
        get_profile(str(bad))
    with pytest.raises(ProfileError, match="does not exist"):
        get_profile(tmp_path / "none.toml")


def test_topics_match_with_or_without_leading_slash() -> None:
    log = {
        "/ll/imu/data_raw": "sensor_msgs/msg/Imu",
        "ll/diff_drive/left_esc_status": "mower_msgs/msg/ESCStatus",
        "/ll/diff_drive/right_esc_status": "mower_msgs/msg/ESCStatus",
    }
    prof = builtin_match(log)
    assert prof is not None and prof.name == "openmower"
    mapping = resolve(prof, log)
    assert [r.topic for r in mapping.resolved] == list(log)
    assert [tm.topics for tm in mapping.missing_optional] == [("cmd_vel", "ll/cmd_vel")]


def test_wrong_type_on_a_required_topic_fails_and_names_the_logs_topics() -> None:
    log = {"/imu/data": "sensor_msgs/msg/Imu", "/wheels/state": "std_msgs/msg/String"}
    with pytest.raises(ProfileError) as err:
        resolve(get_profile("default"), log)  # type: ignore[arg-type]
    text = str(err.value)
    assert "/wheels/state is std_msgs/msg/String, expected sensor_msgs/msg/JointState" in text
    assert "The log has: /imu/data (sensor_msgs/msg/Imu), /wheels/state" in text


def test_auto_detection_picks_imu_wheel_joints_and_command() -> None:
    log = {
        "/a/imu": "sensor_msgs/msg/Imu",
        "/b/imu": "sensor_msgs/msg/Imu",
        "/joint_states": "sensor_msgs/msg/JointState",
        "/nav/cmd_vel": "geometry_msgs/Twist",
        "/odom": "nav_msgs/msg/Odometry",
    }
    prof = auto_profile(
        log, {"/a/imu": 10, "/b/imu": 500}, {"/joint_states": ["arm", "wheel_left", "wheel_right"]}
    )
    by_group = {tm.group: tm for tm in prof.topics}
    assert by_group[Group.IMU].topics == ("/b/imu",)
    assert by_group[Group.WHEELS].topics == ("/joint_states",)
    assert [f.path for f in by_group[Group.WHEELS].fields] == [
        "velocity[wheel_left]",
        "velocity[wheel_right]",
    ]
    assert by_group[Group.CMD].msgtype == "geometry_msgs/msg/Twist"
    # without usable joint names, odometry gives derived wheel speeds
    prof2 = auto_profile(log, None, {"/joint_states": ["a", "b"]})
    wheels = next(tm for tm in prof2.topics if tm.group is Group.WHEELS)
    assert wheels.topics == ("/odom",) and wheels.derives_wheel_speed
    assert wheels.fields[0] == FieldMap(BODY_LINEAR, "twist.twist.linear.x")


def test_auto_detection_with_nothing_usable_names_the_topics() -> None:
    with pytest.raises(ProfileError, match=r"The log has: /chatter \(std_msgs/msg/String\)"):
        auto_profile({"/chatter": "std_msgs/msg/String"})


def test_a_signal_mapped_twice_is_rejected() -> None:
    tm = TopicMap(
        Group.CMD, ("/a",), "geometry_msgs/msg/Twist", (FieldMap("linear_m_s", "linear.x"),)
    )
    with pytest.raises(ProfileError, match="mapped twice"):
        Profile("twice", "", (tm, tm))


def test_msgtype_spellings_are_normalised() -> None:
    assert normalize_msgtype("sensor_msgs/Imu") == "sensor_msgs/msg/Imu"
    assert normalize_msgtype("sensor_msgs/msg/Imu") == "sensor_msgs/msg/Imu"
