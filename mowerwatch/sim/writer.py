"""Write simulated runs as real logs: ROS1 ``.bag`` or ROS2 ``.mcap`` through rosbags.

Layout (the ``default`` profile):

=================  ===========================  ==========================================
topic              type                         content
=================  ===========================  ==========================================
``/imu/data``      sensor_msgs/Imu              180 Hz, ``frame_id = imu_link``; specific
                                                force m/s^2, rate rad/s, orientation
``/wheels/state``  sensor_msgs/JointState       18 Hz, ``name = [left_wheel, right_wheel]``,
                                                ``velocity`` rad/s, ``effort`` = current A
``/cmd_vel``       geometry_msgs/Twist          10 Hz, linear.x m/s, angular.z rad/s
truth topic        std_msgs/String              one per event, JSON, at the event start
=================  ===========================  ==========================================

Messages are written while simulating, 10 s at a time, in receive-time order (the log time
is the header stamp plus a small fixed transport delay). The IMU messages — 90 % of the log
— are serialised vectorised (fixed layout); the test suite checks those bytes against
rosbags' own serialiser. The same arguments give a byte-identical file.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mowerwatch.errors import SimulationError
from mowerwatch.signals import Group
from mowerwatch.sim.api import SimResult, simulate_chunks
from mowerwatch.sim.core import LOG_EPOCH_NS, SimChunk
from mowerwatch.sim.layouts import LAYOUT_SPECS, EscWriter, Layout, get_layout, register_types
from mowerwatch.sim.params import MowerParams
from mowerwatch.truth import TRUTH_TOPIC, TruthEvent, save_truth, sidecar_path

IMU_TOPIC = "/imu/data"
WHEELS_TOPIC = "/wheels/state"
CMD_TOPIC = "/cmd_vel"
IMU_FRAME = "imu_link"
TF_STATIC_TOPIC = "/tf_static"
"""Where a log whose IMU is off the rear-axle midpoint states the mounting (tf2_msgs/TFMessage,
``base_link`` -> ``imu_link``, one message at the start). Logs with the IMU on the axle (the
default) have no such topic, so they stay byte-identical to earlier versions."""
WHEEL_NAMES = ("left_wheel", "right_wheel")
FORMATS = ("bag", "mcap")
_INNER = "mowerwatch_sim"


@dataclass
class WriteSummary:
    """What was written: file, format, message counts per topic, truth, fault-free time."""

    path: Path
    fmt: str
    scenario: str
    seed: int
    duration_s: float
    messages: dict[str, int] = field(default_factory=dict)
    truth: list[TruthEvent] = field(default_factory=list)
    fault_free_s: float = 0.0


def format_for(path: Path, fmt: str | None) -> str:
    """The output format: ``fmt`` if given, else from the suffix (.bag / .mcap)."""
    if fmt is None:
        fmt = {".bag": "bag", ".mcap": "mcap"}.get(path.suffix)
        if fmt is None:
            raise SimulationError(
                f"cannot tell the format of {path.name!r}: use a .bag or .mcap suffix or --format"
            )
    if fmt not in FORMATS:
        raise SimulationError(f"unknown format {fmt!r}; known: {', '.join(FORMATS)}")
    if path.suffix in (".bag", ".mcap") and path.suffix != f".{fmt}":
        raise SimulationError(
            f"--format {fmt} does not match the file name {path.name!r}; readers go by the suffix"
        )
    return fmt


# ----------------------------------------------------------------------------- serialisation
def _imu_dtype(ros2: bool) -> np.dtype[Any]:
    """Fixed byte layout of a sensor_msgs/Imu with frame_id ``imu_link``."""
    f8 = "<f8"
    if ros2:  # CDR: 4-byte encapsulation, stamp, string with NUL, pad to 8
        fields: list[tuple[Any, ...]] = [
            ("encap", "<u4"),
            ("sec", "<i4"),
            ("nsec", "<u4"),
            ("slen", "<u4"),
            ("frame", "S9"),
            ("pad", "S3"),
        ]
    else:  # ROS1: seq, stamp, string without NUL, no alignment
        fields = [("seq", "<u4"), ("sec", "<u4"), ("nsec", "<u4"), ("slen", "<u4"), ("frame", "S8")]
    fields += [
        ("orientation", f8, (4,)),
        ("orientation_cov", f8, (9,)),
        ("angular_velocity", f8, (3,)),
        ("angular_velocity_cov", f8, (9,)),
        ("linear_acceleration", f8, (3,)),
        ("linear_acceleration_cov", f8, (9,)),
    ]
    return np.dtype(fields)


def imu_messages(
    t_ns: np.ndarray,
    values: np.ndarray,
    params: MowerParams,
    *,
    ros2: bool,
    seq0: int = 0,
    orientation: str = "log",
) -> list[bytes]:
    """Serialised sensor_msgs/Imu messages for IMU rows (values in GROUP_FIELDS order).
    ``orientation``: ``"log"`` (the rows' quaternion), ``"none"`` (quaternion all zero and
    ``orientation_covariance[0] = -1``, REP-145: no estimate) or ``"identity"`` (a constant
    identity quaternion with covariance 0, a driver's placeholder)."""
    n = len(t_ns)
    rec = np.zeros(n, dtype=_imu_dtype(ros2))
    if ros2:
        rec["encap"] = 0x00000100  # bytes 00 01 00 00: CDR little endian
        rec["slen"] = len(IMU_FRAME) + 1
    else:
        rec["seq"] = np.arange(seq0, seq0 + n, dtype=np.uint64) & 0xFFFFFFFF
        rec["slen"] = len(IMU_FRAME)
    rec["frame"] = IMU_FRAME.encode()
    rec["sec"] = t_ns // 1_000_000_000
    rec["nsec"] = t_ns % 1_000_000_000
    ns = max(params.noise_scale, 1e-3)
    eye = np.eye(3).ravel()
    if orientation == "log":
        rec["orientation"] = values[:, [7, 8, 9, 6]]  # ROS order x, y, z, w
        rec["orientation_cov"] = eye * (params.orientation_noise_rad * ns) ** 2
    elif orientation == "identity":
        rec["orientation"][:, 3] = 1.0
    else:
        rec["orientation_cov"][:, 0] = -1.0
    rec["angular_velocity"] = values[:, 3:6]
    rec["angular_velocity_cov"] = eye * (params.gyro_noise_rad_s * ns) ** 2
    rec["linear_acceleration"] = values[:, 0:3]
    rec["linear_acceleration_cov"] = eye * (params.accel_noise_m_s2 * ns) ** 2
    raw = rec.tobytes()
    size = rec.dtype.itemsize
    return [raw[i * size : (i + 1) * size] for i in range(n)]


class _Serialisers:
    """rosbags message classes and serialisers for the low-rate topics."""

    def __init__(self, ros2: bool) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.ros2 = ros2
        self.store = get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)
        if "tf2_msgs/msg/TFMessage" not in self.store.types:  # ROS1 noetic's store lacks it
            from rosbags.typesys import get_types_from_msg

            self.store.register(
                get_types_from_msg(
                    "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"
                )
            )
        t = self.store.types
        self.Header = t["std_msgs/msg/Header"]
        self.Time = t["builtin_interfaces/msg/Time"]
        self.JointState = t["sensor_msgs/msg/JointState"]
        self.Twist = t["geometry_msgs/msg/Twist"]
        self.Vector3 = t["geometry_msgs/msg/Vector3"]
        self.String = t["std_msgs/msg/String"]
        self._ser: Callable[[Any, str], Any] = (
            self.store.serialize_cdr if ros2 else self.store.serialize_ros1
        )

    def serialise(self, msg: Any, msgtype: str) -> Any:
        """Serialise one message of this store (CDR for ROS2, ROS1 otherwise)."""
        return self._ser(msg, msgtype)

    def header(self, t_ns: int, frame: str, seq: int) -> Any:
        stamp = self.Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)
        if self.ros2:
            return self.Header(stamp=stamp, frame_id=frame)
        return self.Header(seq=seq, stamp=stamp, frame_id=frame)

    def joint_state(self, t_ns: int, row: np.ndarray, seq: int) -> bytes:
        msg = self.JointState(
            header=self.header(t_ns, "base_link", seq),
            name=list(WHEEL_NAMES),
            position=np.zeros(0, dtype=np.float64),
            velocity=np.array(row[0:2], dtype=np.float64),
            effort=np.array(row[2:4], dtype=np.float64),
        )
        return bytes(self._ser(msg, "sensor_msgs/msg/JointState"))

    def tf_static(self, t_ns: int, offset_m: tuple[float, float, float]) -> bytes:
        """One tf2_msgs/TFMessage: base_link -> imu_link translated by ``offset_m``."""
        t = self.store.types
        tf = t["geometry_msgs/msg/TransformStamped"](
            header=self.header(t_ns, "base_link", 0),
            child_frame_id=IMU_FRAME,
            transform=t["geometry_msgs/msg/Transform"](
                translation=self.Vector3(x=offset_m[0], y=offset_m[1], z=offset_m[2]),
                rotation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            ),
        )
        msg = t["tf2_msgs/msg/TFMessage"](transforms=[tf])
        return bytes(self._ser(msg, "tf2_msgs/msg/TFMessage"))

    def twist(self, row: np.ndarray) -> bytes:
        msg = self.Twist(
            linear=self.Vector3(x=float(row[0]), y=0.0, z=0.0),
            angular=self.Vector3(x=0.0, y=0.0, z=float(row[1])),
        )
        return bytes(self._ser(msg, "geometry_msgs/msg/Twist"))

    def string(self, text: str) -> bytes:
        return bytes(self._ser(self.String(data=text), "std_msgs/msg/String"))


# ----------------------------------------------------------------------------- writing
class _BagSink:
    """A rosbags writer (ROS1 bag, or ROS2 mcap written into a temp dir and moved)."""

    def __init__(
        self,
        path: Path,
        fmt: str,
        ser: _Serialisers,
        compression: str | None = None,
        tf_static: bool = False,
        layout: Layout = LAYOUT_SPECS["default"],
        truth_topic: bool = True,
    ) -> None:
        self.path = path
        self.fmt = fmt
        self._tmpdir: Path | None = None
        self._partial: Path | None = None
        self.writer: Any
        if fmt == "bag":
            from rosbags.rosbag1 import Writer as Writer1

            # written beside the target and renamed when complete: a failure keeps the old
            self._partial = path.with_name(f".{path.name}.partial.bag")
            self._partial.unlink(missing_ok=True)  # a stale one of a killed run
            self.writer = Writer1(self._partial)
            if compression is not None:
                self.writer.set_compression(Writer1.CompressionFormat[compression.upper()])
        else:
            from rosbags.rosbag2 import StoragePlugin
            from rosbags.rosbag2 import Writer as Writer2

            self._tmpdir = Path(tempfile.mkdtemp(prefix=".sim-", dir=path.parent))
            # a fixed inner name: the MCAP's embedded metadata names it, and the same
            # arguments must give the same bytes whatever the output is called
            self.writer = Writer2(
                self._tmpdir / _INNER, version=9, storage_plugin=StoragePlugin.MCAP
            )
        self.writer.open()
        st = ser.store
        if layout.name != "default":
            register_types(st)
        self.conn = {
            topic: self.writer.add_connection(topic, msgtype, typestore=st)
            for topic, msgtype in layout.topics().items()
        }
        if truth_topic:
            self.conn[TRUTH_TOPIC] = self.writer.add_connection(
                TRUTH_TOPIC, "std_msgs/msg/String", typestore=st
            )
        if tf_static:
            self.conn[TF_STATIC_TOPIC] = self.writer.add_connection(
                TF_STATIC_TOPIC, "tf2_msgs/msg/TFMessage", typestore=st
            )

    def write(self, topic: str, log_ns: int, data: bytes) -> None:
        self.writer.write(self.conn[topic], log_ns, data)

    def close(self) -> None:
        self.writer.close()
        if self._partial is not None:
            os.replace(self._partial, self.path)
        if self._tmpdir is not None:
            inner = self._tmpdir / _INNER / f"{_INNER}.mcap"
            from mowerwatch.sources.mcap import fill_chunk_crcs

            fill_chunk_crcs(inner)  # readers can then tell an altered chunk
            os.replace(inner, self.path)  # same folder: an atomic rename
            shutil.rmtree(self._tmpdir, ignore_errors=True)

    def abort(self) -> None:
        """Remove what was written; a file that was at ``path`` before stays as it was."""
        with contextlib.suppress(Exception):  # best-effort cleanup of a failed write
            self.writer.close()
        if self._partial is not None:
            self._partial.unlink(missing_ok=True)
        if self._tmpdir is not None:
            shutil.rmtree(self._tmpdir, ignore_errors=True)


def chunk_messages(
    chunk: SimChunk | SimResult,
    params: MowerParams,
    ser: _Serialisers,
    seqs: dict[str, int],
    layout: Layout = LAYOUT_SPECS["default"],
    esc: EscWriter | None = None,
) -> list[tuple[int, int, str, bytes]]:
    """(log_ns, tie-break, topic, bytes) of every message of one chunk (or a whole run)
    in ``layout`` (unsorted). ``esc``: the ESC writer carried across chunks (the
    ``openmower`` layout; made here when None)."""
    out: list[tuple[int, int, str, bytes]] = []
    imu = chunk.groups[Group.IMU]
    imu_bytes = imu_messages(
        imu.t_ns,
        imu.values,
        params,
        ros2=ser.ros2,
        seq0=seqs.get(IMU_TOPIC, 0),
        orientation=layout.imu_orientation,
    )
    seqs[IMU_TOPIC] = seqs.get(IMU_TOPIC, 0) + len(imu)
    out += [
        (int(t), 3, layout.imu_topic, b)
        for t, b in zip(chunk.log_ns[Group.IMU].tolist(), imu_bytes, strict=True)
    ]
    wh = chunk.groups[Group.WHEELS]
    if WHEELS_TOPIC in layout.wheel_topics:
        for t, lt, row in zip(
            wh.t_ns.tolist(), chunk.log_ns[Group.WHEELS].tolist(), wh.values, strict=True
        ):
            seq = seqs.get(WHEELS_TOPIC, 0)
            out.append((lt, 2, WHEELS_TOPIC, ser.joint_state(t, row, seq)))
            seqs[WHEELS_TOPIC] = seq + 1
    else:
        esc = esc or EscWriter(ser.store, ser.serialise)
        out += esc.messages(wh.t_ns, chunk.log_ns[Group.WHEELS], wh.values)
    cmd = chunk.groups[Group.CMD]
    for lt, row in zip(chunk.log_ns[Group.CMD].tolist(), cmd.values, strict=True):
        out.append((lt, 1, layout.cmd_topic, ser.twist(row)))
    for ev in chunk.truth:
        out.append((ev.start_ns, 0, TRUTH_TOPIC, ser.string(ev.to_json())))
    return out


def _write_chunks(
    path: Path,
    fmt: str,
    chunks: Iterable[SimChunk | SimResult],
    params: MowerParams,
    layout: Layout,
    *,
    compression: str | None,
    t0_ns: int,
    truth_topic: bool = True,
) -> tuple[dict[str, int], list[TruthEvent]]:
    """Write the chunks' messages in ``layout``, in receive-time order; returns the message
    counts per topic and the truth events (``truth_topic`` False: no truth topic in the
    log, as a user's own log). The file appears complete or not at all."""
    ser = _Serialisers(ros2=(fmt == "mcap"))
    offset = params.imu_offset_m
    try:
        sink = _BagSink(
            path,
            fmt,
            ser,
            compression,
            tf_static=any(offset),
            layout=layout,
            truth_topic=truth_topic,
        )
    except OSError as err:
        raise SimulationError(f"cannot write {path}: {err.strerror or err}") from None
    counts = dict.fromkeys([*layout.topics(), *([TRUTH_TOPIC] if truth_topic else [])], 0)
    seqs: dict[str, int] = {}
    esc = None if WHEELS_TOPIC in layout.wheel_topics else EscWriter(ser.store, ser.serialise)
    truth: list[TruthEvent] = []
    pending: list[tuple[int, int, str, bytes]] = []
    try:
        if any(offset):
            sink.write(TF_STATIC_TOPIC, t0_ns, ser.tf_static(t0_ns, offset))
            counts[TF_STATIC_TOPIC] = 1
        for chunk in chunks:
            msgs = pending + [
                m
                for m in chunk_messages(chunk, params, ser, seqs, layout, esc)
                if truth_topic or m[2] != TRUTH_TOPIC
            ]
            msgs.sort(key=lambda m: (m[0], m[1]))
            # anything received after the next chunk's first stamp waits for that chunk
            imu_t = chunk.groups[Group.IMU].t_ns
            horizon = int(imu_t[-1]) + 1 if len(imu_t) else 0
            cut = 0
            while cut < len(msgs) and msgs[cut][0] < horizon:
                cut += 1
            for log_ns, _, topic, data in msgs[:cut]:
                sink.write(topic, log_ns, data)
                counts[topic] += 1
            pending = msgs[cut:]
            truth += chunk.truth
        for log_ns, _, topic, data in pending:
            sink.write(topic, log_ns, data)
            counts[topic] += 1
        sink.close()
    except OSError as err:  # a full disk, a read-only folder: the old file is kept
        sink.abort()
        raise SimulationError(f"cannot write {path}: {err.strerror or err}") from None
    except BaseException:
        sink.abort()
        raise
    return counts, truth


def write_log(
    path: Path,
    scenario: str,
    duration_s: float,
    seed: int,
    *,
    fmt: str | None = None,
    terrain: str | None = None,
    t0_ns: int = LOG_EPOCH_NS,
    overwrite: bool = False,
    compression: str | None = None,
    layout: str = "default",
    **overrides: Any,
) -> WriteSummary:
    """Simulate ``scenario`` and write it to ``path`` (+ its sidecar truth file).

    ``compression``: ``"lz4"`` or ``"bz2"`` chunk compression for ROS1 bags (about 3-4x
    smaller); MCAP output is written uncompressed, with every chunk's CRC32 filled in.
    ``layout``: the topics (:mod:`mowerwatch.sim.layouts`: ``default``, ``raw-imu``,
    ``openmower``); the run and the sidecar truth file are the same in every layout.

    Streams: at most ~10 s of messages are in memory at a time. Raises SimulationError for a
    bad scenario/parameter/format/layout or an existing output (unless ``overwrite``).
    """
    path = Path(path)
    fmt = format_for(path, fmt)
    spec = get_layout(layout)
    if compression is not None and (fmt != "bag" or compression not in ("lz4", "bz2")):
        raise SimulationError(
            f"compression {compression!r} is not supported for {fmt}; use lz4 or bz2 with .bag"
        )
    plan, params, chunks = simulate_chunks(
        scenario, duration_s, seed, terrain=terrain, t0_ns=t0_ns, **overrides
    )
    if path.exists() and not overwrite:
        raise SimulationError(f"{path} exists already (use --force to overwrite)")
    if not path.parent.is_dir():
        raise SimulationError(f"output folder {path.parent} does not exist")
    summary = WriteSummary(path, fmt, scenario, seed, duration_s)
    summary.messages, summary.truth = _write_chunks(
        path, fmt, chunks, params, spec, compression=compression, t0_ns=t0_ns
    )
    summary.fault_free_s = plan.fault_free_s()
    meta = {
        "scenario": scenario,
        "seed": seed,
        "duration_s": duration_s,
        "format": fmt,
        "terrain": terrain or "",
        "t0_ns": t0_ns,
        "fault_free_s": round(summary.fault_free_s, 3),
        "mass_kg": params.mass_kg,
        "noise_scale": params.noise_scale,
        "terrain_scale": params.terrain_scale,
        "imu_offset_m": list(params.imu_offset_m),
        "params": params.differences(),
        "event_details": [ev.details() for ev in plan.events],
    }
    save_truth(sidecar_path(path), summary.truth, meta)
    return summary


def write_result(
    path: Path,
    res: SimResult,
    layout: str | Layout = "default",
    *,
    fmt: str | None = None,
    truth_topic: bool = True,
) -> Path:
    """Write a run simulated in memory (:func:`mowerwatch.sim.simulate`) to ``path`` in
    ``layout``, overwriting; no sidecar truth file (the truth topic is in the log, unless
    ``truth_topic`` is False: then the log has no truth at all, as a user's own). Returns
    ``path``. For tests and scripts that need the run's arrays and its log."""
    path = Path(path)
    _write_chunks(
        path,
        format_for(path, fmt),
        [res],
        res.params,
        get_layout(layout),
        compression=None,
        t0_ns=res.t0_ns,
        truth_topic=truth_topic,
    )
    return path
