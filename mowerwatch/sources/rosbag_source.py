"""Log files as a :class:`~mowerwatch.sources.base.Source`: ROS1 .bag, ROS2 bag folders
(sqlite3 or mcap storage) and single .mcap files, mapped to signals by a profile.

Reading is streaming: serialized messages of the profile's topics (filtered before any
decoding; other topics are only counted) are buffered per topic and, every ``chunk_messages``
messages, decoded in bulk into one :class:`~mowerwatch.sources.base.RawChunk` per group (the
last chunk of each flush carries ``read_upto_ns``). Memory stays bounded by the chunk size
whatever the log's length (see :mod:`mowerwatch.sources.rawlog` for which reader reads
which format).

Time rule: ``t_ns`` = header stamp when the message has a header and the stamp is non-zero,
else the log (receive) time; ``log_ns`` is always the log time.

Ground truth comes from the topic :data:`~mowerwatch.truth.TRUTH_TOPIC` (std_msgs/String JSON),
else from the sidecar ``<log>.truth.json``.

Time range (``open_log(..., time_range_s=(start, end))``): only messages whose log time lies
in ``[first log time + start, first log time + end)`` are decoded; every other message of a
mapped topic is counted as read and rejected as ``outside_time_range`` (nothing is lost
silently), and only truth events that overlap the range are kept.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterator
from contextlib import suppress
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from mowerwatch.errors import ConfigError, LogReadError, MowerwatchError, ProfileError
from mowerwatch.geometry import QUAT_FIELDS
from mowerwatch.rates import SampleRate
from mowerwatch.signals import GROUP_FIELDS, Group
from mowerwatch.sources.attitude import (
    DEFAULT_PERIOD_S,
    PROBE_MESSAGES,
    ImuSteps,
    median_period_s,
)
from mowerwatch.sources.base import RawChunk, TopicStats
from mowerwatch.sources.decode import GroupAssembler, TopicDecoder, clock_jumps_of
from mowerwatch.sources.mounting import Mount
from mowerwatch.sources.profiles import (
    JOINT_STATE_TYPE,
    Profile,
    ProfileMatch,
    auto_profile,
    builtin_match,
    get_profile,
    normalize_msgtype,
    normalize_topic,
    resolve,
)
from mowerwatch.sources.rawlog import READ_ERRORS, BreakInfo, RawLog, open_raw
from mowerwatch.truth import TRUTH_TOPIC, TruthEvent, load_truth, sidecar_path

CHUNK_MESSAGES = 4096
"""Default number of buffered messages (all topics) after which every group is flushed."""

STRING_TYPE = "std_msgs/msg/String"


def _peek(raw: RawLog, conn_ids: set[int], typestore_deser: Any, msgtype: str) -> Any | None:
    """The first message of some connections, deserialized (None if absent or undecodable)."""
    try:
        for _cid, _log_ns, data in raw.messages(conn_ids):
            return typestore_deser(data, msgtype)
    except Exception:  # a damaged first message: the real read will report it
        return None
    return None


def resolve_profile(
    raw: RawLog, profile: str | Path | Profile | None
) -> tuple[ProfileMatch, dict[str, set[int]]]:
    """Choose and bind a profile for an opened log.

    Explicit name/path: that profile must fit. None/``auto``: the first fitting built-in, else
    auto-detection. Returns the mapping and ``{topic: connection ids}``.
    """
    topic_conns: dict[str, set[int]] = {}
    topic_types: dict[str, str] = {}
    counts: Counter[str] = Counter()
    for c in raw.connections:
        topic_conns.setdefault(c.topic, set()).add(c.id)
        topic_types.setdefault(c.topic, normalize_msgtype(c.msgtype))
        counts[c.topic] += c.count
    prof = profile if isinstance(profile, Profile) else get_profile(profile)
    if prof is None:
        prof = builtin_match(topic_types)
    if prof is None:
        deser = raw.typestore.deserialize_cdr if raw.cdr else raw.typestore.deserialize_ros1
        joints: dict[str, list[str]] = {}
        lengths: dict[str, dict[str, int]] = {}
        for topic, ty in topic_types.items():
            if ty == JOINT_STATE_TYPE:
                msg = _peek(raw, topic_conns[topic], deser, ty)
                if msg is not None:
                    joints[topic] = list(msg.name)
                    lengths[topic] = {
                        k: len(getattr(msg, k, ())) for k in ("position", "velocity", "effort")
                    }
        prof = auto_profile(topic_types, counts, joints, lengths)
    return resolve(prof, topic_types), topic_conns


@dataclass
class LogSource:
    """A log file read through a profile (implements the Source protocol).

    Build with :func:`open_log`. ``chunks()`` may be iterated once.
    """

    path: Path
    raw: RawLog
    mapping: ProfileMatch
    topic_conns: dict[str, set[int]]
    salvage: bool = False
    chunk_messages: int = CHUNK_MESSAGES
    name: str = ""
    profile_name: str = ""
    available: dict[Group, tuple[str, ...]] = field(default_factory=dict)
    group_topics: dict[Group, tuple[str, ...]] = field(default_factory=dict)
    derived: dict[Group, tuple[str, ...]] = field(default_factory=dict)
    """Fields computed rather than measured (wheel speeds from a body twist)."""
    truth: list[TruthEvent] = field(default_factory=list)
    orientation_source: str = ""
    """Where ``imu.quat_*`` comes from: ``"log"``, ``"estimated: ..."`` (see
    :mod:`mowerwatch.sources.attitude`), or ``""`` when the log has no IMU."""
    _stats: dict[str, TopicStats] = field(default_factory=dict)
    _warnings: list[str] = field(default_factory=list)
    _consumed: bool = False
    _rates: dict[Group, SampleRate] | None = None
    window_ns: tuple[int, int] | None = None
    """Log-time range ``[lo, hi)`` read, ns (None: the whole log); see :func:`open_log`."""
    _outside: Counter[str] = field(default_factory=Counter)

    def __post_init__(self) -> None:
        self.name = self.path.name
        self.profile_name = self.mapping.profile.name
        deser = (
            self.raw.typestore.deserialize_cdr
            if self.raw.cdr
            else self.raw.typestore.deserialize_ros1
        )
        self._deser = deser
        self._decoders: dict[int, TopicDecoder] = {}
        self._topic_decoders: list[TopicDecoder] = []
        available: dict[Group, list[str]] = {g: [] for g in GROUP_FIELDS}
        topics: dict[Group, list[str]] = {g: [] for g in GROUP_FIELDS}
        derived: dict[Group, list[str]] = {g: [] for g in GROUP_FIELDS}
        for rt in self.mapping.resolved:
            spec = rt.spec
            st = TopicStats(rt.topic, rt.msgtype, spec.group.value)
            self._stats[rt.topic] = st
            dec = TopicDecoder(
                rt, self.mapping.profile, deser, self.raw.cdr, st, self.raw.typestore.fielddefs
            )
            self._topic_decoders.append(dec)
            for cid in self.topic_conns[rt.topic]:
                self._decoders[cid] = dec
            sigs = list(spec.signals)
            if spec.unavailable_when:
                first = _peek(self.raw, self.topic_conns[rt.topic], deser, rt.msgtype)
                for rule in spec.unavailable_when:
                    if first is not None and _rule_hits(first, rule.path, rule.equals):
                        sigs = [s for s in sigs if s not in rule.signals]
            available[spec.group] += sigs
            topics[spec.group].append(rt.topic)
            if spec.derives_wheel_speed or spec.differentiates_position:
                derived[spec.group] += [s for s in spec.signals if s.startswith("speed_")]
        order = GROUP_FIELDS
        self._imu = ImuSteps(self.name)
        self._attitude_rule(available, derived)
        self.available = {g: tuple(f for f in order[g] if f in available[g]) for g in order}
        self.group_topics = {g: tuple(topics[g]) for g in order}
        self.derived = {g: tuple(derived[g]) for g in order}
        self._truth_conns: set[int] = set()
        for topic, conns in self.topic_conns.items():
            if normalize_topic(topic) == TRUTH_TOPIC and topic not in self._stats:
                self._truth_conns |= conns
                msgtype = next(c.msgtype for c in self.raw.connections if c.id in conns)
                self._stats[topic] = TopicStats(topic, normalize_msgtype(msgtype), "truth")
                self._truth_topic = topic
        for c in self.raw.connections:
            if c.topic not in self._stats:
                self._stats[c.topic] = TopicStats(c.topic, normalize_msgtype(c.msgtype), "")
            st = self._stats[c.topic]
            if st.group == "":
                st.read += c.count
                st.rejected["not_mapped"] += c.count

    def _attitude_rule(
        self, available: dict[Group, list[str]], derived: dict[Group, list[str]]
    ) -> None:
        """Decide where the orientation comes from (:meth:`ImuSteps.choose
        <mowerwatch.sources.attitude.ImuSteps.choose>`, as a live stream does) and set up the
        estimator when the log has no usable one, at the period :func:`_imu_period_s`."""
        imu = next((rt for rt in self.mapping.resolved if rt.spec.group is Group.IMU), None)
        conns = self.topic_conns[imu.topic] if imu is not None else set()
        msgtype = imu.msgtype if imu is not None else ""
        if self._imu.choose(
            imu,
            available[Group.IMU],
            lambda: _peek_many(self.raw, conns, self._deser, msgtype),
            lambda: (_imu_period_s(self.raw, conns), ""),
        ):
            derived[Group.IMU] += QUAT_FIELDS
        self.orientation_source = self._imu.orientation_source

    @property
    def time_range_ns(self) -> tuple[int, int] | None:
        """First and last log time of the file, ns (for progress display), or None if empty."""
        if self.raw.end_ns <= self.raw.start_ns:
            return None
        return (int(self.raw.start_ns), int(self.raw.end_ns))

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages per topic as the log's index states them (every topic, mapped or not)."""
        counts: dict[str, int] = {}
        for c in self.raw.connections:
            counts[c.topic] = counts.get(c.topic, 0) + int(c.count)
        return counts

    def sample_rates(self) -> dict[Group, SampleRate]:
        """Each group's sample rate measured from the log (rule in :mod:`mowerwatch.rates`),
        computed once (call before :meth:`chunks`); groups without messages are left out."""
        if self._rates is None:
            from mowerwatch.sources.sample_rates import measured_rates

            conns = {
                g: set().union(*(self.topic_conns[t] for t in topics))
                for g, topics in self.group_topics.items()
                if topics
            }
            self._rates = measured_rates(self.raw, conns)
        return dict(self._rates)

    # -- Source protocol ----------------------------------------------------------------------

    def topic_stats(self) -> list[TopicStats]:
        """Per-topic counters (mapped topics complete after chunks() is exhausted; unmapped
        topics are counted from the log's index as ``rejected['not_mapped']``)."""
        return sorted(self._stats.values(), key=lambda s: s.topic)

    def warnings(self) -> list[str]:
        """One-line damage notes (salvage reads)."""
        return list(self._warnings)

    def chunks(self) -> Iterator[RawChunk]:
        """Yield RawChunks, every ``chunk_messages`` messages one per non-empty group."""
        if self._consumed:
            raise MowerwatchError(f"{self.name}: chunks() can only be iterated once")
        self._consumed = True
        # hot loop: per message two list appends, keyed on the identity of the connection
        # object the reader yields (no per-message lookups beyond one dict access each)
        key = {cid: id(self.raw.conn_object(cid)) for cid in (*self._decoders, *self._truth_conns)}
        lap: dict[int, Any] = {}
        dap: dict[int, Any] = {}
        bufs: list[tuple[TopicDecoder, list[int], list[bytes]]] = []
        for dec in self._topic_decoders:
            lst_l: list[int] = []
            lst_d: list[bytes] = []
            bufs.append((dec, lst_l, lst_d))
            for cid, d in self._decoders.items():
                if d is dec:
                    lap[key[cid]], dap[key[cid]] = lst_l.append, lst_d.append
        truth_raw: list[bytes] = []
        for cid in self._truth_conns:
            lap[key[cid]] = _drop
            dap[key[cid]] = truth_raw.append
        assemblers = {
            g: GroupAssembler(g, [d.cols for d in self._topic_decoders if d.group is g])
            for g in GROUP_FIELDS
        }
        wanted = set(self._decoders) | self._truth_conns
        limit = self.chunk_messages
        pending = 0
        count = 0
        conn: Any = None
        log_ns = 0
        it = self.raw.messages(wanted)
        if self.window_ns is not None:
            truth_keys = {id(self.raw.conn_object(cid)) for cid in self._truth_conns}
            it = self._in_window(it, self.window_ns, truth_keys)
        try:
            try:
                for conn, log_ns, data in it:
                    k = id(conn)
                    lap[k](log_ns)
                    dap[k](data)
                    pending += 1
                    if pending >= limit:
                        count += pending
                        pending = 0
                        yield from self._flush(bufs, assemblers, log_ns)
            except READ_ERRORS as err:
                brk = BreakInfo(
                    str(err).splitlines()[0] if str(err) else type(err).__name__,
                    None,
                    count + pending,
                    getattr(conn, "topic", ""),
                    log_ns,
                )
                if not self.salvage:
                    raise LogReadError(
                        f"{self.path} is corrupt: {brk.describe()}; "
                        "use --salvage to replay what is readable"
                    ) from err
                self._warnings.append(f"{self.name}: stopped reading, {brk.describe()}")
            if self.raw.damage is not None:
                self._warnings.append(
                    f"{self.name}: damaged log, replayed the readable part: "
                    f"{self.raw.damage.describe()}"
                )
            yield from self._flush(bufs, assemblers, log_ns + 1)
            for group, assembler in assemblers.items():
                rows = assembler.finish()  # a row still waiting for its paired topic
                if rows is not None:
                    yield RawChunk(group, *rows, read_upto_ns=log_ns + 1)
            self._read_truth(truth_raw)
            for topic, n in self._outside.items():
                self._stats[topic].read += n
                self._stats[topic].rejected["outside_time_range"] += n
            self._account_for_index()
        finally:
            self.raw.close()

    # -- internals ----------------------------------------------------------------------------

    def _in_window(
        self, it: Iterator[tuple[Any, int, bytes]], window: tuple[int, int], truth_keys: set[int]
    ) -> Iterator[tuple[Any, int, bytes]]:
        """The messages of ``it`` with log time in ``window`` (truth messages always); the
        others are counted per topic in ``_outside``."""
        lo, hi = window
        outside = self._outside
        for item in it:
            conn, log_ns, _data = item
            if lo <= log_ns < hi or id(conn) in truth_keys:
                yield item
            else:
                outside[conn.topic] += 1

    def _account_for_index(self) -> None:
        """Compare what was read per topic with what the log's own index promised.

        A reader can lose messages without raising (rosbags' MCAP chunk reader drops records
        of an unknown channel or out-of-range time and stops a chunk at garbage; a damaged
        ROS1 record can be skipped). Every promised message that did not arrive is counted
        as read and rejected as ``lost_in_chunk``, with a warning, so that nothing is lost
        silently. More messages than promised (a stale index) is a warning only.
        """
        promised = self.message_counts
        for topic, st in self._stats.items():
            if st.group == "":  # unmapped: counted from the index itself
                continue
            want = promised.get(topic, 0)
            if st.read < want:
                lost = want - st.read
                st.read += lost
                st.rejected["lost_in_chunk"] += lost
                self._warnings.append(
                    f"{self.name}: {topic}: the log's index lists {want} messages but only "
                    f"{want - lost} could be read; {lost} counted as rejected (lost_in_chunk)"
                )
            elif st.read > want and not self.salvage:
                self._warnings.append(
                    f"{self.name}: {topic}: {st.read} messages read, more than the {want} "
                    "the log's index lists (a stale index)"
                )

    def _flush(
        self,
        bufs: list[tuple[TopicDecoder, list[int], list[bytes]]],
        assemblers: dict[Group, GroupAssembler],
        upto_ns: int,
    ) -> Iterator[RawChunk]:
        """Decode every buffer; one chunk per non-empty group, the last one carrying the
        promise ``read_upto_ns`` (every message with log time < ``upto_ns`` has been read)."""
        blocks: dict[Group, list[Any]] = {g: [] for g in GROUP_FIELDS}
        for dec, lst_l, lst_d in bufs:
            if lst_d:
                blocks[dec.group].append(dec.decode(lst_l, lst_d))
                lst_l.clear()
                lst_d.clear()
        out: list[RawChunk] = []
        for group in (Group.CMD, Group.WHEELS, Group.IMU):
            if not blocks[group]:
                continue
            rows = assemblers[group].assemble(blocks[group])
            if rows is not None:
                t_ns, log_ns, values = rows
                if group is Group.IMU:
                    self._imu_rows(values)
                jumps = clock_jumps_of(blocks[group])
                out.append(RawChunk(group, t_ns, log_ns, values, clock_jumps_ns=jumps))
        if out:
            out[-1] = replace(out[-1], read_upto_ns=upto_ns)
        yield from out

    def set_mount(self, mount: Mount | None) -> None:
        """Rotate every IMU row into the body frame with ``mount`` (from ``mower.toml``
        ``[imu_mount]``, see :mod:`mowerwatch.sources.mounting`); call before :meth:`chunks`."""
        self._imu.mount = mount

    def _imu_rows(self, values: Any) -> None:
        """Mounting rotation, estimated attitude (when the log has none), mounting check
        (:meth:`ImuSteps.apply <mowerwatch.sources.attitude.ImuSteps.apply>`)."""
        warning = self._imu.apply(values)
        if warning:
            self._warnings.append(warning)

    def _read_truth(self, raws: list[bytes]) -> None:
        events: list[TruthEvent] = []
        if self._truth_conns:
            st = self._stats[self._truth_topic]
            for data in raws:
                st.read += 1
                try:
                    msg: Any = self._deser(data, STRING_TYPE)
                    events.append(TruthEvent.from_dict(json.loads(msg.data)))
                except Exception:  # one bad truth message is counted, not fatal
                    st.rejected["bad_truth"] += 1
                    continue
                st.decoded += 1
        else:
            side = sidecar_path(self.path)
            if side.exists():
                events = load_truth(side)
        if self.window_ns is not None:
            lo, hi = self.window_ns
            events = [e for e in events if e.end_ns >= lo and e.start_ns < hi]
        self.truth = sorted(events, key=lambda e: (e.start_ns, e.end_ns, e.kind))


def _imu_period_s(raw: RawLog, conn_ids: set[int], n: int = PROBE_MESSAGES) -> float:
    """The IMU's sample period for the attitude filter, s: the median log-time step of the
    topic's first ``n`` messages (read before replay, so it does not depend on chunking);
    :data:`~mowerwatch.sources.attitude.DEFAULT_PERIOD_S` when fewer than two are readable."""
    times: list[int] = []
    with suppress(Exception):  # damage: the real read will report it
        for _cid, log_ns, _data in raw.messages(conn_ids):
            times.append(int(log_ns))
            if len(times) >= n:
                break
    period = median_period_s(times)
    return DEFAULT_PERIOD_S if period is None else period


def _peek_many(
    raw: RawLog, conn_ids: set[int], deser: Any, msgtype: str, n: int = PROBE_MESSAGES
) -> list[Any]:
    """The first ``n`` messages of some connections, deserialized (undecodable ones left out;
    fewer when the log is shorter or damaged)."""
    out: list[Any] = []
    with suppress(Exception):  # damage: the real read will report it
        for _cid, _log_ns, data in raw.messages(conn_ids):
            with suppress(Exception):  # undecodable: the real read counts it as decode_error
                out.append(deser(data, msgtype))
            if len(out) >= n:
                break
    return out


def _drop(_: int) -> None:
    """Discard (truth messages need no log time)."""


def _rule_hits(msg: Any, path: str, equals: float) -> bool:
    from mowerwatch.sources.decode import compile_getter
    from mowerwatch.sources.profiles import FieldMap

    try:
        return bool(compile_getter(FieldMap("_", path))(msg) == equals)
    except Exception:  # the rule's field is absent: it cannot hit
        return False


def open_log(
    path: Path,
    profile: str | Path | Profile | None = None,
    *,
    salvage: bool = False,
    chunk_messages: int = CHUNK_MESSAGES,
    time_range_s: tuple[float | None, float | None] | None = None,
) -> LogSource:
    """Open a log file as a Source.

    ``profile``: a built-in name (``default``, ``openmower``, ``auto``), a TOML file, a Profile,
    or None (first fitting built-in, else auto-detection). ``salvage``: replay the readable
    part of a truncated/corrupt log and report the damage in ``warnings()`` instead of failing.
    ``time_range_s``: ``(start, end)`` in seconds after the log's first message (either None:
    open-ended), read only that part (see the module docstring).
    Raises LogReadError / ProfileError / ConfigError with one-line messages.
    """
    if chunk_messages < 1:
        raise MowerwatchError("chunk_messages must be >= 1")
    path = Path(path)
    raw = open_raw(path, salvage=salvage)
    try:
        mapping, topic_conns = resolve_profile(raw, profile)
        source = LogSource(
            path, raw, mapping, topic_conns, salvage=salvage, chunk_messages=chunk_messages
        )
        if time_range_s is not None:
            source.window_ns = time_window_ns(
                time_range_s, int(raw.start_ns), int(raw.end_ns), path
            )
        return source
    except BaseException:
        raw.close()
        raise


def time_window_ns(
    time_range_s: tuple[float | None, float | None], start_ns: int, end_ns: int, path: Path
) -> tuple[int, int] | None:
    """The log-time range ``[lo, hi)`` (ns) of ``(start, end)`` seconds after ``start_ns``
    (None: the whole log). ConfigError when the range is empty, negative or lies after the
    log's end ``end_ns``."""
    start_s, end_s = time_range_s
    if start_s is None and end_s is None:
        return None
    lo_s = 0.0 if start_s is None else float(start_s)
    if not lo_s >= 0.0 or (end_s is not None and not float(end_s) > lo_s):
        raise ConfigError(
            f"time range {lo_s:g}..{'' if end_s is None else f'{end_s:g}'} s: needs "
            "0 <= --start < --end"
        )
    duration_s = (end_ns - start_ns) / 1e9
    if lo_s >= duration_s:
        raise ConfigError(
            f"{path.name}: --start {lo_s:g} s is at or after the log's end ({duration_s:.1f} s)"
        )
    lo = start_ns + round(lo_s * 1e9)
    hi = end_ns + 1 if end_s is None else start_ns + round(float(end_s) * 1e9)
    return lo, hi


# ---------------------------------------------------------------------------------------------
# info


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a log: message count, first/last log time, rate in Hz."""

    topic: str
    msgtype: str
    count: int
    first_ns: int | None
    last_ns: int | None

    @property
    def rate_hz(self) -> float:
        """Mean message rate over the topic's own span (0 for fewer than 2 messages)."""
        if self.count < 2 or self.first_ns is None or self.last_ns is None:
            return 0.0
        span_ns = self.last_ns - self.first_ns
        return (self.count - 1) / (span_ns / 1e9) if span_ns > 0 else 0.0


@dataclass
class LogInfo:
    """What ``mowerwatch info`` shows."""

    path: Path
    kind: str
    start_ns: int
    end_ns: int
    topics: list[TopicInfo]
    profile_name: str
    profile_source: str
    group_topics: dict[Group, tuple[str, ...]]
    available: dict[Group, tuple[str, ...]]
    missing: dict[Group, tuple[str, ...]]
    derived: dict[Group, tuple[str, ...]]
    notes: list[str]
    profile_error: str = ""
    warnings: list[str] = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        """Log duration from first to last message, s."""
        return (self.end_ns - self.start_ns) / 1e9


def log_info(
    path: Path, profile: str | Path | Profile | None = None, *, salvage: bool = False
) -> LogInfo:
    """Topics, types, counts, rates, duration, and the signals the profile finds.

    Reads every message's log time (no decoding) to get per-topic rates. A profile that does
    not fit is reported in ``profile_error`` rather than raised, so the topics still show;
    an unknown profile name or bad profile file still raises ProfileError.
    """
    path = Path(path)
    if profile is not None and not isinstance(profile, Profile):
        get_profile(profile)  # unknown names / bad files fail before reading the log
    raw = open_raw(path, salvage=salvage)
    try:
        first: dict[int, int] = {}
        last: dict[int, int] = {}
        counts: Counter[int] = Counter()
        warnings: list[str] = []
        try:
            for conn, log_ns, _data in raw.messages({c.id for c in raw.connections}):
                cid = conn.id
                if cid not in first:
                    first[cid] = log_ns
                last[cid] = log_ns
                counts[cid] += 1
        except READ_ERRORS as err:
            if not salvage:
                raise LogReadError(
                    f"{path} is corrupt: {err}; use --salvage to list what is readable"
                ) from err
            warnings.append(f"stopped reading: {err}")
        if raw.damage is not None:
            warnings.append(f"damaged log: {raw.damage.describe()}")
        by_topic: dict[str, list[int]] = {}
        types: dict[str, str] = {}
        for c in raw.connections:
            by_topic.setdefault(c.topic, []).append(c.id)
            types.setdefault(c.topic, normalize_msgtype(c.msgtype))
        topics = []
        for topic, ids in sorted(by_topic.items()):
            firsts = [first[i] for i in ids if i in first]
            lasts = [last[i] for i in ids if i in last]
            topics.append(
                TopicInfo(
                    topic,
                    types[topic],
                    sum(counts[i] for i in ids),
                    min(firsts) if firsts else None,
                    max(lasts) if lasts else None,
                )
            )
        all_first = [t.first_ns for t in topics if t.first_ns is not None]
        all_last = [t.last_ns for t in topics if t.last_ns is not None]
        start_ns = min(all_first) if all_first else 0
        end_ns = max(all_last) if all_last else 0
        empty = {g: () for g in GROUP_FIELDS}
        try:
            src = LogSource(path, raw, *resolve_profile(raw, profile), salvage=salvage)
        except ProfileError as err:
            return LogInfo(
                path,
                raw.kind,
                start_ns,
                end_ns,
                topics,
                str(profile or "auto"),
                "",
                dict(empty),
                dict(empty),
                {g: GROUP_FIELDS[g] for g in GROUP_FIELDS},
                dict(empty),
                [],
                profile_error=str(err),
                warnings=warnings,
            )
        prof = src.mapping.profile
        missing = {
            g: tuple(f for f in GROUP_FIELDS[g] if f not in src.available[g]) for g in GROUP_FIELDS
        }
        notes = [f"{rt.topic}: {rt.spec.note}" for rt in src.mapping.resolved if rt.spec.note]
        if src.orientation_source.startswith("estimated"):
            notes.append(f"imu orientation {src.orientation_source}")
        notes += [
            f"optional topic not found: {' or '.join(tm.topics)} ({tm.msgtype})"
            for tm in src.mapping.missing_optional
        ]
        return LogInfo(
            path,
            raw.kind,
            start_ns,
            end_ns,
            topics,
            prof.name,
            prof.source,
            src.group_topics,
            src.available,
            missing,
            src.derived,
            notes,
            warnings=warnings,
        )
    finally:
        raw.close()


__all__ = [
    "CHUNK_MESSAGES",
    "LogInfo",
    "LogSource",
    "TopicInfo",
    "log_info",
    "open_log",
    "resolve_profile",
]
