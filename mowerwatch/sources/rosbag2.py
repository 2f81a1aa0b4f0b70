"""ROS2 bags (sqlite3 or mcap storage, folders or single files) through rosbags' AnyReader.

Also the reader of intact ROS1 bags whose chunks overlap in time (AnyReader merges them by
log time; see :mod:`~mowerwatch.sources.ros1`).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import suppress
from pathlib import Path
from typing import Any

from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from mowerwatch.errors import LogReadError
from mowerwatch.sources.rawbase import READ_ERRORS, BreakInfo, ConnInfo, wrap_error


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
            msg = str(wrap_error(path, err))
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
