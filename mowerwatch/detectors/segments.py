"""Standing and driving-straight segments, from the drive command (or the wheel speeds).

Rules (settings of :class:`SegmentRules`, times in s):

* **Motion source.** The command topic (``cmd``) once any command sample has been seen;
  before that (and in logs without commands) the wheel speeds, converted to body speed
  ``v = r (w_l + w_r) / 2`` and turn rate ``r (w_r - w_l) / track``. A wheel-speed source
  cannot tell a push from driving: wheel rotation then counts as driving.
* **Drive active** at time t: the latest motion sample at or before t (command before
  wheels at equal stamps) has ``|v| > drive_eps_m_s`` or ``|turn| > drive_eps_rad_s`` and
  is at most ``cmd_timeout_s`` old (a command that is not refreshed expires).
* **Standing** at t: no drive active since at least ``settle_s`` (the end of driving is
  the expiry of the last drive sample or the first sample after it, whichever is first).
  Before the first drive sample the mower counts as standing from the first sample seen;
  before the first motion sample (command or wheels) nothing is known: never standing.
* **Driving straight** at t: the latest motion sample has ``v >= straight_min_m_s`` and
  ``|turn| <= straight_max_turn_rad_s``, is at most ``cmd_timeout_s`` old, and the run of
  such samples (no gap longer than ``cmd_timeout_s``) began at least ``settle_s`` ago.

:class:`MotionState` is the causal online form (state carried across batches, output
identical for any cut); :func:`motion_flags` and :func:`mask_segments` are the offline
forms used by calibration (they run the same online code over a whole log).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from mowerwatch.signals import (
    TRACK_WIDTH_M,
    WHEEL_RADIUS_M,
    Batch,
    BoolArray,
    F64Array,
    Group,
    GroupChunk,
    I64Array,
)

NS_PER_S = 1_000_000_000
_NONE = np.iinfo(np.int64).min
"""Sentinel for "no such time" in int64 time arrays."""

NO_RUN_NS = int(_NONE)
"""``MotionFlags.straight_since_ns`` where no straight run is under way."""


@dataclass(frozen=True)
class SegmentRules:
    """Thresholds of the segment rules (see module docstring). Speeds in m/s, turn rates in
    rad/s, times in s."""

    settle_s: float = 1.0
    cmd_timeout_s: float = 1.0
    drive_eps_m_s: float = 0.01
    drive_eps_rad_s: float = 0.02
    straight_min_m_s: float = 0.1
    straight_max_turn_rad_s: float = 0.05
    wheel_radius_m: float = WHEEL_RADIUS_M
    track_width_m: float = TRACK_WIDTH_M

    def __post_init__(self) -> None:
        for name in (
            "settle_s",
            "cmd_timeout_s",
            "drive_eps_m_s",
            "drive_eps_rad_s",
            "straight_max_turn_rad_s",
        ):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name}={getattr(self, name)!r} must be >= 0")
        if not self.straight_min_m_s > self.drive_eps_m_s:
            raise ValueError("straight_min_m_s must be above drive_eps_m_s")

    @property
    def settle_ns(self) -> int:
        return round(self.settle_s * NS_PER_S)

    @property
    def timeout_ns(self) -> int:
        return round(self.cmd_timeout_s * NS_PER_S)


@dataclass(frozen=True)
class MotionFlags:
    """Motion state at n query times.

    ``standing``: settled standing. ``straight``: settled driving straight forward.
    ``drive_active``: a drive command (or wheel motion) is in force, settled or not.
    ``standing_since_ns``/``straight_since_ns``: start of the current standing / straight
    run (int64 log clock; meaningful where the respective flag's raw condition holds).
    """

    standing: BoolArray
    straight: BoolArray
    drive_active: BoolArray
    standing_since_ns: I64Array
    straight_since_ns: I64Array


def _motion_samples(
    rules: SegmentRules, chunk: GroupChunk
) -> tuple[I64Array, BoolArray, BoolArray]:
    """(t_ns, drive, straight) of the rows of a cmd or wheels chunk."""
    if chunk.group is Group.CMD:
        v = chunk.col("linear_m_s")
        w = chunk.col("angular_rad_s")
    else:
        wl = chunk.col("speed_left_rad_s")
        wr = chunk.col("speed_right_rad_s")
        v = rules.wheel_radius_m * (wl + wr) / 2.0
        w = rules.wheel_radius_m * (wr - wl) / rules.track_width_m
    v = np.where(np.isfinite(v), v, 0.0)
    w = np.where(np.isfinite(w), w, 0.0)
    drive = (np.abs(v) > rules.drive_eps_m_s) | (np.abs(w) > rules.drive_eps_rad_s)
    straight = (v >= rules.straight_min_m_s) & (np.abs(w) <= rules.straight_max_turn_rad_s)
    return chunk.t_ns, drive, straight


class MotionState:
    """Causal standing / driving-straight flags at arbitrary query times (see module doc).

    Call :meth:`update` once per batch, with query times inside the batch, in time order.
    """

    def __init__(self, rules: SegmentRules | None = None) -> None:
        self.rules = rules or SegmentRules()
        self.reset()

    def reset(self) -> None:
        self._first_cmd_ns: int | None = None
        self._first_seen_ns: int | None = None
        self._first_motion_ns: int | None = None
        self._last_ns = _NONE  # latest motion sample
        self._last_drive = False
        self._last_straight = False
        self._run_start_ns = _NONE  # straight run start of the latest sample
        self._ld_ns = _NONE  # latest drive sample
        self._ld_next_ns = _NONE  # first motion sample after it
        self._source = "none"

    @property
    def source(self) -> str:
        """Motion source in use after the last update: ``cmd``, ``wheels`` or ``none``."""
        return self._source

    def _samples(self, batch: Batch) -> tuple[I64Array, BoolArray, BoolArray]:
        cmd = batch[Group.CMD]
        wheels = batch[Group.WHEELS]
        if self._first_cmd_ns is None and len(cmd):
            self._first_cmd_ns = int(cmd.t_ns[0])
        t_c, d_c, s_c = _motion_samples(self.rules, cmd)
        if len(wheels) and (self._first_cmd_ns is None or wheels.t_ns[0] < self._first_cmd_ns):
            t_w, d_w, s_w = _motion_samples(self.rules, wheels)
            if self._first_cmd_ns is not None:
                keep = t_w < self._first_cmd_ns
                t_w, d_w, s_w = t_w[keep], d_w[keep], s_w[keep]
            # wheel rows all precede the first command row
            t_c = np.concatenate((t_w, t_c))
            d_c = np.concatenate((d_w, d_c))
            s_c = np.concatenate((s_w, s_c))
        if self._first_cmd_ns is not None:
            self._source = "cmd"
        elif len(t_c) or self._source == "wheels":
            self._source = "wheels"
        return t_c, d_c, s_c

    def update(self, batch: Batch, query_ns: I64Array) -> MotionFlags:
        """Flags at ``query_ns`` (increasing, within the batch)."""
        ts, drive, straight = self._samples(batch)
        q = np.asarray(query_ns, dtype=np.int64)
        n_s = ts.shape[0]
        if self._first_motion_ns is None and n_s:
            self._first_motion_ns = int(ts[0])
        if self._first_seen_ns is None:
            firsts = [int(a[0]) for a in (q, ts) if a.shape[0]]
            if firsts:
                self._first_seen_ns = min(firsts)
        timeout = self.rules.timeout_ns
        idx = np.arange(n_s)

        # latest drive sample (and the sample after it) for each sample index
        ld_idx = np.maximum.accumulate(np.where(drive, idx, -1)) if n_s else idx
        ld_ns = np.where(ld_idx >= 0, ts[np.maximum(ld_idx, 0)] if n_s else 0, self._ld_ns)
        nxt_i = ld_idx + 1
        has_nxt = (ld_idx >= 0) & (nxt_i <= idx)
        carried_next = (
            self._ld_next_ns if self._ld_next_ns != _NONE else (int(ts[0]) if n_s else _NONE)
        )
        ld_next = np.where(
            ld_idx >= 0,
            np.where(has_nxt, ts[np.minimum(nxt_i, max(n_s - 1, 0))] if n_s else 0, _NONE),
            carried_next,
        )
        # straight runs
        if n_s:
            prev_t = np.concatenate(([self._last_ns], ts[:-1]))
            prev_s = np.concatenate(([self._last_straight], straight[:-1]))
            gap = (prev_t == _NONE) | (ts - prev_t > timeout)
            begins = straight & (~prev_s | gap)
            rb = np.maximum.accumulate(np.where(begins, idx, -1))
            run_start = np.where(rb >= 0, ts[np.maximum(rb, 0)], self._run_start_ns)
        else:
            run_start = np.empty(0, dtype=np.int64)

        # map queries to the latest sample at or before them (or to the carried state)
        j = np.searchsorted(ts, q, side="right") - 1
        in_b = j >= 0
        jj = np.maximum(j, 0)

        def pick(arr: npt.NDArray[Any], carried: int | bool) -> npt.NDArray[Any]:
            if not n_s:
                return np.full(q.shape, carried)
            return np.where(in_b, arr[jj], carried)

        q_last_ns = pick(ts, self._last_ns).astype(np.int64)
        q_drive = pick(drive, self._last_drive).astype(np.bool_)
        q_straight = pick(straight, self._last_straight).astype(np.bool_)
        q_ld = pick(ld_ns, self._ld_ns).astype(np.int64)
        q_ld_next = pick(ld_next, self._ld_next_ns).astype(np.int64)
        q_run = pick(run_start, self._run_start_ns).astype(np.int64)
        have_last = q_last_ns != _NONE

        drive_active = have_last & q_drive & (q - q_last_ns <= timeout)
        ld_end = np.where(q_ld != _NONE, q_ld + timeout, _NONE)
        ld_end = np.where(q_ld_next != _NONE, np.minimum(ld_end, q_ld_next), ld_end)
        first_seen = self._first_seen_ns if self._first_seen_ns is not None else 0
        standing_since = np.where(q_ld == _NONE, first_seen, ld_end).astype(np.int64)
        settle = self.rules.settle_ns
        known = q >= (self._first_motion_ns if self._first_motion_ns is not None else _NONE + 1)
        if self._first_motion_ns is None:
            known = np.zeros(q.shape, dtype=np.bool_)
        standing = known & ~drive_active & (q - standing_since >= settle)
        straight_raw = have_last & q_straight & (q - q_last_ns <= timeout)
        straight_ok = straight_raw & (q - q_run >= settle)

        if n_s:
            self._last_ns = int(ts[-1])
            self._last_drive = bool(drive[-1])
            self._last_straight = bool(straight[-1])
            self._run_start_ns = int(run_start[-1])
            self._ld_ns = int(ld_ns[-1])
            self._ld_next_ns = int(ld_next[-1])
        return MotionFlags(
            standing=standing,
            straight=straight_ok,
            drive_active=drive_active,
            standing_since_ns=standing_since,
            straight_since_ns=np.where(straight_raw, q_run, _NONE).astype(np.int64),
        )


def motion_flags(
    data: Mapping[Group, GroupChunk], query_ns: I64Array, rules: SegmentRules | None = None
) -> MotionFlags:
    """Offline flags for a whole log at ``query_ns`` (same rules as the online helper)."""
    all_t = [int(c.t_ns[0]) for c in data.values() if len(c)]
    q = np.asarray(query_ns, dtype=np.int64)
    if q.shape[0]:
        all_t.append(int(q[0]))
    t_end = max(
        [int(c.t_ns[-1]) for c in data.values() if len(c)] + ([int(q[-1])] if len(q) else []) or [0]
    )
    t0 = (min(all_t) if all_t else 0) - 1
    groups = {g: data.get(g) or GroupChunk.empty(g) for g in Group}
    return MotionState(rules).update(Batch(t0, t_end, groups), q)


def mask_segments(
    t_ns: I64Array, mask: BoolArray, min_duration_s: float = 0.0
) -> list[tuple[int, int]]:
    """Index ranges ``(lo, hi)`` (hi exclusive) of runs of True in ``mask`` lasting at least
    ``min_duration_s`` from their first to their last sample."""
    m = np.asarray(mask, dtype=np.bool_)
    if not m.any():
        return []
    d = np.diff(np.concatenate(([0], m.astype(np.int8), [0])))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1)
    min_ns = round(min_duration_s * NS_PER_S)
    return [
        (int(lo), int(hi))
        for lo, hi in zip(starts, ends, strict=True)
        if int(t_ns[hi - 1]) - int(t_ns[lo]) >= min_ns
    ]


def run_starts(flag: BoolArray, previous: bool) -> BoolArray:
    """True at the first sample of every run of True (``previous`` = flag before this array)."""
    prev = np.concatenate(([previous], flag[:-1])) if flag.shape[0] else flag
    return flag & ~prev


def speed_turn(chunk: GroupChunk, rules: SegmentRules | None = None) -> tuple[F64Array, F64Array]:
    """Body speed (m/s) and turn rate (rad/s) from a wheels chunk (eq. 2.5, 2.7)."""
    r = rules or SegmentRules()
    wl = chunk.col("speed_left_rad_s")
    wr = chunk.col("speed_right_rad_s")
    return r.wheel_radius_m * (wl + wr) / 2.0, r.wheel_radius_m * (wr - wl) / r.track_width_m
