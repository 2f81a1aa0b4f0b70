"""Writing small test logs with rosbags' own writers (ROS1 .bag, ROS2 mcap/sqlite3 folders,
single .mcap files), including the custom OpenMower type mower_msgs/ESCStatus."""

from __future__ import annotations

import math
import shutil
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from mowerwatch.sim.layouts import ESC_STATUS_MSG
from mowerwatch.sim.layouts import ESC_STATUS_TYPE as ESC_TYPE


def typestore(kind: str = "mcap", custom: bool = True) -> Typestore:
    """The store to write ``kind`` with (ROS1 Noetic definitions for ``ros1``: headers carry
    ``seq``; else the ROS2 default), plus mower_msgs/ESCStatus when ``custom``."""
    store = get_typestore(Stores.ROS1_NOETIC if kind == "ros1" else Stores.LATEST)
    if custom:
        store.register(get_types_from_msg(ESC_STATUS_MSG, ESC_TYPE))
    return store


@dataclass
class Msg:
    """One message to write: topic, log time, message object."""

    topic: str
    log_ns: int
    msg: Any


class Classes:
    """Shortcuts to message classes of a typestore."""

    def __init__(self, store: Typestore) -> None:
        self.store = store
        self.Time = store.types["builtin_interfaces/msg/Time"]
        self.Header = store.types["std_msgs/msg/Header"]
        self.Vector3 = store.types["geometry_msgs/msg/Vector3"]
        self.Quaternion = store.types["geometry_msgs/msg/Quaternion"]
        self.Twist = store.types["geometry_msgs/msg/Twist"]

    def header(self, stamp_ns: int, frame: str = "base_link") -> Any:
        """A std_msgs/Header with the given stamp (``seq`` 0 where the store has it)."""
        names = [n for n, _ in self.store.fielddefs["std_msgs/msg/Header"][1]]
        seq = {"seq": 0} if "seq" in names else {}
        return self.Header(
            **seq, stamp=self.Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id=frame
        )

    def imu(
        self,
        stamp_ns: int,
        accel: tuple[float, float, float],
        gyro: tuple[float, float, float],
        quat_wxyz: tuple[float, float, float, float],
        *,
        orientation: bool = True,
        frame: str = "imu_link",
    ) -> Any:
        """sensor_msgs/Imu (orientation_covariance[0] = -1 when not ``orientation``)."""
        cov = np.zeros(9)
        if not orientation:
            cov[0] = -1.0
        w, x, y, z = quat_wxyz
        return self.store.types["sensor_msgs/msg/Imu"](
            header=self.header(stamp_ns, frame),
            orientation=self.Quaternion(x=x, y=y, z=z, w=w),
            orientation_covariance=cov,
            angular_velocity=self.Vector3(x=gyro[0], y=gyro[1], z=gyro[2]),
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=self.Vector3(x=accel[0], y=accel[1], z=accel[2]),
            linear_acceleration_covariance=np.zeros(9),
        )

    def joints(
        self, stamp_ns: int, names: list[str], velocity: list[float], effort: list[float]
    ) -> Any:
        """sensor_msgs/JointState."""
        return self.store.types["sensor_msgs/msg/JointState"](
            header=self.header(stamp_ns),
            name=names,
            position=np.zeros(len(names)),
            velocity=np.array(velocity, dtype=np.float64),
            effort=np.array(effort, dtype=np.float64),
        )

    def twist(self, linear_x: float, angular_z: float) -> Any:
        """geometry_msgs/Twist."""
        return self.Twist(
            linear=self.Vector3(x=linear_x, y=0.0, z=0.0),
            angular=self.Vector3(x=0.0, y=0.0, z=angular_z),
        )

    def twist_stamped(self, stamp_ns: int, linear_x: float, angular_z: float) -> Any:
        """geometry_msgs/TwistStamped."""
        return self.store.types["geometry_msgs/msg/TwistStamped"](
            header=self.header(stamp_ns), twist=self.twist(linear_x, angular_z)
        )

    def odometry(self, stamp_ns: int, v_m_s: float, yaw_rate_rad_s: float) -> Any:
        """nav_msgs/Odometry with body speed and yaw rate."""
        t = self.store.types
        pose = t["geometry_msgs/msg/PoseWithCovariance"](
            pose=t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                orientation=self.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
            ),
            covariance=np.zeros(36),
        )
        twist = t["geometry_msgs/msg/TwistWithCovariance"](
            twist=self.twist(v_m_s, yaw_rate_rad_s), covariance=np.zeros(36)
        )
        return t["nav_msgs/msg/Odometry"](
            header=self.header(stamp_ns, "odom"), child_frame_id="base_link", pose=pose, twist=twist
        )

    def esc(self, rpm: int, current_a: float, status: int = 0) -> Any:
        """mower_msgs/ESCStatus (needs the custom typestore)."""
        return self.store.types[ESC_TYPE](
            status=status,
            current=current_a,
            tacho=0,
            rpm=rpm,
            temperature_motor=30.0,
            temperature_pcb=30.0,
        )

    def string(self, data: str) -> Any:
        """std_msgs/String."""
        return self.store.types["std_msgs/msg/String"](data=data)


def write_log(
    path: Path,
    kind: str,
    topics: dict[str, str],
    messages: Iterable[Msg],
    store: Typestore | None = None,
) -> Path:
    """Write messages (in the given order) to ``path``.

    ``kind``: ``ros1`` (a .bag file), ``mcap`` / ``sqlite3`` (a ROS2 bag folder), ``mcap-file``
    (a single .mcap file: the folder's storage file moved to ``path``). ``topics``: {topic:
    msgtype}. Returns the path to hand to the reader.
    """
    store = store or typestore(kind)
    if kind == "ros1":
        with Writer1(path) as w1:
            conns = {t: w1.add_connection(t, ty, typestore=store) for t, ty in topics.items()}
            for m in messages:
                w1.write(conns[m.topic], m.log_ns, store.serialize_ros1(m.msg, topics[m.topic]))
        return path
    folder = path.with_suffix("") if kind == "mcap-file" else path
    plugin = StoragePlugin.SQLITE3 if kind == "sqlite3" else StoragePlugin.MCAP
    with Writer2(folder, version=9, storage_plugin=plugin) as w2:
        conns = {t: w2.add_connection(t, ty, typestore=store) for t, ty in topics.items()}
        for m in messages:
            w2.write(conns[m.topic], m.log_ns, store.serialize_cdr(m.msg, topics[m.topic]))
    if kind == "mcap-file":
        (storage,) = folder.glob("*.mcap")
        shutil.move(storage, path)
        shutil.rmtree(folder)
    return path


IMU_T = "sensor_msgs/msg/Imu"
JS_T = "sensor_msgs/msg/JointState"
TWIST_T = "geometry_msgs/msg/Twist"
T0_NS = 1_700_000_000_000_000_000


def default_messages(
    seconds: float,
    *,
    imu_hz: float = 180.0,
    wheel_hz: float = 18.0,
    cmd_hz: float = 10.0,
    store: Typestore | None = None,
    swapped_joints: bool = False,
) -> list[Msg]:
    """A default-profile log: a mower driving at 0.3 m/s with known, time-dependent values.

    IMU: accel = (0.01*k, 0.0, 9.82), gyro z = 0.001*k (k = message index), quaternion
    identity but for x = 1e-5 * (k % 3) (a live filter's output is never exactly constant).
    Wheels: velocity left = 2.0 + 0.01*j, right = 2.5 + 0.01*j, effort 1.0/1.5 A.
    Header stamps = log time - 1 ms. Cmd: 0.3 m/s, 0.1 rad/s.
    """
    c = Classes(store or typestore())
    out: list[Msg] = []
    for k in range(int(seconds * imu_hz)):
        t = T0_NS + int(k * 1e9 / imu_hz)
        out.append(
            Msg(
                "/imu/data",
                t,
                c.imu(
                    t - 1_000_000,
                    (0.01 * k, 0.0, 9.82),
                    (0.0, 0.0, 0.001 * k),
                    (math.sqrt(1.0 - (1e-5 * (k % 3)) ** 2), 1e-5 * (k % 3), 0.0, 0.0),
                ),
            )
        )
    for j in range(int(seconds * wheel_hz)):
        t = T0_NS + int(j * 1e9 / wheel_hz) + 7
        names = ["left_wheel", "right_wheel"]
        vel = [2.0 + 0.01 * j, 2.5 + 0.01 * j]
        eff = [1.0, 1.5]
        if swapped_joints:
            names, vel, eff = names[::-1], vel[::-1], eff[::-1]
        out.append(Msg("/wheels/state", t, c.joints(t - 1_000_000, names, vel, eff)))
    for i in range(int(seconds * cmd_hz)):
        t = T0_NS + int(i * 1e9 / cmd_hz) + 11
        out.append(Msg("/cmd_vel", t, c.twist(0.3, 0.1)))
    out.sort(key=lambda m: m.log_ns)
    return out


DEFAULT_TOPICS = {"/imu/data": IMU_T, "/wheels/state": JS_T, "/cmd_vel": TWIST_T}


def write_openmower_log(path: Path, res: Any, *, placeholder: bool = False) -> Path:
    """The simulated run in OpenMower's layout (:mod:`mowerwatch.sim.layouts`): raw IMU, two
    ESC status topics (int16 rpm, A), and cmd_vel. ``placeholder``: the IMU topic is
    /imu/data with a constant identity quaternion and covariance 0 instead."""
    from dataclasses import replace

    from mowerwatch.sim.layouts import get_layout
    from mowerwatch.sim.writer import write_result

    layout = get_layout("openmower")
    if placeholder:
        layout = replace(layout, imu_topic="/imu/data", imu_orientation="identity")
    return write_result(path, res, layout)


def write_sim_default_log(path: Path, res: Any, mount: Any = None) -> Path:
    """A simulated run in the ``raw-imu`` layout (the default one without orientation,
    REP-145 ``orientation_covariance[0] = -1``), its IMU optionally mounted: ``mount`` is a
    scipy Rotation taking IMU-frame vectors into the body frame (None: z-up); no truth
    topic (a user's own log)."""
    from dataclasses import replace

    from mowerwatch.signals import Group, GroupChunk
    from mowerwatch.sim.writer import write_result

    if mount is not None:
        imu = res.groups[Group.IMU]
        vals = imu.values.copy()
        inv = mount.inv().as_matrix()
        vals[:, 0:3] = imu.values[:, 0:3] @ inv.T
        vals[:, 3:6] = imu.values[:, 3:6] @ inv.T
        res = replace(res, groups={**res.groups, Group.IMU: GroupChunk(Group.IMU, imu.t_ns, vals)})
    return write_result(path, res, "raw-imu", truth_topic=False)


def holed_copy(src: Path, dst: Path, topic: str, hole_s: tuple[float, float]) -> Path:
    """``src`` (a ROS1 bag) without ``topic``'s messages in ``hole_s`` (s after the first)."""
    from rosbags.rosbag1 import Reader

    with Reader(src) as reader, Writer1(dst) as writer:
        conns = {
            c.id: writer.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest)
            for c in reader.connections
        }
        t0 = reader.start_time
        for c, t, data in reader.messages():
            if c.topic == topic and hole_s[0] <= (t - t0) * 1e-9 < hole_s[1]:
                continue
            writer.write(conns[c.id], t, data)
    return dst
