"""ROS1 bags (format 2.0): the indexed streaming reader and the sequential scanner.

* Indexed bags: :class:`Ros1Stream`, chunk by chunk. rosbags' ROS1 reader keeps an index
  entry per message in memory (~100 MB per hour at 200 Hz), which breaks the flat-memory
  requirement; this reader keeps one record per chunk. Bags whose chunks overlap in time go
  to rosbags' ``AnyReader`` (time-merged, :mod:`~mowerwatch.sources.rosbag2`).
* Damaged or unindexed bags: :class:`Ros1Scan` walks the records from the start and stops at
  the first one that does not parse, reporting where.

Both read a chunk with the same two functions: :func:`decompress_chunk` and
:func:`parse_chunk`.
"""

from __future__ import annotations

import bz2
import itertools
import operator
import struct
from collections.abc import Container, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from mowerwatch.errors import LogReadError
from mowerwatch.sources.rawbase import (
    SCAN_ERRORS,
    BreakInfo,
    ConnInfo,
    RecordCut,
    ScanState,
    SequentialScan,
    read_at_most,
    typestore_from_defs,
)

ROS1_MAGIC = b"#ROSBAG V2.0\n"

_first = operator.itemgetter(0)

OP_MESSAGE = 0x02
OP_BAG_HEADER = 0x03
OP_CHUNK = 0x05
OP_CHUNK_INFO = 0x06
OP_CONNECTION = 0x07

ChunkRecord = tuple[int, int, int, bytes, bytes]
"""One record of a chunk: (op, connection id, log time ns, header bytes, data bytes).

Message records (op 2) carry an empty header (what it holds is already in the other
fields); connection records (op 7) carry their header and have log time 0."""


def decompress_chunk(compression: bytes, data: bytes) -> bytes:
    """The records of a chunk from its ``compression`` field (none, bz2, lz4) and data."""
    if compression == b"none":
        return data
    if compression == b"bz2":
        return bz2.decompress(data)
    if compression == b"lz4":
        import lz4.frame  # comes with rosbags

        out: bytes = lz4.frame.decompress(data)
        return out
    name = compression.decode(errors="replace")
    raise ValueError(f"chunk compression {name!r} is not supported")


_U32 = struct.Struct("<I").unpack_from
_U32X2 = struct.Struct("<II").unpack_from


@dataclass(frozen=True)
class _MessageLayout:
    """The byte layout of a message record header seen once (``op=2``, ``conn``, ``time``,
    nothing else): a header of the same length whose other bytes are equal has its values at
    the same offsets. Offsets are from the header's start; ``cuts`` are where the two value
    fields start and end in header order, ``spans`` the bytes before, between and after them.
    """

    hlen: int
    conn_at: int
    time_at: int
    cuts: tuple[int, int, int, int]
    spans: tuple[bytes, bytes, bytes]

    @staticmethod
    def learn(header: bytes, conn_at: int, time_at: int) -> _MessageLayout:
        """The layout of ``header`` whose conn value is at ``conn_at``, time at ``time_at``."""
        (o1, w1), (o2, w2) = sorted(((conn_at, 4), (time_at, 8)))
        spans = (header[:o1], header[o1 + w1 : o2], header[o2 + w2 :])
        return _MessageLayout(len(header), conn_at, time_at, (o1, o1 + w1, o2, o2 + w2), spans)


def parse_chunk(buf: bytes, want: Container[int] | None) -> tuple[list[ChunkRecord], str]:
    """The message and connection records of one decompressed chunk, in chunk order.

    Messages of connections not in ``want`` are left out (all kept if ``want`` is None).
    The second value is a reason when a record could not be parsed: the records before it
    are returned, nothing after it.

    Every header is parsed field by field, except that a message header laid out byte for
    byte like the last one parsed (writers repeat one layout) is read at the known offsets.
    """
    out: list[ChunkRecord] = []
    pos, end = 0, len(buf)
    lay: _MessageLayout | None = None
    try:
        while pos < end:
            (hlen,) = _U32(buf, pos)
            p, hend = pos + 4, pos + 4 + hlen
            if hend + 4 > end:
                return out, f"record header at chunk offset {pos} runs past the chunk"
            if (
                lay is not None
                and hlen == lay.hlen
                and buf[p : p + lay.cuts[0]] == lay.spans[0]
                and buf[p + lay.cuts[1] : p + lay.cuts[2]] == lay.spans[1]
                and buf[p + lay.cuts[3] : hend] == lay.spans[2]
            ):
                op = OP_MESSAGE
                (cid,) = _U32(buf, p + lay.conn_at)
                sec, nsec = _U32X2(buf, p + lay.time_at)
                t_ns = sec * 1_000_000_000 + nsec
            else:
                op = cid = -1
                t_ns = 0
                n_fields = conn_at = time_at = 0
                while p < hend:
                    (flen,) = _U32(buf, p)
                    name_end = buf.index(b"=", p + 4, p + 4 + flen)
                    name = buf[p + 4 : name_end]
                    n_fields += 1
                    if name == b"op":
                        op = buf[name_end + 1]
                        n_fields += 0 if flen == 4 else 9  # a longer op value: no layout
                    elif name == b"conn":
                        (cid,) = _U32(buf, name_end + 1)
                        conn_at = name_end + 1 - (pos + 4) if flen == 9 else -1
                    elif name == b"time":
                        sec, nsec = _U32X2(buf, name_end + 1)
                        t_ns = sec * 1_000_000_000 + nsec
                        time_at = name_end + 1 - (pos + 4) if flen == 13 else -1
                    p += 4 + flen
                if op == OP_MESSAGE and n_fields == 3 and conn_at > 0 and time_at > 0:
                    lay = _MessageLayout.learn(buf[pos + 4 : hend], conn_at, time_at)
            (dlen,) = _U32(buf, hend)
            if hend + 4 + dlen > end:
                return out, f"record at chunk offset {pos} runs past the chunk"
            if op == OP_MESSAGE and (want is None or cid in want):
                out.append((op, cid, t_ns, b"", buf[hend + 4 : hend + 4 + dlen]))
            elif op == OP_CONNECTION:
                out.append((op, cid, 0, buf[pos + 4 : hend], buf[hend + 4 : hend + 4 + dlen]))
            pos = hend + 4 + dlen
    except (struct.error, ValueError, KeyError, IndexError):
        return out, f"record at chunk offset {pos} does not parse"
    return out, ""


def _header_fields(header: bytes) -> dict[str, bytes]:
    """The ``name=value`` fields of a record header."""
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


def _read_record(buf: BinaryIO) -> tuple[dict[str, bytes], bytes] | None:
    """The next top-level record of the file (None at its end); RecordCut where cut."""
    head = buf.read(4)
    if not head:
        return None
    if len(head) < 4:
        raise RecordCut("record header length cut short")
    (hlen,) = struct.unpack("<I", head)
    header = read_at_most(buf, hlen)
    if len(header) < hlen:
        raise RecordCut("record header cut short")
    dlen_b = buf.read(4)
    if len(dlen_b) < 4:
        raise RecordCut("record data length cut short")
    (dlen,) = struct.unpack("<I", dlen_b)
    data = read_at_most(buf, dlen)
    fields = _header_fields(header)
    if len(data) < dlen:
        if fields.get("op") == b"\x05" and fields.get("compression", b"none") == b"none":
            return fields, data  # a cut, uncompressed chunk: its complete records are usable
        raise RecordCut(f"record data cut short ({len(data)} of {dlen} bytes)")
    return fields, data


def _add_conn(state: ScanState, fields: dict[str, bytes], data: bytes) -> None:
    """Note a connection record (header fields, data) unless its id is known already."""
    (cid,) = struct.unpack("<I", fields["conn"])
    if cid in state.conns:
        return
    cf = _header_fields(data)
    topic = fields.get("topic", cf.get("topic", b"")).decode()
    rostype = cf.get("type", b"").decode()
    msgtype = rostype.replace("/", "/msg/", 1) if rostype.count("/") == 1 else rostype
    state.conns[cid] = ConnInfo(cid, topic, msgtype, 0)
    state.defs[cid] = ("msg", cf.get("message_definition", b"").decode(), msgtype)


def _time_ns(value: bytes) -> int:
    sec, nsec = struct.unpack("<II", value)
    return int(sec * 1_000_000_000 + nsec)


class Ros1Scan(SequentialScan):
    """Sequential reader of a ROS1 bag that needs no index (for damaged or unindexed bags)."""

    kind = "ros1"
    cdr = False

    def _walk(self, state: ScanState, want: set[int] | None) -> Iterator[tuple[int, int, bytes]]:
        count = 0
        last_topic = ""
        last_ns: int | None = None
        offset = 0
        try:
            with self.path.open("rb") as fh:
                if fh.read(len(ROS1_MAGIC)) != ROS1_MAGIC:
                    raise RecordCut("file magic is invalid")
                while True:
                    offset = fh.tell()
                    rec = _read_record(fh)
                    if rec is None:
                        break
                    fields, data = rec
                    op = fields.get("op", b"")
                    if op == bytes([OP_CONNECTION]):
                        _add_conn(state, fields, data)
                    elif op == bytes([OP_CHUNK]):
                        buf = decompress_chunk(fields.get("compression", b"none"), data)
                        records, broken = parse_chunk(buf, None)
                        for rop, cid, log_ns, header, rdata in records:
                            if rop == OP_CONNECTION:
                                _add_conn(state, _header_fields(header), rdata)
                                continue
                            count += 1
                            last_ns = log_ns
                            info = state.conns.get(cid)
                            last_topic = info.topic if info else ""
                            if want is None or cid in want:
                                yield cid, log_ns, rdata
                        size = int.from_bytes(fields.get("size", b"\0" * 4), "little")
                        if broken or len(buf) < size:
                            raise RecordCut("chunk cut short")
                    elif op == bytes([OP_MESSAGE]):
                        (cid,) = struct.unpack("<I", fields["conn"])
                        count += 1
                        last_ns = _time_ns(fields["time"])
                        if want is None or cid in want:
                            yield cid, last_ns, data
        except SCAN_ERRORS as err:
            self.damage = BreakInfo(f"{err}", offset, count, last_topic, last_ns)


@dataclass(frozen=True)
class _ChunkInfo:
    pos: int
    start_ns: int
    end_ns: int
    counts: dict[int, int]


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
        state = ScanState()
        infos: list[_ChunkInfo] = []
        try:
            with path.open("rb") as fh:
                if fh.read(len(ROS1_MAGIC)) != ROS1_MAGIC:
                    raise ValueError("file magic is invalid")
                rec = _read_record(fh)
                if rec is None or rec[0].get("op") != bytes([OP_BAG_HEADER]):
                    raise ValueError("bag header record missing")
                head = rec[0]
                (index_pos,) = struct.unpack("<Q", head["index_pos"])
                (conn_count,) = struct.unpack("<I", head["conn_count"])
                (chunk_count,) = struct.unpack("<I", head["chunk_count"])
                if index_pos == 0:
                    raise ValueError("bag is not indexed")
                fh.seek(index_pos)
                for _ in range(conn_count):
                    rec = _read_record(fh)
                    if rec is None or rec[0].get("op") != bytes([OP_CONNECTION]):
                        raise ValueError("bag index looks damaged (connection records)")
                    _add_conn(state, rec[0], rec[1])
                for _ in range(chunk_count):
                    rec = _read_record(fh)
                    if rec is None or rec[0].get("op") != bytes([OP_CHUNK_INFO]):
                        raise ValueError("bag index looks damaged (chunk info records)")
                    f, data = rec
                    (pos,) = struct.unpack("<Q", f["chunk_pos"])
                    (n,) = struct.unpack("<I", f["count"])
                    pairs = struct.unpack(f"<{2 * n}I", data[: 8 * n])
                    infos.append(
                        _ChunkInfo(
                            pos,
                            _time_ns(f["start_time"]),
                            _time_ns(f["end_time"]),
                            dict(zip(pairs[::2], pairs[1::2], strict=True)),
                        )
                    )
        except (RecordCut, ValueError, KeyError, struct.error) as err:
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
            ConnInfo(c.id, c.topic, c.msgtype, counts.get(c.id, 0)) for c in state.conns.values()
        ]
        self._objs = {c.id: c for c in self.connections}
        self.typestore = typestore_from_defs(list(state.defs.values()))
        self.definitions = dict(state.defs)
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
                if rec is None or rec[0].get("op") != bytes([OP_CHUNK]):
                    raise ValueError(f"expected a chunk record at byte {info.pos}")
                buf = decompress_chunk(rec[0].get("compression", b"none"), rec[1])
                records, broken = parse_chunk(buf, conn_ids)
                out = [(t, objs[cid], data) for op, cid, t, _, data in records if op == OP_MESSAGE]
                out.sort(key=_first)  # stable: equal times keep their chunk order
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
