#!/usr/bin/env python3
"""Benchmark: whole replay vs rosbags' own read + deserialize, and memory vs log length.

Writes a default-profile ROS1 log of 10 minutes and of 1 hour (180 Hz Imu, 18 Hz
JointState, 10 Hz Twist; the hour is ~750k messages), then, each in a fresh child process
so peak memory is its own, measures:

* ``decode``: rosbags AnyReader reading and deserializing every message (the baseline);
* ``replay``: ``mowerwatch replay LOG --save out.rrd`` (read, decode, every detector, .rrd).

Prints wall seconds and peak RSS for each, and the two target ratios:
replay / decode time on the hour (target <= 1.5) and replay peak RSS 1 h / 10 min
(target <= 1.2). Logs are cached in ``--workdir`` (default /tmp/mowerwatch-bench).

    python benchmarks/bench_replay.py [--minutes-long 60] [--workdir DIR]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

T0_NS = 1_700_000_000_000_000_000


def write_default_log(path: Path, duration_s: float, seed: int = 1) -> int:
    """Write a synthetic default-profile ROS1 bag; return the number of messages."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    imu_t, js_t, tw_t = (ts.types[n] for n in (
        "sensor_msgs/msg/Imu", "sensor_msgs/msg/JointState", "geometry_msgs/msg/Twist"))
    header_t, time_t = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    vec3, quat = ts.types["geometry_msgs/msg/Vector3"], ts.types["geometry_msgs/msg/Quaternion"]
    rng = np.random.default_rng(seed)
    cov = np.zeros(9)
    n_msgs = 0
    path.unlink(missing_ok=True)
    with Writer(path) as w:
        c_imu = w.add_connection("/imu/data", imu_t.__msgtype__, typestore=ts)
        c_js = w.add_connection("/wheels/state", js_t.__msgtype__, typestore=ts)
        c_tw = w.add_connection("/cmd_vel", tw_t.__msgtype__, typestore=ts)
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
                    hdr = header_t(seq=0, stamp=stamp, frame_id="imu_link")
                    nz = noise[k]
                    if kind == "imu":
                        msg = imu_t(
                            header=hdr,
                            orientation=quat(x=0.0, y=0.002 * nz[0], z=0.0, w=1.0),
                            orientation_covariance=cov,
                            angular_velocity=vec3(x=0.01 * nz[1], y=0.01 * nz[2], z=0.01 * nz[3]),
                            angular_velocity_covariance=cov,
                            linear_acceleration=vec3(
                                x=0.05 * nz[4], y=0.05 * nz[5], z=9.82 + 0.05 * nz[0]),
                            linear_acceleration_covariance=cov,
                        )
                        msgs.append((t_ns, c_imu, ts.serialize_ros1(msg, imu_t.__msgtype__)))
                    elif kind == "js":
                        w_rad_s = 0.3 / 0.1225 if driving else 0.0
                        i_a = 0.283 if driving else 0.02
                        msg = js_t(
                            header=hdr, name=["left_wheel", "right_wheel"],
                            position=np.zeros(2),
                            velocity=np.array([w_rad_s + 0.02 * nz[0], w_rad_s + 0.02 * nz[1]]),
                            effort=np.array([i_a + 0.02 * nz[2], i_a + 0.02 * nz[3]]),
                        )
                        msgs.append((t_ns, c_js, ts.serialize_ros1(msg, js_t.__msgtype__)))
                    else:
                        v = 0.3 if driving else 0.0
                        msg = tw_t(
                            linear=vec3(x=v, y=0.0, z=0.0), angular=vec3(x=0.0, y=0.0, z=0.0)
                        )
                        msgs.append((t_ns, c_tw, ts.serialize_ros1(msg, tw_t.__msgtype__)))
            msgs.sort(key=lambda m: m[0])
            for t_ns, conn, raw in msgs:
                w.write(conn, t_ns, raw)  # type: ignore[arg-type]
            n_msgs += len(msgs)
    return n_msgs


def _child_decode(log: Path) -> None:
    from rosbags.highlevel import AnyReader

    n = 0
    with AnyReader([log]) as reader:
        for conn, _t, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            n += 1
    print(json.dumps({"messages": n}))


def _child_replay(log: Path, out: Path) -> None:
    from mowerwatch.cli import main

    sys.argv = ["mowerwatch", "replay", str(log), "--save", str(out)]
    try:
        main()
    except SystemExit as exc:
        if exc.code:
            raise


def measure(mode: str, log: Path, workdir: Path) -> dict[str, float]:
    """Run one job in a child process; return wall seconds and peak RSS (MiB)."""
    code = (  # noqa: UP031
        "import resource, sys, time, json; sys.path.insert(0, %r);"
        "import bench_replay as b; from pathlib import Path; t=time.perf_counter();"
        "b._child_%s(%s); dt=time.perf_counter()-t;"
        "print('BENCH', json.dumps({'seconds': dt, "
        "'rss_mib': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss/1024}))"
    ) % (
        str(Path(__file__).parent),
        mode,
        f"Path({str(log)!r})" if mode == "decode"
        else f"Path({str(log)!r}), Path({str(workdir / (log.stem + '.rrd'))!r})",
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{mode} on {log} failed:\n{proc.stderr[-2000:]}")
    line = next(x for x in proc.stdout.splitlines() if x.startswith("BENCH "))
    result: dict[str, float] = json.loads(line[6:])
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes-short", type=float, default=10.0)
    ap.add_argument("--minutes-long", type=float, default=60.0)
    ap.add_argument("--workdir", type=Path, default=Path("/tmp/mowerwatch-bench"))
    args = ap.parse_args()
    args.workdir.mkdir(parents=True, exist_ok=True)
    logs = {}
    for label, minutes in (("short", args.minutes_short), ("long", args.minutes_long)):
        log = args.workdir / f"default_{minutes:g}min.bag"
        if not log.exists():
            t = time.perf_counter()
            n = write_default_log(log, minutes * 60.0)
            print(f"wrote {log} ({n} messages, {log.stat().st_size / 2**20:.0f} MiB) "
                  f"in {time.perf_counter() - t:.1f} s", flush=True)
        logs[label] = log
    rows = {}
    for label, log in logs.items():
        for mode in ("decode", "replay"):
            rows[(label, mode)] = r = measure(mode, log, args.workdir)
            print(f"{label:5s} {mode:6s} {r['seconds']:7.2f} s  peak RSS {r['rss_mib']:7.1f} MiB",
                  flush=True)
    time_ratio = rows[("long", "replay")]["seconds"] / rows[("long", "decode")]["seconds"]
    mem_ratio = rows[("long", "replay")]["rss_mib"] / rows[("short", "replay")]["rss_mib"]
    print(f"replay / rosbags decode time ({args.minutes_long:g} min log): {time_ratio:.2f}x "
          f"(target <= 1.5)")
    print(f"replay peak RSS {args.minutes_long:g} min / {args.minutes_short:g} min: "
          f"{mem_ratio:.2f}x (target <= 1.2)")
    rrd = args.workdir / (logs["long"].stem + ".rrd")
    print(f"recording size ({args.minutes_long:g} min): {rrd.stat().st_size / 2**20:.1f} MiB")


if __name__ == "__main__":
    main()
