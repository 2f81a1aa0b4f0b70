"""Recording a live stream as it arrived: serialized messages + their schemas, in a log file.

``watch --record FILE`` writes every message of the subscribed topics, byte for byte, with the
receive time the server stamped as log time, so that ``mowerwatch replay FILE`` feeds the
engine the same rows:

* ``.mcap``: MCAP (``ros2`` profile, ``cdr`` messages, the advertised ``ros2msg``/``ros2idl``
  schema text) through the ``mcap`` package; for a ROS 2 bridge.
* ``.bag``: ROS 1 bag through rosbags' writer (message definitions and md5 sums from the
  typestore built from the advertised ``ros1msg`` schemas); for a ROS 1 bridge.

The file is written through :class:`~mowerwatch.outputs.AtomicOutput` (locked partial file,
renamed on :meth:`RawRecorder.close`): it is finished (index, summary) and kept whatever
ended the run, since what a robot sent cannot be sent again.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, BinaryIO

from mowerwatch import __version__
from mowerwatch.errors import MowerwatchError
from mowerwatch.outputs import AtomicOutput
from mowerwatch.sources.profiles import normalize_msgtype

RECORD_SUFFIXES = (".mcap", ".bag")


class RecordError(MowerwatchError):
    """The recording cannot be written (format does not fit the stream, disk error)."""


class RawRecorder:
    """Writes ``(topic, log_ns, bytes)`` to ``path`` (format from the suffix).

    ``topics``: ``{topic: (message encoding, schema name, schema encoding, schema text)}`` as
    advertised; ``typestore``: the one built from those schemas (for ROS 1 bags).
    ``messages`` counts what was written.
    """

    def __init__(
        self, path: Path, topics: dict[str, tuple[str, str, str, str]], typestore: Any
    ) -> None:
        self.path = Path(path)
        self.messages = 0
        encodings = {enc for enc, *_ in topics.values()}
        suffix = self.path.suffix
        if suffix not in RECORD_SUFFIXES:
            raise RecordError(f"--record expects a .mcap or .bag file name, got {self.path}")
        need = "cdr" if suffix == ".mcap" else "ros1"
        if encodings - {need}:
            other = ".bag" if suffix == ".mcap" else ".mcap"
            raise RecordError(
                f"the bridge sends {'/'.join(sorted(encodings))} messages, which a {suffix} "
                f"recording cannot hold: record to a {other} file"
            )
        self._ids: dict[str, Any] = {}
        self._fh: BinaryIO | None = None
        self._closed = False
        if suffix == ".mcap":
            try:
                from mcap.writer import Writer as McapWriter
            except ModuleNotFoundError as err:
                raise RecordError(
                    "--record .mcap needs the mcap package: pip install 'mowerwatch[watch]'"
                ) from err
        self._output = AtomicOutput(self.path)
        partial = self._output.open()
        try:
            if suffix == ".mcap":
                self._fh = partial.open("wb")
                self._mcap: Any = McapWriter(self._fh)
                self._mcap.start(profile="ros2", library=f"mowerwatch {__version__}")
                for topic, (enc, name, schema_enc, text) in sorted(topics.items()):
                    sid = self._mcap.register_schema(
                        name=normalize_msgtype(name), encoding=schema_enc, data=text.encode()
                    )
                    self._ids[topic] = self._mcap.register_channel(
                        topic=topic, message_encoding=enc, schema_id=sid
                    )
            else:
                from rosbags.rosbag1 import Writer as BagWriter

                partial.unlink()  # rosbags creates the file itself (the lock stays held)
                self._bag: Any = BagWriter(partial)
                self._bag.open()
                for topic, (_enc, name, _se, _text) in sorted(topics.items()):
                    self._ids[topic] = self._bag.add_connection(
                        topic, normalize_msgtype(name), typestore=typestore
                    )
        except Exception as err:  # OSError, rosbags' writer errors (unknown type for a bag)
            self._output.abort()
            raise RecordError(f"cannot write the recording {self.path}: {err}") from err

    def write(self, topic: str, log_ns: int, data: bytes) -> None:
        """Append one message (topics not given at start are ignored)."""
        cid = self._ids.get(topic)
        if cid is None:
            return
        if self._fh is not None:
            self._mcap.add_message(cid, log_time=log_ns, data=data, publish_time=log_ns)
        else:
            self._bag.write(cid, log_ns, data)
        self.messages += 1

    def close(self) -> None:
        """Finish the file (index, summary) and move it into place; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._ids = {}
        if self._fh is not None:
            fh, self._fh = self._fh, None
            try:
                self._mcap.finish()
            finally:
                fh.close()
        else:
            self._bag.close()
        self._output.commit()
