"""Vectorised decoding of sensor_msgs/Imu straight from serialized bytes.

sensor_msgs/Imu is a header followed by a fixed block of 37 float64 (orientation x,y,z,w;
orientation_covariance[9]; angular_velocity x,y,z; angular_velocity_covariance[9];
linear_acceleration x,y,z; linear_acceleration_covariance[9]). Only the header's frame_id has
a variable length, so all messages of one total length share one layout and a whole chunk of
them decodes with one ``np.frombuffer`` -- about 50x faster than deserializing one by one.

Layouts (little endian):

* ROS1: ``seq u32, sec u32, nsec u32, len u32, frame_id[len]``, then the 37 doubles
  (``seq`` absent when the log's own std_msgs/Header definition has none, as in bags written
  with ROS2 message definitions).
* CDR (ROS2): 4-byte encapsulation header ``00 01 xx xx`` (CDR_LE), then ``sec i32, nanosec
  u32, len u32, frame_id[len] (NUL included)``, padding to 8-byte alignment (counted from the
  end of the encapsulation header), then the 37 doubles.

Messages that do not fit (big-endian CDR, odd lengths, inconsistent string length) are marked
not-ok and the caller deserializes them with rosbags. ``tests/sources`` checks that both paths
give identical values.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from mowerwatch.signals import BoolArray, F64Array, I64Array

IMU_BLOCK = 37
"""Number of float64 values after the Imu header."""
_IMU_BLOCK_BYTES = IMU_BLOCK * 8


def _block_index() -> dict[str, int]:
    idx: dict[str, int] = {}
    for i, axis in enumerate("xyzw"):
        idx[f"orientation.{axis}"] = i
    pos = 4
    for name in ("orientation_covariance",):
        for k in range(9):
            idx[f"{name}[{k}]"] = pos + k
    pos = 13
    for vec, cov in (
        ("angular_velocity", "angular_velocity_covariance"),
        ("linear_acceleration", "linear_acceleration_covariance"),
    ):
        for k, axis in enumerate("xyz"):
            idx[f"{vec}.{axis}"] = pos + k
        pos += 3
        for k in range(9):
            idx[f"{cov}[{k}]"] = pos + k
        pos += 9
    return idx


IMU_PATH_INDEX: dict[str, int] = _block_index()
"""Field path -> column of the 37-double block (e.g. ``linear_acceleration.z`` -> 27)."""


def imu_fast_path_supported(paths: Sequence[str]) -> bool:
    """True when every path lies in the fixed block (no header fields)."""
    return all(p.replace(" ", "") in IMU_PATH_INDEX for p in paths)


IMU_FIELD_NAMES = (
    "header",
    "orientation",
    "orientation_covariance",
    "angular_velocity",
    "angular_velocity_covariance",
    "linear_acceleration",
    "linear_acceleration_covariance",
)


def imu_layout(fielddefs: dict[str, Any]) -> bool | None:
    """Check a typestore's Imu/Header definitions against the standard layout.

    Returns whether the header has ``seq`` (True/False), or None when the layout is not the
    standard one (then the fast path must not be used).
    """
    try:
        imu = [name for name, _ in fielddefs["sensor_msgs/msg/Imu"][1]]
        header = [name for name, _ in fielddefs["std_msgs/msg/Header"][1]]
    except (KeyError, TypeError, ValueError):
        return None
    if tuple(imu) != IMU_FIELD_NAMES:
        return None
    if header == ["seq", "stamp", "frame_id"]:
        return True
    if header == ["stamp", "frame_id"]:
        return False
    return None


def decode_imu(
    raws: Sequence[bytes], cdr: bool, header_seq: bool = True
) -> tuple[BoolArray, I64Array, F64Array]:
    """Decode Imu messages from bytes (``header_seq``: ROS1 header starts with ``seq``).

    Returns ``ok`` (n,) bool -- False where the layout did not fit (decode those another way),
    ``stamp_ns`` (n,) int64 header stamps, ``block`` (n, 37) float64 (rows with ok False are 0).
    """
    n = len(raws)
    ok = np.zeros(n, dtype=np.bool_)
    stamp_ns = np.zeros(n, dtype=np.int64)
    block = np.zeros((n, IMU_BLOCK), dtype=np.float64)
    if n == 0:
        return ok, stamp_ns, block
    lengths = np.fromiter((len(r) for r in raws), dtype=np.int64, count=n)
    first = int(lengths[0])
    if bool((lengths == first).all()):
        groups: list[tuple[int, np.ndarray | None]] = [(first, None)]
    else:
        groups = [(int(length), np.flatnonzero(lengths == length)) for length in np.unique(lengths)]
    for length, rows in groups:
        head = length - _IMU_BLOCK_BYTES - (4 if cdr else 0)
        skip = 4 if (header_seq and not cdr) else 0
        if head < 12 + skip:
            continue
        buf = b"".join(raws) if rows is None else b"".join([raws[i] for i in rows])
        if cdr:
            dt = np.dtype(
                {
                    "names": ["encap", "sec", "nsec", "slen", "d"],
                    "formats": [">u2", "<i4", "<u4", "<u4", ("<f8", (IMU_BLOCK,))],
                    "offsets": [0, 4, 8, 12, 4 + head],
                    "itemsize": length,
                }
            )
        else:
            dt = np.dtype(
                {
                    "names": ["sec", "nsec", "slen", "d"],
                    "formats": ["<u4", "<u4", "<u4", ("<f8", (IMU_BLOCK,))],
                    "offsets": [skip, skip + 4, skip + 8, head],
                    "itemsize": length,
                }
            )
        rec = np.frombuffer(buf, dtype=dt)
        slen = rec["slen"].astype(np.int64)
        if cdr:
            fits = (rec["encap"] == 1) & ((12 + slen + 7) // 8 * 8 == head)
        else:
            fits = slen == head - 12 - skip
        stamps = rec["sec"].astype(np.int64) * 1_000_000_000 + rec["nsec"].astype(np.int64)
        if rows is None:
            ok[:] = fits
            stamp_ns[:] = stamps
            block[:] = rec["d"]
        else:
            ok[rows] = fits
            stamp_ns[rows] = stamps
            block[rows] = rec["d"]
    block[~ok] = 0.0
    return ok, stamp_ns, block
