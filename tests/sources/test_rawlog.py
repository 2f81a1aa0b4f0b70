"""The ROS1 readers (streaming and sequential scan) yield what rosbags' AnyReader yields."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Writer as Writer1

from mowerwatch.sources.rawlog import AnyRaw, Ros1Scan, Ros1Stream, open_raw
from mowerwatch.sources.ros1 import decompress_chunk, parse_chunk
from tests.sources.bagutil import DEFAULT_TOPICS, default_messages, typestore


def write_ros1(
    path: Path,
    seconds: float,
    *,
    shuffle_seed: int | None = None,
    compression: Writer1.CompressionFormat | None = None,
) -> Path:
    """A default log in small chunks (2 kB), optionally written in shuffled time order."""
    store = typestore("ros1")
    msgs = default_messages(seconds, store=store)
    if shuffle_seed is not None:
        order = np.random.default_rng(shuffle_seed).permutation(len(msgs))
        msgs = [msgs[i] for i in order]
    w = Writer1(path)
    if compression is not None:
        w.set_compression(compression)
    w.chunk_threshold = 2048
    with w:
        conns = {t: w.add_connection(t, ty, typestore=store) for t, ty in DEFAULT_TOPICS.items()}
        for m in msgs:
            w.write(conns[m.topic], m.log_ns, store.serialize_ros1(m.msg, DEFAULT_TOPICS[m.topic]))
    return path


def rosbags_messages(path: Path) -> list[tuple[str, int, bytes]]:
    with AnyReader([path]) as reader:
        return [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]


def test_streaming_reader_matches_anyreader_message_for_message(tmp_path: Path) -> None:
    for comp in (None, Writer1.CompressionFormat.BZ2, Writer1.CompressionFormat.LZ4):
        path = write_ros1(tmp_path / f"s{comp}.bag", 3.0, compression=comp)
        raw = open_raw(path)
        assert isinstance(raw, Ros1Stream) and raw.ordered
        ours = [(c.topic, t, bytes(d)) for c, t, d in raw.messages({c.id for c in raw.connections})]
        assert ours == rosbags_messages(path)
        assert {c.topic: c.count for c in raw.connections} == {
            "/imu/data": 540,
            "/wheels/state": 54,
            "/cmd_vel": 30,
        }


def test_bag_with_chunks_overlapping_in_time_is_left_to_rosbags(tmp_path: Path) -> None:
    path = write_ros1(tmp_path / "shuffled.bag", 2.0, shuffle_seed=1)
    assert not Ros1Stream(path).ordered
    raw = open_raw(path)
    assert isinstance(raw, AnyRaw)
    times = [t for _c, t, _d in raw.messages({c.id for c in raw.connections})]
    assert times == sorted(times) and len(times) == 416


def test_sequential_scanner_reads_compressed_chunks_like_the_streaming_reader(
    tmp_path: Path,
) -> None:
    for comp in (None, Writer1.CompressionFormat.BZ2, Writer1.CompressionFormat.LZ4):
        path = write_ros1(tmp_path / f"scan{comp}.bag", 2.0, compression=comp)
        scan = Ros1Scan(path, salvage=False)
        ours = [
            (c.topic, t, bytes(d)) for c, t, d in scan.messages({c.id for c in scan.connections})
        ]
        assert scan.damage is None
        assert ours == rosbags_messages(path)


def test_unknown_chunk_compression_is_named() -> None:
    with pytest.raises(ValueError, match="'zip' is not supported"):
        decompress_chunk(b"zip", b"")


def _record(fields: list[tuple[bytes, bytes]], data: bytes) -> bytes:
    header = b"".join(len(k + b"=" + v).to_bytes(4, "little") + k + b"=" + v for k, v in fields)
    return len(header).to_bytes(4, "little") + header + len(data).to_bytes(4, "little") + data


def _message(cid: int, sec: int, nsec: int, data: bytes, *, order: str = "oct") -> bytes:
    named = {
        "o": (b"op", b"\x02"),
        "c": (b"conn", cid.to_bytes(4, "little")),
        "t": (b"time", sec.to_bytes(4, "little") + nsec.to_bytes(4, "little")),
    }
    return _record([named[k] for k in order], data)


def test_chunk_parser_reads_every_header_layout_and_changes_of_layout() -> None:
    # rosbags writes op, conn, time; rosbag (C++) conn, op, time; one header has an extra field
    buf = b"".join(
        [
            _message(0, 1, 5, b"a"),
            _message(1, 1, 6, b"bb"),
            _message(0, 2, 7, b"ccc", order="cot"),
            _message(2, 2, 8, b"", order="cot"),
            _record(
                [
                    (b"op", b"\x02"),
                    (b"conn", b"\x01\0\0\0"),
                    (b"time", b"\x03\0\0\0\x09\0\0\0"),
                    (b"x", b"1"),
                ],
                b"dd",
            ),
            _message(1, 3, 10, b"e"),
        ]
    )
    records, broken = parse_chunk(buf, {0, 1})
    assert broken == ""
    assert [(cid, t, data) for _op, cid, t, _h, data in records] == [
        (0, 1_000_000_005, b"a"),
        (1, 1_000_000_006, b"bb"),
        (0, 2_000_000_007, b"ccc"),
        (1, 3_000_000_009, b"dd"),
        (1, 3_000_000_010, b"e"),
    ]


def test_chunk_parser_returns_the_records_before_a_cut() -> None:
    buf = _message(0, 1, 5, b"a") + _message(0, 1, 6, b"bb")[:-1]
    records, broken = parse_chunk(buf, None)
    assert [r[4] for r in records] == [b"a"] and "runs past the chunk" in broken
