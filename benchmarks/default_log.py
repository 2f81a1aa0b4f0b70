"""The synthetic default-profile log the benchmarks read (shared by bench_replay and
bench_source; not the simulator: no physics, only the message mix of a real mower log).

Topics, all stamped in the header and the bag: ``/imu/data`` sensor_msgs/Imu at 180 Hz
(level orientation with 0.002 noise on y, gyro noise 0.01 rad/s, accel noise 0.05 m/s^2 about
+9.82 m/s^2 on z), ``/wheels/state`` sensor_msgs/JointState ``[left_wheel, right_wheel]`` at
18 Hz (velocity rad/s, effort A), ``/cmd_vel`` geometry_msgs/Twist at 10 Hz. The mower drives
straight at 0.3 m/s (0.283 A per motor) and stands one minute in every five. Messages are
generated and written one minute at a time, so writing an hour stays small in memory.

    from default_log import write_default_log   # with benchmarks/ on sys.path
    n_messages = write_default_log(Path("default.bag"), 600.0)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

T0_NS = 1_700_000_000_000_000_000
"""Log clock of the first message, ns."""

STREAMS: tuple[tuple[str, str, float], ...] = (
    ("/imu/data", "sensor_msgs/msg/Imu", 180.0),
    ("/wheels/state", "sensor_msgs/msg/JointState", 18.0),
    ("/cmd_vel", "geometry_msgs/msg/Twist", 10.0),
)
"""(topic, message type, rate Hz) of every stream, in connection order."""

FORMATS: tuple[str, ...] = ("ros1", "mcap")


def write_default_log(path: Path, duration_s: float, *, fmt: str = "ros1", seed: int = 1) -> int:
    """Write ``duration_s`` seconds of the default-profile log to ``path`` and return the
    number of messages.

    ``fmt``: ``"ros1"`` (a .bag file, Noetic definitions, headers with seq) or ``"mcap"``
    (a ROS2 bag directory with MCAP storage, CDR). An existing ROS1 file is replaced.
    """
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2
    from rosbags.typesys import Stores, get_typestore

    if fmt not in FORMATS:
        raise ValueError(f"fmt={fmt!r}; choose one of {FORMATS}")
    ros1 = fmt == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.LATEST)
    imu_t, js_t, tw_t = (ts.types[ty] for _topic, ty, _hz in STREAMS)
    header_t, time_t = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    vec3, quat = ts.types["geometry_msgs/msg/Vector3"], ts.types["geometry_msgs/msg/Quaternion"]
    seq = {"seq": 0} if ros1 else {}
    serialize = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    rng = np.random.default_rng(seed)
    cov = np.zeros(9)
    n_msgs = 0
    if ros1:
        path.unlink(missing_ok=True)
    writer = Writer1(path) if ros1 else Writer2(path, version=9, storage_plugin=StoragePlugin.MCAP)
    with writer as w:
        c_imu, c_js, c_tw = (
            w.add_connection(topic, ty, typestore=ts) for topic, ty, _hz in STREAMS
        )
        block_s = 60.0
        for b0 in np.arange(0.0, duration_s, block_s):
            b1 = min(duration_s, b0 + block_s)
            driving = int(b0 // block_s) % 5 != 4  # stand one minute in five
            msgs: list[tuple[int, object, bytes]] = []
            for hz, kind in ((180.0, "imu"), (18.0, "js"), (10.0, "tw")):
                tk = np.arange(np.ceil(b0 * hz), np.ceil(b1 * hz)) / hz
                noise = rng.normal(size=(tk.shape[0], 6))
                for k, t in enumerate(tk):
                    t_ns = T0_NS + round(t * 1e9)
                    stamp = time_t(sec=t_ns // 10**9, nanosec=t_ns % 10**9)
                    hdr = header_t(**seq, stamp=stamp, frame_id="imu_link")
                    nz = noise[k]
                    if kind == "imu":
                        msg = imu_t(
                            header=hdr,
                            orientation=quat(x=0.0, y=0.002 * nz[0], z=0.0, w=1.0),
                            orientation_covariance=cov,
                            angular_velocity=vec3(x=0.01 * nz[1], y=0.01 * nz[2], z=0.01 * nz[3]),
                            angular_velocity_covariance=cov,
                            linear_acceleration=vec3(
                                x=0.05 * nz[4], y=0.05 * nz[5], z=9.82 + 0.05 * nz[0]
                            ),
                            linear_acceleration_covariance=cov,
                        )
                        msgs.append((t_ns, c_imu, serialize(msg, imu_t.__msgtype__)))
                    elif kind == "js":
                        w_rad_s = 0.3 / 0.1225 if driving else 0.0
                        i_a = 0.283 if driving else 0.02
                        msg = js_t(
                            header=hdr,
                            name=["left_wheel", "right_wheel"],
                            position=np.zeros(2),
                            velocity=np.array([w_rad_s + 0.02 * nz[0], w_rad_s + 0.02 * nz[1]]),
                            effort=np.array([i_a + 0.02 * nz[2], i_a + 0.02 * nz[3]]),
                        )
                        msgs.append((t_ns, c_js, serialize(msg, js_t.__msgtype__)))
                    else:
                        v = 0.3 if driving else 0.0
                        msg = tw_t(
                            linear=vec3(x=v, y=0.0, z=0.0), angular=vec3(x=0.0, y=0.0, z=0.0)
                        )
                        msgs.append((t_ns, c_tw, serialize(msg, tw_t.__msgtype__)))
            msgs.sort(key=lambda m: m[0])
            for t_ns, conn, raw in msgs:
                w.write(conn, t_ns, raw)  # type: ignore[arg-type]
            n_msgs += len(msgs)
    return n_msgs
