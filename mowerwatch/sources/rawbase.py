"""What every raw log reader shares: connections, damage reports, the reader protocol, the
sequential-scan skeleton (for damaged files) and typestores from a log's own definitions.

The readers themselves live one per format: :mod:`~mowerwatch.sources.ros1`,
:mod:`~mowerwatch.sources.mcap`, :mod:`~mowerwatch.sources.rosbag2`; :func:`open_raw
<mowerwatch.sources.rawlog.open_raw>` picks one.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from rosbags.highlevel import AnyReaderError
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


class RecordCut(Exception):
    """The stream ended inside a record (or a record does not parse)."""


READ_ERRORS: tuple[type[BaseException], ...] = (
    RecordCut,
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
    IndexError,
    TypeError,
    OverflowError,
    MemoryError,
)
"""What rosbags (and the file system) may raise while reading a damaged log. Corrupt length
fields reach rosbags' MCAP reader as huge reads or seeks: ``OverflowError`` (beyond the
platform's offsets) and ``MemoryError`` (an allocation the machine cannot make) are caught
here, at the boundary, and become one ``LogReadError`` line like any other damage."""


def read_at_most(fh: Any, size: int) -> bytes:
    """``fh.read(size)``, but never asking for more than the file has left: a corrupt length
    field (up to 2**64) would otherwise make Python allocate it first (MemoryError) or fail
    to seek (OverflowError). The caller sees a short read and reports the record cut."""
    pos = fh.tell()
    end = fh.seek(0, 2)
    fh.seek(pos)
    data: bytes = fh.read(max(0, min(size, end - pos)))
    return data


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


SCAN_ERRORS: tuple[type[BaseException], ...] = (
    RecordCut,
    ValueError,
    KeyError,
    struct.error,
    OSError,
    EOFError,
)
"""What a sequential scan treats as damage (recorded, the scan stops there)."""


def wrap_error(path: Path, err: BaseException) -> LogReadError:
    """A one-line LogReadError for an error a library raised while reading ``path``."""
    text = " ".join(str(a) for a in getattr(err, "args", ()) if a) or type(err).__name__
    text = text.splitlines()[0] if text else type(err).__name__
    return LogReadError(f"cannot read {path}: {text}")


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


@dataclass
class ScanState:
    """Connections (and their definitions) met so far by a sequential scan."""

    conns: dict[int, ConnInfo] = field(default_factory=dict)
    defs: dict[int, tuple[str, str, str]] = field(default_factory=dict)
    cdr: bool | None = None
    """MCAP only: False when the channels hold ROS1 messages (encoding ``ros1``)."""


class SequentialScan:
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
        state = ScanState()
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

    def _walk(self, state: ScanState, want: set[int] | None) -> Iterator[tuple[int, int, bytes]]:
        """(connection id, log time ns, serialized bytes) in file order, only ``want`` (all
        if None), filling ``state`` with the connections met."""
        raise NotImplementedError

    def messages(self, conn_ids: set[int]) -> Iterator[tuple[Any, int, bytes]]:
        """Messages in file order; stops at damage and records it in :attr:`damage`."""
        self.damage = None
        objs = {c.id: c for c in self.connections}
        for cid, log_ns, data in self._walk(ScanState(), conn_ids):
            yield objs[cid], log_ns, data

    def conn_object(self, conn_id: int) -> Any:
        """The ConnInfo of ``conn_id``."""
        return next(c for c in self.connections if c.id == conn_id)

    def close(self) -> None:
        """Nothing to release (the file is opened per pass)."""
