"""Turning serialized messages of one topic into rows of one group (vectorised per chunk).

A :class:`TopicDecoder` receives the buffered ``(log_ns, bytes)`` of one topic and returns a
:class:`Block`: accepted rows' times and SI values for the group columns the topic provides.
sensor_msgs/Imu goes through :mod:`mowerwatch.sources.fastdecode`; everything else (and any Imu
message the fast path cannot take) through ``typestore.deserialize_*`` plus field accessors
compiled once per topic. Conversion, the unavailable rules, the non-finite check and the
body-twist -> wheel-speed derivation are numpy over the whole block.
"""

from __future__ import annotations

import operator
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mowerwatch.signals import GROUP_FIELDS, F64Array, Group, I64Array
from mowerwatch.sources.base import TopicStats
from mowerwatch.sources.clocks import TopicClock
from mowerwatch.sources.fastdecode import (
    IMU_PATH_INDEX,
    decode_imu,
    imu_fast_path_supported,
    imu_layout,
)
from mowerwatch.sources.profiles import (
    BODY_ANGULAR,
    BODY_LINEAR,
    IMU_TYPE,
    POSITION_LEFT,
    POSITION_RIGHT,
    FieldMap,
    Profile,
    ResolvedTopic,
)

Getter = Callable[[Any], float]


class MissingJoint(Exception):
    """A joint name of the profile is not in the message's ``name`` list."""


def compile_getter(fm: FieldMap) -> Getter:
    """A function ``msg -> float`` for a field path (see :mod:`mowerwatch.sources.profiles`).

    Raises at call time: :class:`MissingJoint` (name lookup), IndexError/AttributeError/
    TypeError (field absent or not a number).
    """
    get = operator.attrgetter(fm.attr)
    index = fm.index
    if index is None:
        return lambda msg: float(get(msg))
    if isinstance(index, int):
        i = index
        return lambda msg: float(get(msg)[i])
    parent = fm.attr.rsplit(".", 1)[0] + "." if "." in fm.attr else ""
    get_names = operator.attrgetter(parent + "name")
    joint = index

    def by_name(msg: Any) -> float:
        names = get_names(msg)
        try:
            pos = names.index(joint)
        except ValueError:
            raise MissingJoint(joint) from None
        return float(get(msg)[pos])

    return by_name


@dataclass(frozen=True)
class Block:
    """Accepted rows of one topic: ``t_ns``/``log_ns`` (m,), ``values`` (m, len(cols)) in SI
    for group columns ``cols`` (indices into GROUP_FIELDS[group])."""

    group: Group
    cols: tuple[int, ...]
    t_ns: I64Array
    log_ns: I64Array
    values: F64Array
    clock_jumps_ns: I64Array = field(default_factory=lambda: np.empty(0, dtype=np.int64))
    """Corrected times of header-clock jumps in this block, ns."""


def clock_jumps_of(blocks: list[Block]) -> I64Array | None:
    """The header-clock jumps (corrected times, ns, sorted) of the blocks assembled into one
    chunk, for :attr:`RawChunk.clock_jumps_ns <mowerwatch.sources.base.RawChunk>`; None
    without any."""
    jumps = [b.clock_jumps_ns for b in blocks if b.clock_jumps_ns.shape[0]]
    return np.sort(np.concatenate(jumps)) if jumps else None


class TopicDecoder:
    """Decoder of one resolved topic; counts into ``stats``."""

    def __init__(
        self,
        rt: ResolvedTopic,
        profile: Profile,
        deserialize: Callable[[bytes, str], Any],
        cdr: bool,
        stats: TopicStats,
        fielddefs: dict[str, Any] | None = None,
    ) -> None:
        spec = rt.spec
        self.group = spec.group
        self.msgtype = rt.msgtype
        self.stats = stats
        self._deserialize = deserialize
        self._cdr = cdr
        self._use_header = spec.use_header_stamp
        fields = list(spec.fields)
        self._nf = len(fields)
        paths = [fm.path for fm in fields] + [r.path for r in spec.unavailable_when]
        self._getters = [compile_getter(FieldMap("_", p)) for p in paths]
        self._scale = np.array([fm.scale for fm in fields])
        self._offset = np.array([fm.offset for fm in fields])
        names = [fm.signal for fm in fields]
        self._rules = [
            (r.equals, [names.index(s) for s in r.signals]) for r in spec.unavailable_when
        ]
        self._fast_idx: list[int] | None = None
        layout = imu_layout(fielddefs or {}) if self.msgtype == IMU_TYPE else None
        self._header_seq = bool(layout)
        if layout is not None and not (cdr and layout) and imu_fast_path_supported(paths):
            self._fast_idx = [IMU_PATH_INDEX[p.replace(" ", "")] for p in paths]
        group_fields = GROUP_FIELDS[self.group]
        self._body: tuple[int, int] | None = None
        if BODY_LINEAR in names:
            self._body = (names.index(BODY_LINEAR), names.index(BODY_ANGULAR))
            self._radius_m = profile.wheel_radius_m
            self._half_track_m = profile.track_width_m / 2.0
            keep = [i for i, n in enumerate(names) if n not in (BODY_LINEAR, BODY_ANGULAR)]
            self._plain = keep
            self.cols = tuple(
                [group_fields.index(names[i]) for i in keep]
                + [group_fields.index("speed_left_rad_s"), group_fields.index("speed_right_rad_s")]
            )
        else:
            self._plain = list(range(self._nf))
            self.cols = tuple(
                group_fields.index(
                    {POSITION_LEFT: "speed_left_rad_s", POSITION_RIGHT: "speed_right_rad_s"}.get(
                        n, n
                    )
                )
                for n in names
            )
        self._pos: tuple[int, int] | None = None
        if POSITION_LEFT in names:
            self._pos = (names.index(POSITION_LEFT), names.index(POSITION_RIGHT))
        self._prev_pos: tuple[int, float, float] | None = None
        self.clock = TopicClock()

    @property
    def fast(self) -> bool:
        """True when this topic uses the byte-level Imu decoder."""
        return self._fast_idx is not None

    def _slow(
        self,
        raws: Sequence[bytes],
        rows: Sequence[int],
        out: F64Array,
        stamp_ns: I64Array,
        ok: np.ndarray,
    ) -> None:
        """Deserialize ``rows`` one by one into ``out``/``stamp_ns``; ok[row] False on reject."""
        deser, msgtype, getters, rej = (
            self._deserialize,
            self.msgtype,
            self._getters,
            self.stats.rejected,
        )
        for i in rows:
            try:
                msg = deser(raws[i], msgtype)
            except Exception:  # any damage inside one message's bytes
                rej["decode_error"] += 1
                ok[i] = False
                continue
            try:
                out[i] = [g(msg) for g in getters]
            except MissingJoint:
                rej["missing_joint"] += 1
                ok[i] = False
                continue
            except (IndexError, AttributeError, TypeError, ValueError):
                rej["missing_field"] += 1
                ok[i] = False
                continue
            header = getattr(msg, "header", None)
            if header is not None:
                stamp = header.stamp
                stamp_ns[i] = stamp.sec * 1_000_000_000 + stamp.nanosec

    def decode(self, log_ns: list[int], raws: list[bytes]) -> Block:
        """Decode one buffered batch of this topic's messages."""
        n = len(raws)
        self.stats.read += n
        log = np.array(log_ns, dtype=np.int64)
        ncol = len(self._getters)
        if self._fast_idx is not None:
            ok, stamp_ns, block = decode_imu(raws, self._cdr, self._header_seq)
            raw_vals = block[:, self._fast_idx]
            if not ok.all():
                redo = np.flatnonzero(~ok)
                ok[redo] = True
                self._slow(raws, redo.tolist(), raw_vals, stamp_ns, ok)
        else:
            raw_vals = np.zeros((n, ncol))
            stamp_ns = np.zeros(n, dtype=np.int64)
            ok = np.ones(n, dtype=np.bool_)
            self._slow(raws, range(n), raw_vals, stamp_ns, ok)
        vals = raw_vals[:, : self._nf] * self._scale + self._offset
        blank = np.zeros(vals.shape, dtype=np.bool_)
        for j, (equals, sig_idx) in enumerate(self._rules):
            hit = raw_vals[:, self._nf + j] == equals
            if hit.any():
                blank[np.ix_(hit, sig_idx)] = True
        vals[blank] = np.nan
        nonfinite = ok & (~np.isfinite(vals) & ~blank).any(axis=1)
        if nonfinite.any():
            self.stats.rejected["non_finite"] += int(nonfinite.sum())
            ok &= ~nonfinite
        t = np.where(stamp_ns != 0, stamp_ns, log) if self._use_header else log
        if not ok.all():
            vals, t, log = vals[ok], t[ok], log[ok]
        t, jumps = self.clock.apply(t, log)
        self.stats.clock_offset_ns = self.clock.report.offset_ns
        self.stats.clock_jumps = self.clock.report.jumps
        if self._pos is not None:
            vals, t, log = self._differentiate(vals, t, log)
        self.stats.decoded += int(t.shape[0])
        if self._body is not None:
            iv, iw = self._body
            v_m_s, yaw_rad_s = vals[:, iv], vals[:, iw]
            left = (v_m_s - yaw_rad_s * self._half_track_m) / self._radius_m
            right = (v_m_s + yaw_rad_s * self._half_track_m) / self._radius_m
            vals = np.column_stack([vals[:, self._plain], left, right])
        return Block(self.group, self.cols, t, log, np.ascontiguousarray(vals), jumps)

    def _differentiate(
        self, vals: F64Array, t: I64Array, log: I64Array
    ) -> tuple[F64Array, I64Array, I64Array]:
        """Wheel positions (rad) -> speeds (rad/s) by backward differences over ``t``, the
        previous accepted row carried across blocks. The topic's first row is rejected as
        ``first_position``, a row whose time does not advance as ``position_not_advancing``."""
        assert self._pos is not None
        il, ir = self._pos
        keep = np.ones(t.shape[0], dtype=np.bool_)
        out = vals.copy()
        prev = self._prev_pos
        rej = self.stats.rejected
        for k in range(t.shape[0]):
            tk, pl, pr = int(t[k]), float(vals[k, il]), float(vals[k, ir])
            if prev is None:
                rej["first_position"] += 1
                keep[k] = False
                prev = (tk, pl, pr)
                continue
            dt_s = (tk - prev[0]) * 1e-9
            if dt_s <= 0.0:
                rej["position_not_advancing"] += 1
                keep[k] = False
                continue
            out[k, il] = (pl - prev[1]) / dt_s
            out[k, ir] = (pr - prev[2]) / dt_s
            prev = (tk, pl, pr)
        self._prev_pos = prev
        if keep.all():
            return out, t, log
        return out[keep], t[keep], log[keep]


PAIR_WINDOW_NS = 10_000_000
"""Messages of a group's different topics (e.g. OpenMower's left and right ESC) received
within this time of the first one form one row (10 ms: one low-level cycle publishes both at
once; at 18-50 Hz a cycle is 20-55 ms)."""


class GroupAssembler:
    """Merges the blocks of the topics feeding one group into full-width rows.

    Topics that provide the same columns (alternative names of one topic) give one row per
    accepted message. Topics that provide different columns (OpenMower's left and right
    ESC) are paired: the messages of one cycle — one per column set, received within
    :data:`PAIR_WINDOW_NS` of the cycle's first — form one row, stamped with the cycle's last
    message (so no row mixes a new left value with the previous cycle's right one). A cycle
    is closed early when a column set repeats or the window passes (its row then holds the
    latest value of the missing topic), so every message's values reach a row; a row waiting
    for its partner is held until the partner or the next message arrives (:meth:`finish`
    releases it at the end of a log). Columns a message does not provide hold the latest
    value of the topic that provides them, carried across chunks (NaN until first seen).
    """

    def __init__(self, group: Group, column_sets: Sequence[tuple[int, ...]] = ()) -> None:
        """``column_sets``: the columns of each topic feeding the group (from the profile), so
        that a cycle is known complete from the first message on; sets not given are learned
        as they come."""
        self.group = group
        self._width = len(GROUP_FIELDS[group])
        self._carry = np.full(self._width, np.nan)
        self._sets: list[tuple[int, ...]] = list(dict.fromkeys(column_sets))
        """The distinct column sets (one per paired topic)."""
        self._open: set[tuple[int, ...]] = set()
        """Column sets of the open cycle."""
        self._open_first_log = 0
        self._open_row: tuple[int, int, F64Array] | None = None

    def assemble(self, blocks: list[Block]) -> tuple[I64Array, I64Array, F64Array] | None:
        """Full rows ``(t_ns, log_ns, values)`` or None when no block has rows."""
        blocks = [b for b in blocks if b.t_ns.shape[0]]
        if not blocks:
            return None
        for b in blocks:
            if b.cols not in self._sets:
                self._sets.append(b.cols)
        if len(self._sets) > 1:
            return self._paired(blocks)
        if len(blocks) == 1:
            b = blocks[0]
            values = np.empty((b.t_ns.shape[0], self._width))
            values[:] = self._carry
            values[:, b.cols] = b.values
            self._carry[list(b.cols)] = b.values[-1]
            return b.t_ns, b.log_ns, values
        log = np.concatenate([b.log_ns for b in blocks])
        t = np.concatenate([b.t_ns for b in blocks])
        order = np.argsort(log, kind="stable")
        n = log.shape[0]
        inverse = np.empty(n, dtype=np.int64)
        inverse[order] = np.arange(n)
        values = np.empty((n, self._width))
        values[:] = self._carry
        start = 0
        rows = np.arange(n)
        for b in blocks:
            m = b.t_ns.shape[0]
            pos = inverse[start : start + m]  # increasing: stable sort keeps a topic's order
            start += m
            latest = np.searchsorted(pos, rows, side="right") - 1
            cols = list(b.cols)
            have = latest >= 0
            sub = values[:, cols]
            sub[have] = b.values[latest[have]]
            values[:, cols] = sub
            self._carry[cols] = b.values[-1]
        return t[order], log[order], values

    def _paired(self, blocks: list[Block]) -> tuple[I64Array, I64Array, F64Array] | None:
        """Rows of paired topics: one per cycle (see the class docstring)."""
        msgs = sorted(
            (int(b.log_ns[k]), i, k) for i, b in enumerate(blocks) for k in range(len(b.t_ns))
        )
        out_t: list[int] = []
        out_log: list[int] = []
        out_v: list[F64Array] = []

        def close() -> None:
            if self._open_row is not None:
                t, lg, v = self._open_row
                out_t.append(t)
                out_log.append(lg)
                out_v.append(v)
            self._open_row = None
            self._open.clear()

        n_sets = len(self._sets)
        for lg, i, k in msgs:
            b = blocks[i]
            if self._open and (b.cols in self._open or lg - self._open_first_log > PAIR_WINDOW_NS):
                close()
            if not self._open:
                self._open_first_log = lg
            self._carry[list(b.cols)] = b.values[k]
            self._open.add(b.cols)
            self._open_row = (int(b.t_ns[k]), lg, self._carry.copy())
            if len(self._open) == n_sets:
                close()
        if not out_t:
            return None
        return (
            np.array(out_t, dtype=np.int64),
            np.array(out_log, dtype=np.int64),
            np.vstack(out_v),
        )

    def finish(self) -> tuple[I64Array, I64Array, F64Array] | None:
        """The row of a cycle still waiting for its partner at the end of a log, or None."""
        if self._open_row is None:
            return None
        t, lg, v = self._open_row
        self._open_row = None
        self._open.clear()
        return np.array([t], dtype=np.int64), np.array([lg], dtype=np.int64), v[None, :]
