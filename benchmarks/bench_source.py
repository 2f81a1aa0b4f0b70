"""Benchmark: the log source (read + decode + map to signals) against bare rosbags.

Writes a default-profile log (180 Hz Imu, 18 Hz JointState, 10 Hz Twist; 10 minutes unless
``--minutes``) with rosbags' Writer (ROS1 with the Noetic definitions, so headers carry
seq), then times in the same run:

(a) ``AnyReader.messages()`` + ``typestore.deserialize_*`` of every message (the baseline),
(b) iterating ``open_log(path).chunks()`` (everything mowerwatch's source does),

and prints both, the ratio, and per-message costs. Run:

    .venv/bin/python benchmarks/bench_source.py [--minutes 10] [--format ros1|mcap] [--repeat 3]
        [--memory]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from mowerwatch.sources.rosbag_source import open_log

T0_NS = 1_700_000_000_000_000_000


def write_default_log(path: Path, minutes: float, fmt: str) -> int:
    """Write the benchmark log; returns the number of messages."""
    store = get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.LATEST)
    seq = {"seq": 0} if fmt == "ros1" else {}
    ty = store.types
    time_t, header_t = ty["builtin_interfaces/msg/Time"], ty["std_msgs/msg/Header"]
    vec, quat = ty["geometry_msgs/msg/Vector3"], ty["geometry_msgs/msg/Quaternion"]
    rng = np.random.default_rng(7)
    seconds = minutes * 60.0
    streams: list[tuple[str, str, float]] = [
        ("/imu/data", "sensor_msgs/msg/Imu", 180.0),
        ("/wheels/state", "sensor_msgs/msg/JointState", 18.0),
        ("/cmd_vel", "geometry_msgs/msg/Twist", 10.0),
    ]
    events: list[tuple[int, int]] = []
    for k, (_t, _ty, hz) in enumerate(streams):
        n = int(seconds * hz)
        events += [(T0_NS + int(i * 1e9 / hz) + k, k) for i in range(n)]
    events.sort()
    zeros9 = np.zeros(9)

    def message(kind: int, t_ns: int) -> object:
        hdr = header_t(**seq, stamp=time_t(sec=t_ns // 10**9, nanosec=t_ns % 10**9),
                       frame_id="base")
        if kind == 0:
            a = rng.normal(0.0, 0.05, 6)
            return ty["sensor_msgs/msg/Imu"](
                header=hdr, orientation=quat(x=0.0, y=0.0, z=0.0, w=1.0),
                orientation_covariance=zeros9,
                angular_velocity=vec(x=a[0], y=a[1], z=a[2]), angular_velocity_covariance=zeros9,
                linear_acceleration=vec(x=a[3], y=a[4], z=9.82 + a[5]),
                linear_acceleration_covariance=zeros9)
        if kind == 1:
            return ty["sensor_msgs/msg/JointState"](
                header=hdr, name=["left_wheel", "right_wheel"], position=np.zeros(2),
                velocity=rng.normal(2.4, 0.05, 2), effort=rng.normal(1.0, 0.1, 2))
        return ty["geometry_msgs/msg/Twist"](linear=vec(x=0.3, y=0.0, z=0.0),
                                            angular=vec(x=0.0, y=0.0, z=0.0))

    if fmt == "ros1":
        with Writer1(path) as w1:
            conns1 = [w1.add_connection(t, ty_, typestore=store) for t, ty_, _ in streams]
            for t_ns, kind in events:
                w1.write(conns1[kind], t_ns,
                         store.serialize_ros1(message(kind, t_ns), streams[kind][1]))
    else:
        with Writer2(path, version=9, storage_plugin=StoragePlugin.MCAP) as w2:
            conns2 = [w2.add_connection(t, ty_, typestore=store) for t, ty_, _ in streams]
            for t_ns, kind in events:
                w2.write(conns2[kind], t_ns,
                         store.serialize_cdr(message(kind, t_ns), streams[kind][1]))
    return len(events)


def time_baseline(path: Path) -> tuple[float, int]:
    """AnyReader read + deserialize of every message; (seconds, messages)."""
    t0 = time.perf_counter()
    n = 0
    with AnyReader([path], default_typestore=get_typestore(Stores.LATEST)) as reader:
        for conn, _t, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            n += 1
    return time.perf_counter() - t0, n


def time_source(path: Path) -> tuple[float, int]:
    """open_log(...).chunks() to exhaustion; (seconds, rows)."""
    t0 = time.perf_counter()
    rows = 0
    src = open_log(path)
    for chunk in src.chunks():
        rows += len(chunk)
    return time.perf_counter() - t0, rows


def peak_source_memory(path: Path) -> float:
    """Peak Python-allocated memory (MB, tracemalloc) while iterating the source's chunks,
    dropping each chunk as it comes (what a streaming consumer does)."""
    import tracemalloc

    src = open_log(path)
    tracemalloc.start()
    for _chunk in src.chunks():
        pass
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 1e6


def main() -> int:
    """Run the benchmark and print figures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--format", choices=("ros1", "mcap"), default="ros1")
    ap.add_argument("--repeat", type=int, default=3, help="best of N timings")
    ap.add_argument("--memory", action="store_true",
                    help="also print the source's peak traced memory (slower)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / ("bench.bag" if args.format == "ros1" else "bench")
        t0 = time.perf_counter()
        n_msgs = write_default_log(path, args.minutes, args.format)
        print(f"wrote {n_msgs} messages ({args.minutes:g} min, {args.format}) "
              f"in {time.perf_counter() - t0:.1f} s")
        base = min(time_baseline(path)[0] for _ in range(args.repeat))
        best = float("inf")
        rows = 0
        for _ in range(args.repeat):
            dt, rows = time_source(path)
            best = min(best, dt)
        print(f"(a) AnyReader read+deserialize: {base:.3f} s  ({base / n_msgs * 1e6:.2f} us/msg)")
        print(f"(b) open_log().chunks():        {best:.3f} s  ({best / n_msgs * 1e6:.2f} us/msg, "
              f"{rows} rows)")
        print(f"ratio (b)/(a): {best / base:.2f}  (target <= 1.5 for the whole replay)")
        if args.memory:
            print(f"source peak traced memory: {peak_source_memory(path):.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
