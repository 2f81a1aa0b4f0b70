"""A running robot as a :class:`~mowerwatch.sources.base.Source`, through a Foxglove bridge.

The client speaks the Foxglove WebSocket protocol (subprotocol ``foxglove.websocket.v1``, as
foxglove_bridge serves it for ROS 1 and ROS 2; ``foxglove.sdk.v1`` is offered too, for servers
built on the Foxglove SDK): ``serverInfo``, ``advertise``/``unadvertise``, ``subscribe``, and
binary message data (opcode 0x01: uint32 subscription id, uint64 receive time ns, payload).

* **Schemas.** Each advertised channel's schema (``ros1msg``, ``ros2msg`` or ``ros2idl``) is
  parsed with rosbags into one typestore, custom types (``mower_msgs/ESCStatus``) included. A
  channel whose schema is of another kind or does not parse is reported
  (:attr:`FoxgloveSource.unreadable`, a warning) and left out; the others go on.
* **Same mapping as replay.** The profile is chosen as for a log (explicit, else the first
  fitting built-in, else auto-detection); payloads are decoded by the same
  :class:`~mowerwatch.sources.decode.TopicDecoder` / ``GroupAssembler`` as a log file's.
* **Same IMU rows as replay.** IMU rows go through the same
  :class:`~mowerwatch.sources.attitude.ImuSteps` as a log's: the ``[imu_mount]`` rotation
  (:meth:`FoxgloveSource.set_mount`), the estimated attitude when the stream has no usable
  orientation, and the "not mounted z-up" check (a warning). The orientation is judged on the
  first :data:`~mowerwatch.sources.attitude.PROBE_MESSAGES` IMU messages (awaited up to
  ``peek_s``), and the filter's period is the median step of their receive times, as a log's
  is of its first messages' log times; with fewer than two, the config's ``imu_rate_hz``
  (``open_foxglove(imu_rate_hz=...)``), else the reference mower's 180 Hz.
  :attr:`FoxgloveSource.orientation_source` says which.
* **Time.** ``log_ns`` is the receive time the server stamps on each message (the robot's
  clock); ``t_ns`` the header stamp where set (the same rule as for logs).
* **Flushing.** Messages are decoded every ``flush_s`` of wall time; the last chunk of each
  flush promises ``read_upto_ns`` = newest receive time + 1 (messages arrive in receive-time
  order). When every mapped topic has been silent for ``stall_s``, one empty chunk promises
  everything up to the newest receive time, so the engine releases what it holds instead of
  waiting for data that may never come.
* **Stalls and reconnection.** A topic without messages for ``stall_s`` is reported stalled
  (and resumed when it delivers again); a dropped connection is retried every ``retry_s``
  and each outage is counted (:attr:`FoxgloveSource.outages`).
* **Latency.** The arrival (monotonic wall clock) of every row is kept for the last
  ``history_s`` of log time, so a sink can tell how long after a message's arrival the
  alarm it caused was shown (:meth:`FoxgloveSource.arrival_s`).
"""

from __future__ import annotations

import json
import math
import queue
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from mowerwatch.errors import MowerwatchError, ProfileError
from mowerwatch.geometry import QUAT_FIELDS
from mowerwatch.rates import DEFAULT_RATES_HZ
from mowerwatch.signals import GROUP_FIELDS, F64Array, Group
from mowerwatch.sources.attitude import (
    IMU_MOTION_FIELDS,
    PROBE_MESSAGES,
    ImuSteps,
    median_period_s,
)
from mowerwatch.sources.base import RawChunk, TopicStats
from mowerwatch.sources.decode import (
    GroupAssembler,
    TopicDecoder,
    clock_jumps_of,
    compile_getter,
)
from mowerwatch.sources.profiles import (
    JOINT_STATE_TYPE,
    FieldMap,
    Profile,
    ProfileMatch,
    auto_profile,
    builtin_match,
    get_profile,
    normalize_msgtype,
    normalize_topic,
    resolve,
)
from mowerwatch.truth import TRUTH_TOPIC, TruthEvent

if TYPE_CHECKING:
    from mowerwatch.sources.mounting import Mount

SUBPROTOCOLS = ("foxglove.websocket.v1", "foxglove.sdk.v1")
"""Offered in this order; foxglove_bridge picks the first, SDK-based servers the second."""

SCHEMA_ENCODINGS = {"ros1msg": "ros1", "ros2msg": "cdr", "ros2idl": "cdr"}
"""Schema encoding -> the message encoding it goes with."""

_CLOSE_TIMEOUT_S = 1.0
"""Wait for the server's answer to our close frame (a busy server may never send it)."""
_MESSAGE_DATA = 0x01
_HEADER = struct.Struct("<BIQ")
_STRING_TYPE = "std_msgs/msg/String"


class LiveSourceError(MowerwatchError):
    """The bridge cannot be reached, or what it serves does not fit the profile."""


# ---------------------------------------------------------------------------------------------
# Protocol client (a background thread)


@dataclass(frozen=True)
class Advertised:
    """One channel a server advertises (the fields of the protocol's ``advertise``)."""

    id: int
    topic: str
    encoding: str
    schema_name: str
    schema: str
    schema_encoding: str


@dataclass(frozen=True)
class Arrival:
    """One message as received: topic, server receive time ns, payload, arrival (monotonic s)."""

    topic: str
    log_ns: int
    data: bytes
    wall_s: float


@dataclass(frozen=True)
class Connected:
    """The connection is open (``subprotocol`` as agreed), at ``wall_s`` (monotonic s)."""

    wall_s: float
    subprotocol: str


@dataclass(frozen=True)
class Disconnected:
    """The connection was lost (or could not be opened) at ``wall_s``: ``reason``."""

    wall_s: float
    reason: str


@dataclass(frozen=True)
class ServerStatus:
    """A ``status`` message of the server (level 0 info, 1 warning, 2 error)."""

    level: int
    message: str


Item = Arrival | Advertised | Connected | Disconnected | ServerStatus


class FoxgloveClient:
    """A Foxglove WebSocket client in a background thread that reconnects until closed.

    Everything it receives is put, in order, on :attr:`items` (:data:`Item`). Channels whose
    topic is in :meth:`want` are subscribed on every connection, as they are advertised.
    ``open_timeout_s``: handshake limit per attempt; ``retry_s``: wait between attempts.
    """

    def __init__(self, url: str, *, open_timeout_s: float = 5.0, retry_s: float = 0.5) -> None:
        self.url = url
        self.open_timeout_s = open_timeout_s
        self.retry_s = retry_s
        self.items: queue.Queue[Item] = queue.Queue()
        self.early: list[Item] = []
        """Connection and status items taken off :attr:`items` while the source was being set
        up (:func:`open_foxglove`'s waits), in order: the source handles them first."""
        self._want: set[str] = set()
        self._want_changed = threading.Event()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mowerwatch-foxglove", daemon=True)

    def start(self) -> None:
        """Start connecting (returns at once)."""
        self._thread.start()

    def want(self, topics: set[str]) -> None:
        """Subscribe to these topics too (now if advertised, else when they are)."""
        with self._lock:
            self._want |= topics
        self._want_changed.set()

    def close(self) -> None:
        """Close the connection and stop the thread (waits for it)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=self.open_timeout_s + _CLOSE_TIMEOUT_S + 2.0)

    def _run(self) -> None:
        from websockets.exceptions import InvalidURI, WebSocketException
        from websockets.sync.client import connect

        while not self._stop.is_set():
            try:
                with connect(
                    self.url,
                    subprotocols=[*SUBPROTOCOLS],  # type: ignore[list-item]
                    open_timeout=self.open_timeout_s,
                    max_size=None,
                    compression=None,
                    proxy=None,
                    close_timeout=_CLOSE_TIMEOUT_S,
                    ping_interval=2.0,  # a dead link (robot out of Wi-Fi range) is an
                    ping_timeout=3.0,  # outage within ~5 s, not websockets' default 40 s
                ) as ws:
                    self.items.put(Connected(time.monotonic(), str(ws.subprotocol)))
                    self._session(ws)
                    if self._stop.is_set():
                        return
                    reason = "closed by the server"
            except InvalidURI as err:
                self.items.put(Disconnected(time.monotonic(), f"invalid URL: {err}"))
                return
            except (OSError, TimeoutError, WebSocketException) as err:
                reason = str(err).splitlines()[0] if str(err) else type(err).__name__
            self.items.put(Disconnected(time.monotonic(), reason))
            self._stop.wait(self.retry_s)

    def _session(self, ws: Any) -> None:
        channels: dict[int, Advertised] = {}
        subscribed: dict[str, int] = {}  # topic -> subscription id
        sub_topic: dict[int, str] = {}
        next_sub = 1

        def subscribe() -> None:
            nonlocal next_sub
            with self._lock:
                want = set(self._want)
            subs = []
            for ch in channels.values():
                if ch.topic in want and ch.topic not in subscribed:
                    subs.append({"id": next_sub, "channelId": ch.id})
                    subscribed[ch.topic] = next_sub
                    sub_topic[next_sub] = ch.topic
                    next_sub += 1
            if subs:
                ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

        put = self.items.put
        while not self._stop.is_set():
            if self._want_changed.is_set():
                self._want_changed.clear()
                subscribe()
            try:
                msg = ws.recv(timeout=0.05)
            except TimeoutError:
                continue
            if isinstance(msg, bytes):
                if len(msg) >= _HEADER.size and msg[0] == _MESSAGE_DATA:
                    _, sub_id, log_ns = _HEADER.unpack_from(msg)
                    topic = sub_topic.get(sub_id)
                    if topic is not None:
                        put(Arrival(topic, int(log_ns), msg[_HEADER.size :], time.monotonic()))
                continue
            try:
                doc = json.loads(msg)
            except ValueError:
                continue
            op = doc.get("op")
            if op == "advertise":
                for c in doc.get("channels", []):
                    try:
                        ch = Advertised(
                            int(c["id"]),
                            str(c["topic"]),
                            str(c["encoding"]),
                            str(c.get("schemaName", "")),
                            str(c.get("schema", "")),
                            str(c.get("schemaEncoding", "")),
                        )
                    except (KeyError, TypeError, ValueError):
                        continue
                    channels[ch.id] = ch
                    put(ch)
                subscribe()
            elif op == "unadvertise":
                for cid in doc.get("channelIds", []):
                    gone = channels.pop(cid, None)
                    if gone is not None and gone.topic in subscribed:
                        sub_topic.pop(subscribed.pop(gone.topic), None)
            elif op == "status":
                put(ServerStatus(int(doc.get("level", 0)), str(doc.get("message", ""))))


# ---------------------------------------------------------------------------------------------
# Schemas


def parse_schema(ch: Advertised) -> dict[str, Any]:
    """rosbags type definitions of an advertised channel; raises ValueError with the reason."""
    from rosbags.typesys import TypesysError, get_types_from_idl, get_types_from_msg

    want = SCHEMA_ENCODINGS.get(ch.schema_encoding)
    if want is None:
        raise ValueError(f"schema encoding {ch.schema_encoding!r} is not a ROS schema")
    if ch.encoding != want:
        raise ValueError(f"message encoding {ch.encoding!r} does not go with {ch.schema_encoding}")
    if not ch.schema.strip():
        raise ValueError("empty schema")
    msgtype = normalize_msgtype(ch.schema_name)
    try:
        if ch.schema_encoding != "ros2idl":
            return dict(get_types_from_msg(ch.schema, msgtype))
        sep = "=" * 80 + "\n"
        types: dict[str, Any] = {}
        if ch.schema.startswith(f"{sep}IDL: "):
            for part in ch.schema.split(sep)[1:]:
                if part.startswith("IDL: "):
                    types.update(get_types_from_idl(part.split("\n", 1)[1]))
        else:
            types.update(get_types_from_idl(ch.schema))
        return types
    except (TypesysError, ValueError, KeyError, IndexError) as err:
        text = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ValueError(f"schema does not parse: {text}") from err


# ---------------------------------------------------------------------------------------------
# The Source


@dataclass
class Outage:
    """One lost connection: when (monotonic s), how long (s), newest receive time before it."""

    down_wall_s: float
    reason: str
    last_log_ns: int | None
    duration_s: float | None = None
    """None while still down."""


@dataclass
class Stall:
    """A mapped topic silent for longer than the stall wait (times in monotonic s)."""

    topic: str
    since_wall_s: float
    last_log_ns: int | None
    duration_s: float | None = None
    """Silence from the last message to the next one, s (None if it never resumed)."""


@dataclass
class _TopicBuf:
    decoder: TopicDecoder
    log_ns: list[int] = field(default_factory=list)
    data: list[bytes] = field(default_factory=list)
    wall_s: list[float] = field(default_factory=list)


class FoxgloveSource:
    """Messages from a Foxglove WebSocket server, mapped by a profile (a live Source).

    Build with :func:`open_foxglove`. :meth:`chunks` runs until :meth:`stop` is called, the
    ``duration_s`` (wall clock from the first :meth:`chunks` call) has passed, or (when
    ``until`` is given) ``until()`` returns True; it may be iterated once.
    ``on_message(topic, log_ns, data)`` sees every received message of a subscribed topic
    (the recorder); ``on_event(text)`` every live event line (stall, outage, resumption,
    the mounting warning). The first IMU messages in ``pending`` decide the orientation
    (see the module docstring); ``imu_rate_hz`` (Hz) is the filter's rate when fewer than two
    of them arrived within the ``peek_s`` (s) :func:`open_foxglove` waited for them.
    """

    def __init__(
        self,
        client: FoxgloveClient,
        channels: dict[str, Advertised],
        typestore: Any,
        mapping: ProfileMatch,
        *,
        unreadable: dict[str, str],
        pending: list[Arrival],
        first_msgs: dict[str, Any],
        flush_s: float = 0.1,
        stall_s: float = 1.0,
        history_s: float = 60.0,
        imu_rate_hz: float | None = None,
        peek_s: float = 3.0,
    ) -> None:
        self.client = client
        self.url = client.url
        self.name = client.url
        self.channels = channels
        self.typestore = typestore
        self.mapping = mapping
        self.profile_name = mapping.profile.name
        self.unreadable = dict(unreadable)
        """Topics left out: ``{topic: reason}`` (unknown or unparseable schema)."""
        self.flush_s = flush_s
        self.stall_s = stall_s
        self.history_ns = int(history_s * 1e9)
        self.release_lag_ns = 1_000_000_000
        """The engine's ``max_lag_ns``: an all-quiet heartbeat promises the newest receive
        time plus this, so that the engine releases every row it holds (and no more)."""
        self.duration_s: float | None = None
        self.until: Callable[[], bool] | None = None
        self.on_message: Callable[[str, int, bytes], None] | None = None
        self.on_event: Callable[[str], None] | None = None
        self.truth: list[TruthEvent] = []
        self.outages: list[Outage] = []
        self.stalls: list[Stall] = []
        self.server_status: list[str] = []
        self.connections = 1
        self._pending = pending
        self._stop = threading.Event()
        self._consumed = False
        self._warnings: list[str] = [
            f"{t}: not decodable, left out ({why})" for t, why in sorted(unreadable.items())
        ]
        self._stats: dict[str, TopicStats] = {}
        self._bufs: dict[str, _TopicBuf] = {}
        available: dict[Group, list[str]] = {g: [] for g in GROUP_FIELDS}
        topics: dict[Group, list[str]] = {g: [] for g in GROUP_FIELDS}
        derived: dict[Group, list[str]] = {g: [] for g in GROUP_FIELDS}
        for rt in mapping.resolved:
            spec = rt.spec
            ch = channels[rt.topic]
            cdr = ch.encoding == "cdr"
            deser = typestore.deserialize_cdr if cdr else typestore.deserialize_ros1
            st = TopicStats(rt.topic, rt.msgtype, spec.group.value)
            self._stats[rt.topic] = st
            dec = TopicDecoder(rt, mapping.profile, deser, cdr, st, typestore.fielddefs)
            self._bufs[rt.topic] = _TopicBuf(dec)
            sigs = list(spec.signals)
            first = first_msgs.get(rt.topic)
            for rule in spec.unavailable_when:
                if first is not None and _rule_hits(first, rule.path, rule.equals):
                    sigs = [s for s in sigs if s not in rule.signals]
            available[spec.group] += sigs
            topics[spec.group].append(rt.topic)
            if spec.derives_wheel_speed or spec.differentiates_position:
                derived[spec.group] += [s for s in spec.signals if s.startswith("speed_")]
        self._imu = ImuSteps(self.name)
        imu = next((rt for rt in mapping.resolved if rt.spec.group is Group.IMU), None)
        probe = [a for a in pending if imu is not None and a.topic == imu.topic][:PROBE_MESSAGES]
        if self._imu.choose(
            imu,
            available[Group.IMU],
            lambda: _deserialize(probe, channels, typestore),
            lambda: imu_period_s([a.log_ns for a in probe], imu_rate_hz, peek_s),
        ):
            derived[Group.IMU] += QUAT_FIELDS
        self.orientation_source = self._imu.orientation_source
        """Where ``imu.quat_*`` comes from: ``"log"`` (the stream's own), ``"estimated: ..."``
        (with the period used and how it was found), or ``""`` without an IMU."""
        self.available: dict[Group, tuple[str, ...]] = {
            g: tuple(f for f in GROUP_FIELDS[g] if f in available[g]) for g in GROUP_FIELDS
        }
        self.group_topics: dict[Group, tuple[str, ...]] = {
            g: tuple(topics[g]) for g in GROUP_FIELDS
        }
        self.derived: dict[Group, tuple[str, ...]] = {g: tuple(derived[g]) for g in GROUP_FIELDS}
        """Fields computed rather than received (wheel speeds from a body twist, the
        estimated quaternion), as for a log."""
        self.truth_topic = next(
            (t for t in channels if normalize_topic(t) == TRUTH_TOPIC and t not in self._bufs),
            None,
        )
        if self.truth_topic is not None:
            self._stats[self.truth_topic] = TopicStats(self.truth_topic, _STRING_TYPE, "truth")
        self._truth_deser = (
            typestore.deserialize_cdr
            if self.truth_topic and channels[self.truth_topic].encoding == "cdr"
            else typestore.deserialize_ros1
        )
        self._assemblers = {
            g: GroupAssembler(
                g, [b.decoder.cols for b in self._bufs.values() if b.decoder.group is g]
            )
            for g in GROUP_FIELDS
        }
        self._history: dict[Group, deque[tuple[Any, Any]]] = {g: deque() for g in GROUP_FIELDS}
        self._last_arrival: dict[str, float] = {}
        self._stalled: dict[str, Stall] = {}
        self._max_log_ns: int | None = None
        self._released_all = False
        self._wall0 = time.monotonic()

    # -- what the app needs ---------------------------------------------------------------

    @property
    def subscribed(self) -> tuple[str, ...]:
        """Topics this source subscribes to (mapped topics, then the truth topic)."""
        return (*self._bufs, *([self.truth_topic] if self.truth_topic else []))

    def set_mount(self, mount: Mount | None) -> None:
        """Rotate every IMU row into the body frame with ``mount`` (from ``mower.toml``
        ``[imu_mount]``, see :func:`~mowerwatch.sources.mounting.apply_config_mount`), as a
        log source does; call before :meth:`chunks`."""
        self._imu.mount = mount

    def stop(self) -> None:
        """Ask :meth:`chunks` to finish (thread- and signal-safe); it flushes and returns."""
        self._stop.set()

    @property
    def stop_requested(self) -> bool:
        """True once :meth:`stop` has been called."""
        return self._stop.is_set()

    def arrival_s(self, t_ns: int) -> float | None:
        """Arrival (monotonic s) of the latest-arriving row with sample time <= ``t_ns``
        among the newest row of each group at or before it; None if none is kept."""
        best: float | None = None
        for hist in self._history.values():
            for t, wall in reversed(hist):
                i = int(np.searchsorted(t, t_ns, side="right")) - 1
                if i >= 0:
                    w = float(wall[i])
                    best = w if best is None else max(best, w)
                    break
        return best

    # -- Source protocol --------------------------------------------------------------------

    def topic_stats(self) -> list[TopicStats]:
        """Per-topic counters of the subscribed topics, plus the left-out ones (read 0)."""
        out = dict(self._stats)
        for topic in self.unreadable:
            ch = self.channels.get(topic)
            st = TopicStats(topic, normalize_msgtype(ch.schema_name) if ch else "", "")
            st.rejected["unreadable_schema"] = 0
            out.setdefault(topic, st)
        return sorted(out.values(), key=lambda s: s.topic)

    def warnings(self) -> list[str]:
        """Left-out topics and the mounting warning (as a log's); stalls, outages and server
        warnings one line each, or (when :attr:`on_event` showed them as they happened) one
        line counting them."""
        out = list(self._warnings)
        if self.on_event is not None and (self.stalls or self.outages):
            out.append(
                f"{len(self.stalls)} topic stall(s), {len(self.outages)} lost connection(s) "
                f"({sum(o.duration_s or 0.0 for o in self.outages):.1f} s)"
            )
        return out

    @property
    def newest_log_ns(self) -> int | None:
        """Newest receive time seen, ns (None before the first message)."""
        return self._max_log_ns

    def chunks(self) -> Iterator[RawChunk]:
        """Yield decoded rows every ``flush_s`` until stopped (see the class docstring)."""
        if self._consumed:
            raise LiveSourceError(f"{self.name}: chunks() can only be iterated once")
        self._consumed = True
        self._wall0 = time.monotonic()
        for early in self.client.early:  # a lost connection or a server warning at startup
            self._handle(early)
        self.client.early = []
        for arr in self._pending:
            self._take(arr)
        self._pending = []
        try:
            while True:
                done = self._stop.is_set() or (
                    self.duration_s is not None
                    and time.monotonic() - self._wall0 >= self.duration_s
                )
                if not done and self.until is not None:
                    done = self.until()
                deadline = time.monotonic() + self.flush_s
                while not done:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        break
                    try:
                        item = self.client.items.get(timeout=left)
                    except queue.Empty:
                        break
                    self._handle(item)
                if done:  # take what has already arrived, then finish
                    while True:
                        try:
                            self._handle(self.client.items.get_nowait())
                        except queue.Empty:
                            break
                yielded = False
                for chunk in self._flush():
                    yielded = True
                    yield chunk
                if done:
                    yield from self._finish()
                    break
                self._check_stalls()
                if not yielded:
                    yield self._heartbeat()
        finally:
            self.client.close()
            now = time.monotonic()
            for o in self.outages:
                if o.duration_s is None:
                    o.duration_s = now - o.down_wall_s

    # -- internals ------------------------------------------------------------------------------

    def _event(self, text: str) -> None:
        if self.on_event is not None:
            self.on_event(text)
        else:
            self._warnings.append(text)

    def _handle(self, item: Item) -> None:
        if isinstance(item, Arrival):
            self._take(item)
        elif isinstance(item, Disconnected):
            if not self.outages or self.outages[-1].duration_s is not None:
                self.outages.append(Outage(item.wall_s, item.reason, self._max_log_ns))
                self._event(
                    f"connection to {self.url} lost ({item.reason}) after log time "
                    f"{_fmt_ns(self._max_log_ns)}; reconnecting"
                )
        elif isinstance(item, Connected):
            if self.outages and self.outages[-1].duration_s is None:
                o = self.outages[-1]
                o.duration_s = item.wall_s - o.down_wall_s
                self.connections += 1
                self._event(f"reconnected to {self.url} after {o.duration_s:.1f} s")
        elif isinstance(item, ServerStatus) and item.level >= 1:
            self._event(f"server: {item.message}")

    def _take(self, arr: Arrival) -> None:
        if self.on_message is not None:
            self.on_message(arr.topic, arr.log_ns, arr.data)
        if self._max_log_ns is None or arr.log_ns > self._max_log_ns:
            self._max_log_ns = arr.log_ns
        self._released_all = False
        stall = self._stalled.pop(arr.topic, None)
        if stall is not None:
            stall.duration_s = arr.wall_s - self._last_arrival.get(arr.topic, stall.since_wall_s)
            self._event(f"{arr.topic} resumed after {stall.duration_s:.1f} s of silence")
        self._last_arrival[arr.topic] = arr.wall_s
        buf = self._bufs.get(arr.topic)
        if buf is not None:
            buf.log_ns.append(arr.log_ns)
            buf.data.append(arr.data)
            buf.wall_s.append(arr.wall_s)
        elif arr.topic == self.truth_topic:
            self._read_truth(arr.data)

    def _read_truth(self, data: bytes) -> None:
        st = self._stats[str(self.truth_topic)]
        st.read += 1
        try:
            msg: Any = self._truth_deser(data, _STRING_TYPE)
            event = TruthEvent.from_dict(json.loads(msg.data))
        except Exception:  # one bad truth message is counted, not fatal
            st.rejected["bad_truth"] += 1
            return
        st.decoded += 1
        self.truth = sorted([*self.truth, event], key=lambda e: (e.start_ns, e.end_ns, e.kind))

    def _flush(self) -> Iterator[RawChunk]:
        blocks: dict[Group, list[Any]] = {g: [] for g in GROUP_FIELDS}
        wall_by_log: dict[int, float] = {}
        for buf in self._bufs.values():
            if buf.data:
                blocks[buf.decoder.group].append(buf.decoder.decode(buf.log_ns, buf.data))
                wall_by_log.update(zip(buf.log_ns, buf.wall_s, strict=True))
                buf.log_ns, buf.data, buf.wall_s = [], [], []
        out: list[RawChunk] = []
        for group in (Group.CMD, Group.WHEELS, Group.IMU):
            if not blocks[group]:
                continue
            rows = self._assemblers[group].assemble(blocks[group])
            if rows is None:
                continue
            t_ns, log_ns, values = rows
            if group is Group.IMU:
                self._imu_rows(values)
            walls = np.array([wall_by_log[int(x)] for x in log_ns], dtype=np.float64)
            self._remember(group, t_ns, walls)
            # header-clock jumps the decoders re-anchored, counted as for a log
            jumps = clock_jumps_of(blocks[group])
            out.append(RawChunk(group, t_ns, log_ns, values, clock_jumps_ns=jumps))
        if out and self._max_log_ns is not None:
            out[-1] = replace(out[-1], read_upto_ns=self._max_log_ns + 1)
        yield from out

    def _finish(self) -> Iterator[RawChunk]:
        """At the end of the stream, the rows still waiting for their paired topic (e.g. one
        ESC's status without the other's), as a log's last ones are given, so that no
        decoded message is lost; their arrival is taken as now (monotonic s)."""
        for group in (Group.CMD, Group.WHEELS, Group.IMU):
            rows = self._assemblers[group].finish()
            if rows is None:
                continue
            t_ns, log_ns, values = rows
            if group is Group.IMU:
                self._imu_rows(values)
            self._remember(group, t_ns, np.full(t_ns.shape[0], time.monotonic()))
            upto = None if self._max_log_ns is None else self._max_log_ns + 1
            yield RawChunk(group, t_ns, log_ns, values, upto)

    def _imu_rows(self, values: F64Array) -> None:
        """Mounting rotation, estimated attitude, mounting check, as for a log
        (:meth:`ImuSteps.apply <mowerwatch.sources.attitude.ImuSteps.apply>`); the mounting
        warning is kept for :meth:`warnings` and shown at once through :attr:`on_event`."""
        warning = self._imu.apply(values)
        if warning:
            self._warnings.append(warning)
            if self.on_event is not None:
                self.on_event(warning)

    def _remember(self, group: Group, t_ns: Any, walls: F64Array) -> None:
        hist = self._history[group]
        hist.append((t_ns, walls))
        newest = int(t_ns[-1])
        while len(hist) > 1 and int(hist[0][0][-1]) < newest - self.history_ns:
            hist.popleft()

    def _heartbeat(self) -> RawChunk:
        """An empty chunk; once every mapped topic is stalled, it promises all data so far."""
        empty = GROUP_FIELDS[Group.IMU]
        upto: int | None = None
        quiet = self._bufs and all(t in self._stalled for t in self._bufs)
        if quiet and not self._released_all and self._max_log_ns is not None:
            # the engine releases up to read_upto - max_lag: promise far enough ahead
            upto = self._max_log_ns + 1 + self.release_lag_ns
            self._released_all = True
        return RawChunk(
            Group.IMU,
            np.empty(0, dtype=np.int64),
            np.empty(0, dtype=np.int64),
            np.empty((0, len(empty))),
            upto,
        )

    def _check_stalls(self) -> None:
        now = time.monotonic()
        for topic in self._bufs:
            if topic in self._stalled:
                continue
            last = self._last_arrival.get(topic)
            since = last if last is not None else self._wall0
            if now - since > self.stall_s:
                stall = Stall(topic, since, self._max_log_ns)
                self._stalled[topic] = stall
                self.stalls.append(stall)
                what = "no message yet" if last is None else "no message"
                self._event(f"{topic} stalled: {what} for {self.stall_s:.1f} s")


def imu_period_s(
    times_ns: list[int], imu_rate_hz: float | None, peek_s: float
) -> tuple[float, str]:
    """The attitude filter's sample period, s, and how it was found (a clause for
    :attr:`FoxgloveSource.orientation_source`): the median step of the receive times
    ``times_ns`` (ns) of the first IMU messages, as a log's is measured; with fewer than two
    increasing ones (waited for ``peek_s`` s), ``imu_rate_hz`` (the config's, Hz), else the
    simulated reference mower's rate, which the detectors then assume too
    (:data:`~mowerwatch.rates.DEFAULT_RATES_HZ`)."""
    period = median_period_s(times_ns)
    if period is not None:
        return period, f" (median step of the first {len(times_ns)} IMU messages' receive times)"
    few = f"{len(times_ns)} IMU message(s) within {peek_s:g} s are too few to measure it"
    if imu_rate_hz is not None and math.isfinite(imu_rate_hz) and imu_rate_hz > 0:
        return 1.0 / imu_rate_hz, f" (the config's imu_rate_hz: {few})"
    default_hz = DEFAULT_RATES_HZ[Group.IMU]
    return 1.0 / default_hz, f" (the reference mower's rate: {few}, no imu_rate_hz configured)"


def config_imu_rate_hz(config: Mapping[str, Any] | None) -> float | None:
    """The IMU rate a ``mower.toml`` mapping states, Hz: the first detector table's
    ``imu_rate_hz`` setting, else the first ``fit_imu_rate_hz`` its calibration recorded;
    None when there is neither (a live stream's period then comes from the default)."""
    from mowerwatch.config import RESERVED_TABLES

    tables = [
        t
        for name, t in (config or {}).items()
        if name not in RESERVED_TABLES and isinstance(t, Mapping)
    ]
    for key in ("imu_rate_hz", "fit_imu_rate_hz"):
        for table in tables:
            v = table.get(key)
            if (
                isinstance(v, (int, float))
                and not isinstance(v, bool)
                and math.isfinite(v)
                and v > 0
            ):
                return float(v)
    return None


def _message(arr: Arrival, channels: dict[str, Advertised], typestore: Any) -> Any | None:
    """One arrival deserialized by its channel's schema; None when it does not decode (the
    decoder counts it when it is read)."""
    ch = channels[arr.topic]
    deser = typestore.deserialize_cdr if ch.encoding == "cdr" else typestore.deserialize_ros1
    try:
        return deser(arr.data, normalize_msgtype(ch.schema_name))
    except Exception:  # a damaged message
        return None


def _deserialize(
    arrivals: list[Arrival], channels: dict[str, Advertised], typestore: Any
) -> list[Any]:
    """Messages as they arrived, deserialized (undecodable ones left out)."""
    msgs = (_message(arr, channels, typestore) for arr in arrivals)
    return [m for m in msgs if m is not None]


def _fmt_ns(t_ns: int | None) -> str:
    return "(none yet)" if t_ns is None else f"{t_ns * 1e-9:.3f} s"


def _rule_hits(msg: Any, path: str, equals: float) -> bool:
    try:
        return bool(compile_getter(FieldMap("_", path))(msg) == equals)
    except Exception:  # the rule's field is absent: it cannot hit
        return False


# ---------------------------------------------------------------------------------------------
# Opening


def _drain_until(
    client: FoxgloveClient,
    pending: list[Arrival],
    channels: dict[str, Advertised],
    stop: Callable[[], bool],
    timeout_s: float,
) -> None:
    """Take items until ``stop()`` or the timeout; keep arrivals (in ``pending``),
    advertisements (in ``channels``) and the rest (in ``client.early``, for the source)."""
    deadline = time.monotonic() + timeout_s
    while not stop():
        left = deadline - time.monotonic()
        if left <= 0:
            break
        try:
            item = client.items.get(timeout=min(left, 0.05))
        except queue.Empty:
            continue
        if isinstance(item, Arrival):
            pending.append(item)
        elif isinstance(item, Advertised):
            channels[item.topic] = item
        else:
            client.early.append(item)


def open_foxglove(
    url: str,
    profile: str | Profile | None = None,
    *,
    open_timeout_s: float = 5.0,
    discover_s: float = 0.3,
    peek_s: float = 3.0,
    flush_s: float = 0.1,
    stall_s: float = 1.0,
    retry_s: float = 0.5,
    wait_s: float = 0.0,
    imu_rate_hz: float | None = None,
) -> FoxgloveSource:
    """Connect to a Foxglove WebSocket server and bind a profile to what it advertises.

    Waits for the connection (``open_timeout_s``) and the advertisements (until none came for
    ``discover_s``), parses the schemas, chooses the profile (explicit, first fitting
    built-in, else auto-detection from the first JointState messages), subscribes, and waits
    up to ``peek_s`` (s) for the first message of topics whose availability rules need one
    and for the first :data:`~mowerwatch.sources.attitude.PROBE_MESSAGES` IMU messages (to
    judge the orientation and measure the rate, as a log's first messages are read).
    ``wait_s``: while the profile does not fit (topics not advertised yet), keep taking
    advertisements for up to this long. ``imu_rate_hz``: the IMU rate (Hz, e.g.
    :func:`config_imu_rate_hz` of the config) for the attitude filter when too few IMU
    messages arrive to measure it. Raises LiveSourceError / ProfileError (one line).
    """
    if not url.startswith(("ws://", "wss://")):
        raise LiveSourceError(f"{url!r} is not a WebSocket URL (ws://HOST:PORT)")
    try:
        import websockets  # noqa: F401
    except ModuleNotFoundError as err:
        raise LiveSourceError(
            "watch needs the websockets package: pip install 'mowerwatch[watch]'"
        ) from err
    prof = profile if isinstance(profile, Profile) else get_profile(profile)
    client = FoxgloveClient(url, open_timeout_s=open_timeout_s, retry_s=retry_s)
    client.start()
    try:
        return _bind(
            client, prof, open_timeout_s, discover_s, peek_s, flush_s, stall_s, wait_s, imu_rate_hz
        )
    except BaseException:
        client.close()
        raise


def _peek(
    client: FoxgloveClient,
    topics: set[str],
    pending: list[Arrival],
    channels: dict[str, Advertised],
    store: Any,
    first_msgs: dict[str, Any],
    peek_s: float,
) -> None:
    """Subscribe to ``topics`` and wait up to ``peek_s`` for the first message of each,
    deserialized into ``first_msgs`` (None when it does not decode); arrivals stay pending."""
    client.want(topics)
    missing = set(topics) - set(first_msgs)

    def got_all() -> bool:
        for arr in pending:
            if arr.topic in missing and arr.topic not in first_msgs:
                first_msgs[arr.topic] = _message(arr, channels, store)
        return all(t in first_msgs for t in missing)

    _drain_until(client, pending, channels, got_all, peek_s)


def _fit(
    client: FoxgloveClient,
    prof: Profile | None,
    channels: dict[str, Advertised],
    pending: list[Arrival],
    first_msgs: dict[str, Any],
    peek_s: float,
) -> tuple[Any, dict[str, Advertised], dict[str, str], ProfileMatch]:
    """Parse the advertised schemas and bind the profile: (typestore, readable channels,
    unreadable ``{topic: reason}``, mapping). Raises LiveSourceError / ProfileError."""
    if not channels:
        raise LiveSourceError(f"{client.url} advertises no topics")
    types: dict[str, Any] = {}
    unreadable: dict[str, str] = {}
    for topic, ch in sorted(channels.items()):
        try:
            types.update(parse_schema(ch))
        except ValueError as err:
            unreadable[topic] = str(err)
    from rosbags.typesys import Stores, TypesysError, get_typestore

    store = get_typestore(Stores.EMPTY)
    try:
        store.register(types)
    except TypesysError as err:
        raise LiveSourceError(f"{client.url}: conflicting schemas: {err}") from err
    readable = {t: c for t, c in channels.items() if t not in unreadable}
    topic_types = {t: normalize_msgtype(c.schema_name) for t, c in readable.items()}

    def peek(topics: set[str]) -> None:
        _peek(client, topics, pending, channels, store, first_msgs, peek_s)

    if prof is None:
        prof = builtin_match(topic_types)
    if prof is None:
        joint_topics = {t for t, ty in topic_types.items() if ty == JOINT_STATE_TYPE}
        peek(joint_topics)
        joints = {
            t: list(first_msgs[t].name) for t in joint_topics if first_msgs.get(t) is not None
        }
        prof = auto_profile(topic_types, None, joints)
    return store, readable, unreadable, resolve(prof, topic_types)


def _bind(
    client: FoxgloveClient,
    prof: Profile | None,
    open_timeout_s: float,
    discover_s: float,
    peek_s: float,
    flush_s: float,
    stall_s: float,
    wait_s: float,
    imu_rate_hz: float | None = None,
) -> FoxgloveSource:
    try:
        first = client.items.get(timeout=open_timeout_s + 1.0)
    except queue.Empty:
        raise LiveSourceError(f"cannot connect to {client.url}: no answer") from None
    if isinstance(first, Disconnected):
        raise LiveSourceError(f"cannot connect to {client.url}: {first.reason}")
    channels: dict[str, Advertised] = {}
    pending: list[Arrival] = []
    # advertisements follow serverInfo at once; wait for the first, then until they stop
    _drain_until(client, pending, channels, lambda: bool(channels), open_timeout_s)
    seen = -1
    deadline = time.monotonic() + open_timeout_s
    while channels and seen != len(channels) and time.monotonic() < deadline:
        seen = len(channels)
        _drain_until(client, pending, channels, lambda: False, discover_s)
    first_msgs: dict[str, Any] = {}
    give_up = time.monotonic() + wait_s
    while True:
        try:
            store, readable, unreadable, mapping = _fit(
                client, prof, channels, pending, first_msgs, peek_s
            )
            break
        except (LiveSourceError, ProfileError):
            if time.monotonic() >= give_up:
                raise
            # the robot's nodes may still be starting: take more advertisements, try again
            _drain_until(client, pending, channels, lambda: False, 0.5)
    wanted = {rt.topic for rt in mapping.resolved}
    truth = {t for t in readable if normalize_topic(t) == TRUTH_TOPIC and t not in wanted}
    client.want(wanted | truth)
    deadline = time.monotonic() + peek_s
    rules = {rt.topic for rt in mapping.resolved if rt.spec.unavailable_when}
    if rules:
        _peek(client, rules, pending, channels, store, first_msgs, peek_s)
    imu = next(
        (
            rt.topic
            for rt in mapping.resolved
            if rt.spec.group is Group.IMU and all(f in rt.spec.signals for f in IMU_MOTION_FIELDS)
        ),
        None,
    )
    if imu is not None:  # the first IMU messages, to judge the orientation and the rate
        _await_messages(client, imu, PROBE_MESSAGES, pending, channels, deadline)
    return FoxgloveSource(
        client,
        readable | {t: channels[t] for t in unreadable},
        store,
        mapping,
        unreadable=unreadable,
        pending=pending,
        first_msgs=first_msgs,
        flush_s=flush_s,
        stall_s=stall_s,
        imu_rate_hz=imu_rate_hz,
        peek_s=peek_s,
    )


def _await_messages(
    client: FoxgloveClient,
    topic: str,
    n: int,
    pending: list[Arrival],
    channels: dict[str, Advertised],
    deadline: float,
) -> None:
    """Take items until ``n`` messages of ``topic`` are pending or the monotonic ``deadline``
    (s) has passed."""
    looked = 0  # pending arrivals counted so far
    found = 0  # of them on ``topic``

    def enough() -> bool:
        nonlocal looked, found
        found += sum(1 for arr in pending[looked:] if arr.topic == topic)
        looked = len(pending)
        return found >= n

    _drain_until(client, pending, channels, enough, max(0.0, deadline - time.monotonic()))


__all__ = [
    "SUBPROTOCOLS",
    "Advertised",
    "Arrival",
    "FoxgloveClient",
    "FoxgloveSource",
    "LiveSourceError",
    "Outage",
    "Stall",
    "config_imu_rate_hz",
    "imu_period_s",
    "open_foxglove",
    "parse_schema",
]
