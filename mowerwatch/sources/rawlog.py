"""Opening a log file and streaming its serialized messages (no decoding here).

:func:`open_raw` returns a :class:`RawLog`: the log's connections (topic, type, count), a
typestore built from the log's own message definitions, and a message iterator filtered by
connection *before* any bytes are decoded.

* ROS2 bag folders (sqlite3 or mcap storage) and single .mcap / .db3 files: rosbags'
  ``AnyReader`` (:class:`AnyRaw`).
* Indexed ROS1 bags: :class:`Ros1Stream`, chunk by chunk. rosbags' ROS1 reader keeps an index
  entry per message in memory (~100 MB per hour at 200 Hz), which breaks the flat-memory
  requirement; this reader keeps one record per chunk. Bags whose chunks overlap in time go
  to ``AnyReader`` (time-merged).
* Damaged ROS1 bags and MCAP files (cut short, index lost): the sequential scanners
  :class:`Ros1Scan` / :class:`McapScan`, which walk the records from the start and stop at the
  first one that does not parse, reporting where (``salvage=True``; without it the scan only
  serves to say where the file broke).
"""

from __future__ import annotations

import bz2
import io
import itertools
import struct
from collections.abc import Iterator
from contextlib import suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Protocol

from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag1 import ReaderError as Reader1Error
from rosbags.rosbag2 import ReaderError as Reader2Error
from rosbags.serde import SerdeError
from rosbags.typesys import (
    Stores,
    TypesysError,
    get_types_from_idl,
    get_types_from_msg,
    get_typestore,
)
from rosbags.typesys.store import Typestore

from mowerwatch.errors import LogReadError

ROS1_MAGIC = b"#ROSBAG V2.0\n"
MCAP_MAGIC = b"\x89MCAP0\r\n"
SQLITE_MAGIC = b"SQLite format 3\x00"

READ_ERRORS: tuple[type[BaseException], ...] = (
    AnyReaderError,
    Reader1Error,
    Reader2Error,
    SerdeError,
    TypesysError,
    OSError,
    struct.error,
    ValueError,
    KeyError,
    EOFError,
    AssertionError,
)
"""What rosbags (and the file system) may raise while reading a damaged log."""


@dataclass(frozen=True)
class ConnInfo:
    """One connection (a topic may have several, e.g. several ROS1 publishers)."""

    id: int
    topic: str
    msgtype: str
    count: int


@dataclass
class BreakInfo:
    """Where reading stopped on damage: byte offset, messages before it, last good message."""

    reason: str
    offset: int | None = None
    messages_before: int = 0
    last_topic: str = ""
    last_log_ns: int | None = None

    def describe(self) -> str:
        """One line: reason and position."""
        parts = [self.reason.rstrip(".")]
        if self.offset is not None:
            parts.append(f"at byte {self.offset}")
        parts.append(f"after {self.messages_before} readable messages")
        if self.last_topic:
            parts.append(f"(last: {self.last_topic} at log time {self.last_log_ns} ns)")
        return " ".join(parts)


class RawLog(Protocol):
    """A log opened for streaming serialized messages."""

    path: Path
    kind: str
    """``ros1``, ``ros2-sqlite3``, ``ros2-mcap``, ``ros1-mcap`` (an MCAP file of ROS1 messages)."""
    cdr: bool
    """True for ROS2 (CDR) serialization, False for ROS1."""
    connections: list[ConnInfo]
    definitions: dict[int, tuple[str, str, str]]
    """Connection id -> (format ``msg``/``idl``/``""``, definition text as stored in the log,
    msgtype): the log's own message definitions, for writing its messages elsewhere as they
    are (``mowerwatch clip``)."""
    typestore: Typestore
    start_ns: int
    end_ns: int
    damage: BreakInfo | None
    """Set once a salvage read has hit damage."""

    def messages(self, conn_ids: set[int]) -> Iterator[tuple[Any, int, bytes]]:
        """(connection object, log time ns, serialized bytes) in log order, only ``conn_ids``.

        The connection object has ``.id``; it is the same object for every message of a
        connection (:meth:`conn_object`), so a hot loop can key on ``id(obj)``.
        """
        ...

    def conn_object(self, conn_id: int) -> Any:
        """The object :meth:`messages` yields for connection ``conn_id``."""
        ...

    def close(self) -> None:
        """Release the file."""
        ...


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
    if kind == "ros2-mcap" and not path.is_dir() and _mcap_profile(path) == "ros1":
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


def _mcap_profile(path: Path) -> str:
    """The profile named in an MCAP file's header record (``ros1``, ``ros2``, ...), or ``""``."""
    try:
        with path.open("rb") as fh:
            head = fh.read(8 + 9 + 4 + 64)
    except OSError:
        return ""
    if len(head) < 21 or head[8] != 0x01:
        return ""
    (n,) = struct.unpack_from("<I", head, 17)
    return head[21 : 21 + n].decode(errors="replace") if 21 + n <= len(head) else ""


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


def _wrap(path: Path, err: BaseException) -> LogReadError:
    text = " ".join(str(a) for a in getattr(err, "args", ()) if a) or type(err).__name__
    text = text.splitlines()[0] if text else type(err).__name__
    return LogReadError(f"cannot read {path}: {text}")


class AnyRaw:
    """An intact log read through rosbags' AnyReader."""

    def __init__(self, path: Path, kind: str) -> None:
        self.path = path
        self.kind = kind
        self.damage: BreakInfo | None = None
        try:
            self._reader = AnyReader([path], default_typestore=get_typestore(Stores.LATEST))
            self._reader.open()
        except FileNotFoundError as err:
            raise LogReadError(f"{path} is not a log: {err}") from err
        except READ_ERRORS as err:
            msg = str(_wrap(path, err))
            if "Cannot open database" in msg:
                msg = f"{path} is corrupt or not a log ({msg.split(': ', 1)[-1]})"
            raise LogReadError(msg) from err
        self.cdr = bool(self._reader.is2)
        self.typestore = self._reader.typestore
        self._by_id: dict[int, Any] = {c.id: c for c in self._reader.connections}
        self.connections = [
            ConnInfo(c.id, c.topic, c.msgtype, int(c.msgcount)) for c in self._reader.connections
        ]
        fmts = {"MSG": "msg", "IDL": "idl"}
        self.definitions = {
            c.id: (fmts.get(c.msgdef.format.name, ""), c.msgdef.data, c.msgtype)
            for c in self._reader.connections
        }
        count = sum(c.count for c in self.connections)
        self.start_ns = int(self._reader.start_time) if count else 0
        self.end_ns = int(self._reader.end_time) - 1 if count else 0

    def messages(self, conn_ids: set[int]) -> Iterator[tuple[Any, int, bytes]]:
        """(rosbags Connection, log time ns, bytes), AnyReader's merged log order."""
        if not conn_ids:
            return iter(())
        conns = [self._by_id[i] for i in sorted(conn_ids)]
        return self._reader.messages(connections=conns)

    def conn_object(self, conn_id: int) -> Any:
        """The rosbags Connection of ``conn_id``."""
        return self._by_id[conn_id]

    def close(self) -> None:
        """Close the reader."""
        with suppress(*READ_ERRORS):  # closing a broken reader
            self._reader.close()


def typestore_from_defs(defs: list[tuple[str, str, str]]) -> Typestore:
    """A typestore from ``(format, definition text, msgtype)`` triples (format ``msg`` or
    ``idl``), like AnyReader builds one; falls back to the rosbags default store."""
    types: dict[str, Any] = {}
    for fmt, text, msgtype in defs:
        if not text:
            continue
        try:
            if fmt == "msg":
                types.update(get_types_from_msg(text, msgtype))
            else:
                sep = "=" * 80 + "\n"
                if text.startswith(f"{sep}IDL: "):
                    for part in text.split(sep)[1:]:
                        types.update(get_types_from_idl(part.split("\n", 1)[1]))
                else:
                    types.update(get_types_from_idl(text))
        except TypesysError:
            continue
    store = get_typestore(Stores.EMPTY if types else Stores.LATEST)
    if types:
        store.register(types)
    return store


# ---------------------------------------------------------------------------------------------
# ROS1 sequential scanner


def _ros1_fields(header: bytes) -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    pos = 0
    while pos + 4 <= len(header):
        (flen,) = struct.unpack_from("<I", header, pos)
        pos += 4
        item = header[pos : pos + flen]
        if len(item) < flen:
            raise ValueError("header field cut short")
        pos += flen
        key, _, value = item.partition(b"=")
        out[key.decode(errors="replace")] = value
    return out


class _Cut(Exception):
    """The stream ended inside a record."""


def _read_record(buf: BinaryIO) -> tuple[dict[str, bytes], bytes] | None:
    head = buf.read(4)
    if not head:
        return None
    if len(head) < 4:
        raise _Cut("record header length cut short")
    (hlen,) = struct.unpack("<I", head)
    header = buf.read(hlen)
    if len(header) < hlen:
        raise _Cut("record header cut short")
    dlen_b = buf.read(4)
    if len(dlen_b) < 4:
        raise _Cut("record data length cut short")
    (dlen,) = struct.unpack("<I", dlen_b)
    data = buf.read(dlen)
    fields = _ros1_fields(header)
    if len(data) < dlen:
        if fields.get("op") == b"\x05" and fields.get("compression", b"none") == b"none":
            return fields, data  # a cut, uncompressed chunk: its complete records are usable
        raise _Cut(f"record data cut short ({len(data)} of {dlen} bytes)")
    return fields, data


@dataclass
class _ScanState:
    conns: dict[int, ConnInfo] = field(default_factory=dict)
    defs: dict[int, tuple[str, str, str]] = field(default_factory=dict)
    cdr: bool | None = None
    """MCAP only: False when the channels hold ROS1 messages (encoding ``ros1``)."""


class _SequentialScan:
    """What the sequential scanners share: at open, one pass over the whole file counts the
    messages per connection and finds the time span (raising :class:`LogReadError` at damage
    unless ``salvage``); :meth:`messages` walks the file again. Subclasses implement
    :meth:`_walk` (which records damage in :attr:`damage` and stops there)."""

    kind = ""
    cdr = False

    def __init__(self, path: Path, *, salvage: bool) -> None:
        self.path = path
        self.salvage = salvage
        self.damage: BreakInfo | None = None
        counts: dict[int, int] = {}
        state = _ScanState()
        t_lo, t_hi = 2**63 - 1, 0
        for cid, log_ns, _raw in self._walk(state, None):
            counts[cid] = counts.get(cid, 0) + 1
            t_lo, t_hi = min(t_lo, log_ns), max(t_hi, log_ns)
        if self.damage and not salvage:
            raise LogReadError(f"{path} is truncated or corrupt: {self.damage.describe()}")
        self.damage = None
        self.connections = [
            ConnInfo(c.id, c.topic, c.msgtype, counts.get(c.id, 0)) for c in state.conns.values()
        ]
        self.typestore = typestore_from_defs(list(state.defs.values()))
        self.definitions = dict(state.defs)
        if state.cdr is not None:  # an MCAP file says per channel how it is serialized
            self.cdr = state.cdr
            self.kind = "ros2-mcap" if state.cdr else "ros1-mcap"
        self.start_ns = t_lo if counts else 0
        self.end_ns = t_hi if counts else 0

    def _walk(self, state: _ScanState, want: set[int] | None) -> Iterator[tuple[int, int, bytes]]:
        """(connection id, log time ns, serialized bytes) in file order, only ``want`` (all
        if None), filling ``state`` with the connections met."""
        raise NotImplementedError

    def messages(self, conn_ids: set[int]) -> Iterator[tuple[Any, int, bytes]]:
        """Messages in file order; stops at damage and records it in :attr:`damage`."""
        self.damage = None
        objs = {c.id: c for c in self.connections}
        for cid, log_ns, data in self._walk(_ScanState(), conn_ids):
            yield objs[cid], log_ns, data

    def conn_object(self, conn_id: int) -> Any:
        """The ConnInfo of ``conn_id``."""
        return next(c for c in self.connections if c.id == conn_id)

    def close(self) -> None:
        """Nothing to release (the file is opened per pass)."""


class Ros1Scan(_SequentialScan):
    """Sequential reader of a ROS1 bag that needs no index (for damaged or unindexed bags)."""

    kind = "ros1"
    cdr = False

    def _walk(self, state: _ScanState, want: set[int] | None) -> Iterator[tuple[int, int, bytes]]:
        count = 0
        last_topic = ""
        last_ns: int | None = None
        offset = 0
        try:
            with self.path.open("rb") as fh:
                if fh.read(len(ROS1_MAGIC)) != ROS1_MAGIC:
                    raise _Cut("file magic is invalid")
                while True:
                    offset = fh.tell()
                    rec = _read_record(fh)
                    if rec is None:
                        break
                    fields, data = rec
                    op = fields.get("op", b"")
                    if op == b"\x07":
                        self._add_conn(state, fields, data)
                    elif op == b"\x05":
                        comp = fields.get("compression", b"none")
                        if comp == b"bz2":
                            data = bz2.decompress(data)
                        elif comp == b"lz4":
                            import lz4.frame  # optional, comes with rosbags

                            data = lz4.frame.decompress(data)
                        inner = io.BytesIO(data)
                        while True:
                            try:
                                sub = _read_record(inner)
                            except _Cut:
                                raise _Cut("chunk cut short") from None
                            if sub is None:
                                break
                            sfields, sdata = sub
                            sop = sfields.get("op", b"")
                            if sop == b"\x07":
                                self._add_conn(state, sfields, sdata)
                            elif sop == b"\x02":
                                (cid,) = struct.unpack("<I", sfields["conn"])
                                sec, nsec = struct.unpack("<II", sfields["time"])
                                log_ns = sec * 1_000_000_000 + nsec
                                count += 1
                                last_ns = log_ns
                                info = state.conns.get(cid)
                                last_topic = info.topic if info else ""
                                if want is None or cid in want:
                                    yield cid, log_ns, sdata
                        if len(data) < int.from_bytes(fields.get("size", b"\0" * 4), "little"):
                            raise _Cut("chunk cut short")
                    elif op == b"\x02":
                        (cid,) = struct.unpack("<I", fields["conn"])
                        sec, nsec = struct.unpack("<II", fields["time"])
                        count += 1
                        last_ns = sec * 1_000_000_000 + nsec
                        if want is None or cid in want:
                            yield cid, last_ns, data
        except (_Cut, ValueError, KeyError, struct.error, OSError, EOFError) as err:
            self.damage = BreakInfo(f"{err}", offset, count, last_topic, last_ns)

    @staticmethod
    def _add_conn(state: _ScanState, fields: dict[str, bytes], data: bytes) -> None:
        (cid,) = struct.unpack("<I", fields["conn"])
        if cid in state.conns:
            return
        cf = _ros1_fields(data)
        topic = fields.get("topic", cf.get("topic", b"")).decode()
        rostype = cf.get("type", b"").decode()
        msgtype = rostype.replace("/", "/msg/", 1) if rostype.count("/") == 1 else rostype
        state.conns[cid] = ConnInfo(cid, topic, msgtype, 0)
        state.defs[cid] = ("msg", cf.get("message_definition", b"").decode(), msgtype)


# ---------------------------------------------------------------------------------------------
# ROS1 streaming reader (indexed bags)


@dataclass(frozen=True)
class _ChunkInfo:
    pos: int
    start_ns: int
    end_ns: int
    counts: dict[int, int]


def _decompress_ros1(comp: bytes, data: bytes) -> bytes:
    if comp == b"none":
        return data
    if comp == b"bz2":
        return bz2.decompress(data)
    if comp == b"lz4":
        import lz4.frame  # comes with rosbags

        out: bytes = lz4.frame.decompress(data)
        return out
    raise ValueError(f"chunk compression {comp.decode(errors='replace')!r} is not supported")


class Ros1Stream:
    """An indexed ROS1 bag read chunk by chunk, in file order.

    rosbags' ROS1 reader loads an index entry for every message when it opens a bag (about
    100 MB per hour of a 200 Hz log), so memory grows with the log. This reader keeps only the
    connection records and one chunk-info record per chunk (the index's summary) and decodes
    one chunk at a time, so memory stays flat. Messages inside a chunk are yielded sorted by
    log time; chunks in file order. Bags whose chunks overlap in time (merged or re-written
    out of order) are left to rosbags (``ordered`` is False), which merges by time.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.kind = "ros1"
        self.cdr = False
        self.damage: BreakInfo | None = None
        conns: dict[int, ConnInfo] = {}
        defs: list[tuple[str, str, str]] = []
        infos: list[_ChunkInfo] = []
        try:
            with path.open("rb") as fh:
                if fh.read(len(ROS1_MAGIC)) != ROS1_MAGIC:
                    raise ValueError("file magic is invalid")
                rec = _read_record(fh)
                if rec is None or rec[0].get("op") != b"\x03":
                    raise ValueError("bag header record missing")
                head = rec[0]
                (index_pos,) = struct.unpack("<Q", head["index_pos"])
                (conn_count,) = struct.unpack("<I", head["conn_count"])
                (chunk_count,) = struct.unpack("<I", head["chunk_count"])
                if index_pos == 0:
                    raise ValueError("bag is not indexed")
                fh.seek(index_pos)
                state = _ScanState()
                for _ in range(conn_count):
                    rec = _read_record(fh)
                    if rec is None or rec[0].get("op") != b"\x07":
                        raise ValueError("bag index looks damaged (connection records)")
                    Ros1Scan._add_conn(state, rec[0], rec[1])
                for _ in range(chunk_count):
                    rec = _read_record(fh)
                    if rec is None or rec[0].get("op") != b"\x06":
                        raise ValueError("bag index looks damaged (chunk info records)")
                    f, data = rec
                    (pos,) = struct.unpack("<Q", f["chunk_pos"])
                    s0, n0 = struct.unpack("<II", f["start_time"])
                    s1, n1 = struct.unpack("<II", f["end_time"])
                    (n,) = struct.unpack("<I", f["count"])
                    pairs = struct.unpack(f"<{2 * n}I", data[: 8 * n])
                    infos.append(
                        _ChunkInfo(
                            pos,
                            s0 * 1_000_000_000 + n0,
                            s1 * 1_000_000_000 + n1,
                            dict(zip(pairs[::2], pairs[1::2], strict=True)),
                        )
                    )
                conns = state.conns
                defs = list(state.defs.values())
                self.definitions = dict(state.defs)
        except (_Cut, ValueError, KeyError, struct.error) as err:
            raise LogReadError(f"cannot read {path}: {err}") from err
        except OSError as err:
            raise LogReadError(f"cannot read {path}: {err.strerror}") from err
        infos.sort(key=lambda c: c.pos)
        self._chunks = infos
        counts: dict[int, int] = {}
        for info in infos:
            for cid, n in info.counts.items():
                counts[cid] = counts.get(cid, 0) + n
        self.connections = [
            ConnInfo(c.id, c.topic, c.msgtype, counts.get(c.id, 0)) for c in conns.values()
        ]
        self._objs = {c.id: c for c in self.connections}
        self.typestore = typestore_from_defs(defs)
        self.start_ns = min((c.start_ns for c in infos), default=0)
        self.end_ns = max((c.end_ns for c in infos), default=0)
        self.ordered = all(b.start_ns >= a.end_ns for a, b in itertools.pairwise(infos))

    def messages(self, conn_ids: set[int]) -> Iterator[tuple[Any, int, bytes]]:
        """(ConnInfo, log time ns, bytes): chunk by chunk, each chunk sorted by log time."""
        objs = self._objs
        with self.path.open("rb") as fh:
            for info in self._chunks:
                if not any(cid in conn_ids for cid in info.counts):
                    continue
                fh.seek(info.pos)
                rec = _read_record(fh)
                if rec is None or rec[0].get("op") != b"\x05":
                    raise ValueError(f"expected a chunk record at byte {info.pos}")
                buf = _decompress_ros1(rec[0].get("compression", b"none"), rec[1])
                out, broken = _parse_ros1_chunk(buf, conn_ids, objs)
                out.sort(key=_first)
                for t_ns, obj, data in out:
                    yield obj, t_ns, data
                if broken:
                    raise ValueError(
                        f"unreadable record in the chunk at byte {info.pos} ({broken})"
                    )

    def conn_object(self, conn_id: int) -> Any:
        """The ConnInfo of ``conn_id``."""
        return self._objs[conn_id]

    def close(self) -> None:
        """Nothing to release (the file is opened per pass)."""


def _first(item: tuple[int, Any, bytes]) -> int:
    return item[0]


def _parse_ros1_chunk(
    buf: bytes, conn_ids: set[int], objs: dict[int, Any]
) -> tuple[list[tuple[int, Any, bytes]], str]:
    """Message records of one decompressed chunk: ``[(log_ns, conn object, bytes)]`` for
    ``conn_ids``, plus a reason when a record could not be parsed (the ones before it are
    returned)."""
    unpack_from = struct.unpack_from
    out: list[tuple[int, Any, bytes]] = []
    pos, end = 0, len(buf)
    try:
        while pos < end:
            (hlen,) = unpack_from("<I", buf, pos)
            p, hend = pos + 4, pos + 4 + hlen
            if hend + 4 > end:
                return out, f"record header at chunk offset {pos} runs past the chunk"
            op = cid = -1
            t_ns = 0
            while p < hend:
                (flen,) = unpack_from("<I", buf, p)
                name_end = buf.index(b"=", p + 4, p + 4 + flen)
                name = buf[p + 4 : name_end]
                if name == b"op":
                    op = buf[name_end + 1]
                elif name == b"conn":
                    (cid,) = unpack_from("<I", buf, name_end + 1)
                elif name == b"time":
                    sec, nsec = unpack_from("<II", buf, name_end + 1)
                    t_ns = sec * 1_000_000_000 + nsec
                p += 4 + flen
            (dlen,) = unpack_from("<I", buf, hend)
            if hend + 4 + dlen > end:
                return out, f"record at chunk offset {pos} runs past the chunk"
            if op == 2 and cid in conn_ids:
                out.append((t_ns, objs[cid], buf[hend + 4 : hend + 4 + dlen]))
            pos = hend + 4 + dlen
    except (struct.error, ValueError, KeyError, IndexError):
        return out, f"record at chunk offset {pos} does not parse"
    return out, ""


# ---------------------------------------------------------------------------------------------
# MCAP sequential scanner


def _mcap_str(buf: memoryview, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    pos += 4
    if pos + n > len(buf):
        raise _Cut("string runs past its record")
    return bytes(buf[pos : pos + n]).decode(), pos + n


class McapScan(_SequentialScan):
    """Sequential reader of an MCAP file that needs no summary/index (damaged files)."""

    kind = "ros2-mcap"
    cdr = True

    def _walk(self, state: _ScanState, want: set[int] | None) -> Iterator[tuple[int, int, bytes]]:
        schemas: dict[int, tuple[str, str, str]] = {}
        count = 0
        last_topic = ""
        last_ns: int | None = None
        offset = 0
        try:
            with self.path.open("rb") as fh:
                if fh.read(8) != MCAP_MAGIC:
                    raise _Cut("file magic is invalid")
                while True:
                    offset = fh.tell()
                    head = fh.read(9)
                    if not head:
                        break
                    if len(head) < 9:
                        raise _Cut("record header cut short")
                    op, size = head[0], struct.unpack_from("<Q", head, 1)[0]
                    body = fh.read(size)
                    cut = len(body) < size
                    if cut and op != 0x06:
                        raise _Cut(f"record cut short ({len(body)} of {size} bytes)")
                    records: list[tuple[int, memoryview]] = [(op, memoryview(body))]
                    if op == 0x06:
                        records = _mcap_chunk_records(memoryview(body), cut)
                    for rop, rec in records:
                        if rop == 0x03:
                            (sid,) = struct.unpack_from("<H", rec, 0)
                            name, p = _mcap_str(rec, 2)
                            enc, p = _mcap_str(rec, p)
                            (dlen,) = struct.unpack_from("<I", rec, p)
                            text = bytes(rec[p + 4 : p + 4 + dlen]).decode()
                            schemas[sid] = ("idl" if enc == "ros2idl" else "msg", text, name)
                        elif rop == 0x04:
                            cid, sid = struct.unpack_from("<HH", rec, 0)
                            topic, p = _mcap_str(rec, 4)
                            encoding, _p = _mcap_str(rec, p)
                            sch = schemas.get(sid, ("msg", "", ""))
                            if cid not in state.conns:
                                msgtype = sch[2]
                                if encoding == "ros1":  # ROS1 names: pkg/Type
                                    state.cdr = False
                                    if msgtype.count("/") == 1:
                                        msgtype = msgtype.replace("/", "/msg/", 1)
                                elif state.cdr is None:
                                    state.cdr = True
                                state.conns[cid] = ConnInfo(cid, topic, msgtype, 0)
                                state.defs[cid] = (sch[0], sch[1], msgtype)
                        elif rop == 0x05:
                            cid, _seq, log_ns = struct.unpack_from("<HIQ", rec, 0)
                            count += 1
                            last_ns = log_ns
                            info = state.conns.get(cid)
                            last_topic = info.topic if info else ""
                            if want is None or cid in want:
                                yield cid, log_ns, bytes(rec[22:])
                        elif rop in (0x0F, 0x02):  # data end / footer: nothing more to read
                            return
                    if cut:
                        raise _Cut(f"chunk cut short ({len(body)} of {size} bytes)")
        except (_Cut, ValueError, KeyError, struct.error, OSError, EOFError) as err:
            self.damage = BreakInfo(f"{err}", offset, count, last_topic, last_ns)


def _mcap_chunk_records(mv: memoryview, cut: bool) -> list[tuple[int, memoryview]]:
    """The records inside a chunk record; of a cut, uncompressed chunk the complete ones."""
    if len(mv) < 32:
        raise _Cut("chunk header cut short")
    comp, pos = _mcap_str(mv, 28)
    (csize,) = struct.unpack_from("<Q", mv, pos)
    data: bytes | memoryview = mv[pos + 8 : pos + 8 + csize]
    if cut and comp:
        raise _Cut(f"compressed ({comp}) chunk cut short")
    if comp == "zstd":
        from backports import zstd  # comes with rosbags

        data = zstd.decompress(bytes(data))
    elif comp == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(bytes(data))
    elif comp:
        raise _Cut(f"unsupported chunk compression {comp!r}")
    buf = memoryview(data)
    out: list[tuple[int, memoryview]] = []
    p = 0
    while p + 9 <= len(buf):
        op = buf[p]
        (size,) = struct.unpack_from("<Q", buf, p + 1)
        if p + 9 + size > len(buf):
            break
        out.append((op, buf[p + 9 : p + 9 + size]))
        p += 9 + size
    if p != len(buf) and not cut:
        raise _Cut("chunk record cut short")
    return out
