"""MCAP files read record by record, without the summary or index (for damaged files).

Intact MCAP files are read by rosbags' AnyReader (:mod:`~mowerwatch.sources.rosbag2`);
:class:`McapScan` walks the records from the start and stops at the first one that does not
parse, reporting where. A chunk is read with :func:`decompress_chunk` and
:func:`parse_chunk`.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from pathlib import Path

from mowerwatch.sources.rawbase import (
    SCAN_ERRORS,
    BreakInfo,
    ConnInfo,
    RecordCut,
    ScanState,
    SequentialScan,
    read_at_most,
)

MCAP_MAGIC = b"\x89MCAP0\r\n"

OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_DATA_END = 0x0F


def _string(buf: memoryview, pos: int) -> tuple[str, int]:
    """A length-prefixed string at ``pos`` and the position after it."""
    (n,) = struct.unpack_from("<I", buf, pos)
    pos += 4
    if pos + n > len(buf):
        raise RecordCut("string runs past its record")
    return bytes(buf[pos : pos + n]).decode(), pos + n


def decompress_chunk(compression: str, data: memoryview) -> bytes | memoryview:
    """The records of a chunk from its ``compression`` field ("", zstd, lz4) and data."""
    if not compression:
        return data
    if compression == "zstd":
        from backports import zstd  # comes with rosbags

        out: bytes = zstd.decompress(bytes(data))
        return out
    if compression == "lz4":
        import lz4.frame  # comes with rosbags

        lz4_out: bytes = lz4.frame.decompress(bytes(data))
        return lz4_out
    raise RecordCut(f"unsupported chunk compression {compression!r}")


def parse_chunk(mv: memoryview, cut: bool) -> list[tuple[int, memoryview]]:
    """The (op, body) records inside a chunk record; of a cut, uncompressed chunk the
    complete ones (RecordCut for a cut, compressed one, or a chunk whose CRC, when the
    writer set one, does not match its records)."""
    if len(mv) < 32:
        raise RecordCut("chunk header cut short")
    comp, pos = _string(mv, 28)
    (csize,) = struct.unpack_from("<Q", mv, pos)
    if cut and comp:
        raise RecordCut(f"compressed ({comp}) chunk cut short")
    buf = memoryview(decompress_chunk(comp, mv[pos + 8 : pos + 8 + csize]))
    (crc,) = struct.unpack_from("<I", mv, 24)
    if crc and not cut and zlib.crc32(buf) != crc:
        raise RecordCut("chunk checksum mismatch (the chunk's bytes were altered)")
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
        raise RecordCut("chunk record cut short")
    return out


def fill_chunk_crcs(path: Path) -> int:
    """Write the CRC32 of every chunk's records into its ``uncompressed_crc`` field, in place.

    rosbags' MCAP writer leaves the field 0 ("not computed"), so a flipped byte inside a
    chunk goes unnoticed by every reader; with the CRC set, rosbags' reader and
    :class:`McapScan` both refuse the altered chunk. Returns the number of chunks filled.
    A few lines of format knowledge instead of re-writing the file with another library:
    the file's bytes stay rosbags' own except these fields.
    """
    filled = 0
    with path.open("r+b") as fh:
        if fh.read(8) != MCAP_MAGIC:
            raise RecordCut(f"{path} is not an MCAP file")
        while True:
            start = fh.tell()
            head = fh.read(9)
            if len(head) < 9:
                break
            op, size = head[0], struct.unpack_from("<Q", head, 1)[0]
            if op in (OP_DATA_END, OP_FOOTER):
                break
            if op != OP_CHUNK:
                fh.seek(start + 9 + size)
                continue
            body = memoryview(read_at_most(fh, size))
            if len(body) < size or len(body) < 32:
                raise RecordCut(f"{path}: chunk at byte {start} cut short")
            comp, pos = _string(body, 28)
            (csize,) = struct.unpack_from("<Q", body, pos)
            records = decompress_chunk(comp, body[pos + 8 : pos + 8 + csize])
            fh.seek(start + 9 + 24)
            fh.write(struct.pack("<I", zlib.crc32(records)))
            fh.seek(start + 9 + size)
            filled += 1
    return filled


class McapScan(SequentialScan):
    """Sequential reader of an MCAP file that needs no summary/index (damaged files)."""

    kind = "ros2-mcap"
    cdr = True

    def _walk(self, state: ScanState, want: set[int] | None) -> Iterator[tuple[int, int, bytes]]:
        schemas: dict[int, tuple[str, str, str]] = {}
        count = 0
        last_topic = ""
        last_ns: int | None = None
        offset = 0
        try:
            with self.path.open("rb") as fh:
                if fh.read(8) != MCAP_MAGIC:
                    raise RecordCut("file magic is invalid")
                while True:
                    offset = fh.tell()
                    head = fh.read(9)
                    if not head:
                        break
                    if len(head) < 9:
                        raise RecordCut("record header cut short")
                    op, size = head[0], struct.unpack_from("<Q", head, 1)[0]
                    body = read_at_most(fh, size)
                    cut = len(body) < size
                    if cut and op != OP_CHUNK:
                        raise RecordCut(f"record cut short ({len(body)} of {size} bytes)")
                    records: list[tuple[int, memoryview]] = [(op, memoryview(body))]
                    if op == OP_CHUNK:
                        records = parse_chunk(memoryview(body), cut)
                    for rop, rec in records:
                        if rop == OP_SCHEMA:
                            (sid,) = struct.unpack_from("<H", rec, 0)
                            name, p = _string(rec, 2)
                            enc, p = _string(rec, p)
                            (dlen,) = struct.unpack_from("<I", rec, p)
                            text = bytes(rec[p + 4 : p + 4 + dlen]).decode()
                            schemas[sid] = ("idl" if enc == "ros2idl" else "msg", text, name)
                        elif rop == OP_CHANNEL:
                            cid, sid = struct.unpack_from("<HH", rec, 0)
                            topic, p = _string(rec, 4)
                            encoding, _p = _string(rec, p)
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
                        elif rop == OP_MESSAGE:
                            cid, _seq, log_ns = struct.unpack_from("<HIQ", rec, 0)
                            count += 1
                            last_ns = log_ns
                            info = state.conns.get(cid)
                            last_topic = info.topic if info else ""
                            if want is None or cid in want:
                                yield cid, log_ns, bytes(rec[22:])
                        elif rop in (OP_DATA_END, OP_FOOTER):  # nothing more to read
                            return
                    if cut:
                        raise RecordCut(f"chunk cut short ({len(body)} of {size} bytes)")
        except SCAN_ERRORS as err:
            self.damage = BreakInfo(f"{err}", offset, count, last_topic, last_ns)


def mcap_profile(path: Path) -> str:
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
