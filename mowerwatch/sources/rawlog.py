"""Opening a log file and streaming its serialized messages (no decoding here).

:func:`open_raw` returns a :class:`~mowerwatch.sources.rawbase.RawLog`: the log's connections
(topic, type, count), a typestore built from the log's own message definitions, and a message
iterator filtered by connection *before* any bytes are decoded. One module per format:

* ROS2 bag folders (sqlite3 or mcap storage) and single .mcap / .db3 files: rosbags'
  ``AnyReader`` (:class:`~mowerwatch.sources.rosbag2.AnyRaw`).
* Indexed ROS1 bags: :class:`~mowerwatch.sources.ros1.Ros1Stream`, chunk by chunk, in flat
  memory. Bags whose chunks overlap in time go to ``AnyReader`` (time-merged).
* Damaged ROS1 bags and MCAP files (cut short, index lost): the sequential scanners
  :class:`~mowerwatch.sources.ros1.Ros1Scan` / :class:`~mowerwatch.sources.mcap.McapScan`,
  which walk the records from the start and stop at the first one that does not parse,
  reporting where (``salvage=True``; without it the scan only serves to say where the file
  broke).
"""

from __future__ import annotations

from pathlib import Path

from mowerwatch.errors import LogReadError
from mowerwatch.sources.mcap import MCAP_MAGIC, McapScan, mcap_profile
from mowerwatch.sources.rawbase import (
    READ_ERRORS,
    BreakInfo,
    ConnInfo,
    RawLog,
)
from mowerwatch.sources.ros1 import ROS1_MAGIC, Ros1Scan, Ros1Stream
from mowerwatch.sources.rosbag2 import AnyRaw

__all__ = [
    "MCAP_MAGIC",
    "READ_ERRORS",
    "ROS1_MAGIC",
    "SQLITE_MAGIC",
    "AnyRaw",
    "BreakInfo",
    "ConnInfo",
    "McapScan",
    "RawLog",
    "Ros1Scan",
    "Ros1Stream",
    "open_raw",
]

SQLITE_MAGIC = b"SQLite format 3\x00"


def _sniff(path: Path) -> bytes:
    try:
        with path.open("rb") as fh:
            return fh.read(16)
    except OSError as err:
        raise LogReadError(f"cannot open {path}: {err.strerror}") from err


def _storage_file(path: Path) -> Path:
    """The path to hand rosbags: a bag folder (with metadata.yaml), or a single file. A folder
    without metadata.yaml but exactly one .mcap/.db3 file is read as that file."""
    if path.is_dir() and not (path / "metadata.yaml").exists():
        files = sorted([*path.glob("*.mcap"), *path.glob("*.db3")])
        if len(files) != 1:
            raise LogReadError(
                f"{path} is a folder without metadata.yaml and {len(files)} .mcap/.db3 files; "
                "not a ROS2 bag"
            )
        return files[0]
    return path


def _kind(path: Path, magic: bytes) -> str:
    if path.is_dir():
        meta = (path / "metadata.yaml").read_text(errors="replace")
        return "ros2-mcap" if "storage_identifier: mcap" in meta else "ros2-sqlite3"
    if magic.startswith(ROS1_MAGIC[:9]):
        return "ros1"
    if magic.startswith(MCAP_MAGIC):
        return "ros2-mcap"
    if magic.startswith(SQLITE_MAGIC):
        return "ros2-sqlite3"
    raise LogReadError(
        f"{path} is not a ROS1 bag, MCAP file or ROS2 bag (unrecognised file header)"
    )


def open_raw(path: Path, *, salvage: bool = False) -> RawLog:
    """Open a log; LogReadError (one line) for missing, foreign, truncated or corrupt files.

    With ``salvage=True`` a ROS1 bag or MCAP file whose index is damaged is opened with a
    sequential scanner instead of failing.
    """
    if not path.exists():
        raise LogReadError(f"log file {path} does not exist")
    path = _storage_file(path)
    magic = b"" if path.is_dir() else _sniff(path)
    if not path.is_dir() and not magic:
        raise LogReadError(f"{path} is empty, not a log")
    kind = _kind(path, magic)
    if kind == "ros1" and path.suffix != ".bag":
        # rosbags picks the ROS1 reader by the .bag suffix only; ROS1 data under another name
        # is read with the scanner (no index needed).
        return Ros1Scan(path, salvage=salvage)
    if kind == "ros2-mcap" and not path.is_dir() and path.suffix != ".mcap":
        return McapScan(path, salvage=salvage)  # rosbags picks MCAP by suffix too
    if kind == "ros2-mcap" and not path.is_dir() and mcap_profile(path) == "ros1":
        return McapScan(path, salvage=salvage)  # ROS1 messages in MCAP: rosbags reads ROS2 only
    try:
        if kind == "ros1":
            stream = Ros1Stream(path)
            if stream.ordered:
                return stream
        return AnyRaw(path, kind)
    except LogReadError as err:
        if kind == "ros1" and (salvage or _is_damage(err)):
            scan = Ros1Scan(path, salvage=True)
            if salvage:
                return scan
            raise LogReadError(_damaged_message(path, err, scan)) from err
        if kind == "ros2-mcap" and not path.is_dir() and (salvage or _is_damage(err)):
            mscan = McapScan(path, salvage=True)
            if salvage:
                return mscan
            raise LogReadError(_damaged_message(path, err, mscan)) from err
        raise


def _is_damage(err: LogReadError) -> bool:
    """The file header was recognised (sniffed) yet rosbags failed: damage, not a foreign file."""
    return "not a log" not in str(err)


def _damaged_message(path: Path, err: Exception, scan: RawLog) -> str:
    """Explain where a damaged file breaks (using a dry salvage scan)."""
    count = 0
    try:
        for _ in scan.messages({c.id for c in scan.connections}):
            count += 1
    finally:
        scan.close()
    where = scan.damage.describe() if scan.damage else f"{count} readable messages"
    why = str(err).removeprefix(f"cannot read {path}: ")
    return (
        f"{path} is truncated or corrupt ({why}); readable part: {where}; "
        "use --salvage to replay what is readable"
    )
