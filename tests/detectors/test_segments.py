"""Standing and driving-straight segments from commands or wheel speeds."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mowerwatch.detectors.segments import (
    MotionState,
    SegmentRules,
    mask_segments,
    motion_flags,
)
from mowerwatch.engine.batching import cut_batches, make_chunk
from mowerwatch.signals import WHEEL_RADIUS_M, Group, GroupChunk

NS = 1_000_000_000


def _cmd(times_s: list[float], v: list[float], w: list[float] | None = None) -> GroupChunk:
    t = (np.array(times_s) * NS).astype(np.int64)
    return make_chunk(
        Group.CMD,
        t,
        {
            "linear_m_s": np.array(v),
            "angular_rad_s": np.array(w or [0.0] * len(v)),
        },
    )


def _query(t0_s: float, t1_s: float, hz: float = 10.0) -> np.ndarray:
    return (np.arange(t0_s, t1_s, 1.0 / hz) * NS).round().astype(np.int64)


def test_standing_starts_one_settle_time_after_the_last_drive_command() -> None:
    # drive at 10 Hz from 2 s to 4 s, zero commands otherwise
    ts = [round(0.1 * k, 1) for k in range(70)]
    cmd = _cmd(ts, [0.3 if 2.0 <= t < 4.0 else 0.0 for t in ts])
    q = _query(0.0, 7.0)
    f = motion_flags({Group.CMD: cmd}, q, SegmentRules(settle_s=1.0))
    qs = q / NS
    # before the first drive the mower stands from the first sample on (plus settle)
    assert not f.standing[qs < 1.0].any() and f.standing[(qs >= 1.0) & (qs < 2.0)].all()
    assert not f.standing[(qs >= 2.0) & (qs < 5.0)].any()
    assert f.standing[qs >= 5.0].all()  # first zero command at 4.0 + settle 1.0
    assert f.drive_active[(qs >= 2.0) & (qs < 4.0)].all()


def test_a_drive_command_that_is_not_refreshed_expires() -> None:
    cmd = _cmd([1.0], [0.3])  # a single command, never repeated
    q = _query(0.0, 5.0)
    f = motion_flags({Group.CMD: cmd}, q, SegmentRules(settle_s=0.5, cmd_timeout_s=1.0))
    qs = q / NS
    assert f.drive_active[(qs >= 1.0) & (qs <= 2.0)].all()
    assert not f.drive_active[qs > 2.01].any()
    assert f.standing[qs >= 2.51].all() and not f.standing[(qs > 1.0) & (qs < 2.49)].any()


def test_driving_straight_needs_forward_speed_small_turn_and_settle_time() -> None:
    ts = [round(0.1 * k, 1) for k in range(80)]
    v = [0.3] * 80
    w = [0.0 if t < 4.0 else 0.5 for t in ts]  # turning from 4 s
    f = motion_flags({Group.CMD: _cmd(ts, v, w)}, _query(0.0, 8.0), SegmentRules(settle_s=1.0))
    qs = _query(0.0, 8.0) / NS
    assert not f.straight[qs < 1.0].any()
    assert f.straight[(qs >= 1.0) & (qs < 4.0)].all()
    assert not f.straight[qs >= 4.0].any()
    assert not f.standing.any()


def test_without_commands_the_wheel_speeds_decide() -> None:
    t = _query(0.0, 8.0, 18.0)
    ts = t / NS
    spd = np.where((ts >= 2.0) & (ts < 5.0), 0.3 / WHEEL_RADIUS_M, 0.0)
    wheels = make_chunk(Group.WHEELS, t, {"speed_left_rad_s": spd, "speed_right_rad_s": spd})
    state = MotionState(SegmentRules(settle_s=1.0))
    batch = next(cut_batches({Group.WHEELS: wheels}, []))
    f = state.update(batch, t)
    assert state.source == "wheels"
    assert f.straight[(ts >= 3.0) & (ts < 5.0)].all()
    assert not f.straight[ts < 3.0].any()
    assert f.standing[ts >= 6.0].all() and not f.standing[(ts >= 2.0) & (ts < 6.0)].any()


def test_nothing_is_known_before_the_first_motion_sample() -> None:
    imu_t = _query(0.0, 5.0, 180.0)
    f = motion_flags({}, imu_t, SegmentRules())
    assert not f.standing.any() and not f.straight.any()


def test_mask_segments_keeps_runs_long_enough() -> None:
    t = np.arange(10, dtype=np.int64) * NS
    mask = np.array([1, 1, 1, 0, 1, 0, 1, 1, 1, 1], dtype=bool)
    assert mask_segments(t, mask, 2.0) == [(0, 3), (6, 10)]
    assert mask_segments(t, mask, 0.0) == [(0, 3), (4, 5), (6, 10)]


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**16),
    cuts=st.lists(st.floats(0.0, 30.0), max_size=10),
    with_cmd=st.booleans(),
)
def test_flags_do_not_depend_on_batching(seed: int, cuts: list[float], with_cmd: bool) -> None:
    rng = np.random.default_rng(seed)
    cmd_t = np.sort(rng.choice(np.arange(1, 300), 60, replace=False)).astype(np.int64) * NS // 10
    drive = rng.random(60) < 0.6
    cmd = make_chunk(
        Group.CMD,
        cmd_t,
        {
            "linear_m_s": np.where(drive, 0.3, 0.0),
            "angular_rad_s": np.where(rng.random(60) < 0.3, 0.4, 0.0),
        },
    )
    wt = np.arange(0, 30 * 18, dtype=np.int64) * NS // 18
    ws = np.where(rng.random(wt.shape[0]) < 0.5, 2.0, 0.0)
    wheels = make_chunk(Group.WHEELS, wt, {"speed_left_rad_s": ws, "speed_right_rad_s": ws})
    data = {Group.WHEELS: wheels, **({Group.CMD: cmd} if with_cmd else {})}
    rules = SegmentRules(settle_s=0.7, cmd_timeout_s=0.5)

    def flags(cuts_ns: list[int]) -> tuple[np.ndarray, ...]:
        state = MotionState(rules)
        parts = [state.update(b, b[Group.WHEELS].t_ns) for b in cut_batches(data, cuts_ns)]
        return tuple(
            np.concatenate([getattr(p, k) for p in parts])
            for k in ("standing", "straight", "drive_active", "standing_since_ns")
        )

    whole = flags([])
    cut = flags(sorted(int(c * NS) for c in cuts))
    for a, b in zip(whole, cut, strict=True):
        assert np.array_equal(a, b)
