"""The byte-level Imu decoder gives exactly what rosbags' deserializer gives."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from mowerwatch.signals import Group
from mowerwatch.sources.base import TopicStats
from mowerwatch.sources.decode import TopicDecoder
from mowerwatch.sources.fastdecode import IMU_PATH_INDEX, decode_imu, imu_layout
from mowerwatch.sources.profiles import ResolvedTopic, default_profile, imu_topic
from tests.sources.bagutil import Classes


def imu_bytes(store_name: Stores, cdr: bool, n: int, seed: int) -> list[bytes]:
    """Random Imu messages with frame ids of varying length, serialized."""
    store = get_typestore(store_name)
    c = Classes(store)
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        vals = rng.normal(size=10)
        msg = c.imu(
            int(rng.integers(0, 2**40)),
            tuple(vals[:3]),
            tuple(vals[3:6]),
            tuple(vals[6:10]),
            frame="f" * int(rng.integers(0, 9)),
            orientation=bool(i % 3),
        )
        msg.linear_acceleration_covariance[4] = vals[0] * 7
        out.append(
            bytes(
                store.serialize_cdr(msg, "sensor_msgs/msg/Imu")
                if cdr
                else store.serialize_ros1(msg, "sensor_msgs/msg/Imu")
            )
        )
    return out


@pytest.mark.parametrize(
    ("store_name", "cdr"),
    [(Stores.LATEST, True), (Stores.ROS1_NOETIC, False), (Stores.LATEST, False)],
)
def test_fast_imu_decode_matches_rosbags_deserialize(store_name: Stores, cdr: bool) -> None:
    store = get_typestore(store_name)
    raws = imu_bytes(store_name, cdr, 200, seed=3)
    seq = imu_layout(store.fielddefs)
    assert seq is (store_name == Stores.ROS1_NOETIC)
    ok, stamp_ns, block = decode_imu(raws, cdr, bool(seq))
    assert ok.all()
    deser = store.deserialize_cdr if cdr else store.deserialize_ros1
    for i in (0, 1, 57, 199):
        msg: Any = deser(raws[i], "sensor_msgs/msg/Imu")
        assert stamp_ns[i] == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        assert block[i, IMU_PATH_INDEX["linear_acceleration.x"]] == msg.linear_acceleration.x
        assert block[i, IMU_PATH_INDEX["orientation.w"]] == msg.orientation.w
        assert block[i, IMU_PATH_INDEX["angular_velocity.z"]] == msg.angular_velocity.z
        np.testing.assert_array_equal(block[i, 4:13], msg.orientation_covariance)
        np.testing.assert_array_equal(block[i, 28:37], msg.linear_acceleration_covariance)


@pytest.mark.parametrize(
    ("store_name", "cdr"), [(Stores.LATEST, True), (Stores.ROS1_NOETIC, False)]
)
def test_fast_and_slow_decoder_paths_give_identical_rows(store_name: Stores, cdr: bool) -> None:
    store = get_typestore(store_name)
    raws = imu_bytes(store_name, cdr, 300, seed=5)
    raws[10] = raws[10][:-3]  # a damaged message: both paths must reject it the same way
    deser = store.deserialize_cdr if cdr else store.deserialize_ros1
    rt = ResolvedTopic(imu_topic(["/imu"]), "/imu", "sensor_msgs/msg/Imu")
    fast_stats, slow_stats = (TopicStats("/imu", "Imu", "imu") for _ in range(2))
    fast = TopicDecoder(rt, default_profile(), deser, cdr, fast_stats, store.fielddefs)
    slow = TopicDecoder(rt, default_profile(), deser, cdr, slow_stats, None)
    assert fast.fast and not slow.fast
    log_ns = list(range(1000, 1300))
    a = fast.decode(log_ns, raws)
    b = slow.decode(log_ns, raws)
    assert a.group is Group.IMU and a.cols == b.cols
    np.testing.assert_array_equal(a.t_ns, b.t_ns)
    np.testing.assert_array_equal(a.values, b.values)  # NaN-aware, bit-exact otherwise
    assert fast_stats.rejected == slow_stats.rejected == {"decode_error": 1}
    assert np.isnan(a.values[0, 6:10]).all()  # i=0: orientation_covariance[0] == -1
    assert np.isfinite(a.values[1, 6:10]).all()


def test_big_endian_cdr_is_left_to_the_deserializer() -> None:
    raws = imu_bytes(Stores.LATEST, True, 2, seed=1)
    be = bytearray(raws[0])
    be[1] = 0  # encapsulation 00 00 = CDR big endian
    ok, _, _ = decode_imu([bytes(be), raws[1]], True)
    assert ok.tolist() == [False, True]
