"""The isolation step of the combined decision: the fault-signature table, the evidence it
reads from synthetic inputs, the one-refinement rule, cut invariance and unchanged onsets."""

from __future__ import annotations

import itertools
import math
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mowerwatch.alarms import AlarmInterval
from mowerwatch.detectors.base import DetectorOutput
from mowerwatch.detectors.common import MowerGeometry
from mowerwatch.engine.batching import make_chunk
from mowerwatch.engine.isolation import (
    FEATURES,
    IsolationSettings,
    Isolator,
    evidence,
    isolate,
)
from mowerwatch.engine.replay import replay
from mowerwatch.engine.step import Combiner
from mowerwatch.geometry import pitch_rad, quat_from_rpy
from mowerwatch.signals import Batch, Fault, Group, GroupChunk, fault_code
from mowerwatch.sinks.memory import MemorySink
from mowerwatch.sources.arrays import ArraySource

NS = 1_000_000_000
T0 = 1_700_000_000_000_000_000
IMU_HZ, WHEEL_HZ = 180.0, 18.0
S = IsolationSettings()

# -- the signature table on evidence dicts -----------------------------------------------


def _quiet(**changes: float) -> dict[str, float]:
    """Evidence of an uneventful window while driving, with some values changed."""
    f = dict.fromkeys(FEATURES, 0.0)
    f["wheel_cmd_rad_s"] = 10.0
    f.update(changes)
    return f


@pytest.mark.parametrize(
    ("evidence_values", "fault", "rule"),
    [
        ({"accel_peak_m_s2": 20.0, "tilt_fwd_deg": 5.0}, Fault.COLLISION, "impact"),
        ({"tilt_left_deg": -6.0, "tilt_fwd_deg": 3.0}, Fault.LIFT_SIDE, "roll"),
        ({"tilt_fwd_deg": 6.0, "kf_rise_m": 0.05}, Fault.LIFT_BACK, "nose down"),
        ({"tilt_fwd_deg": 6.0, "kf_rise_m": math.nan}, Fault.LIFT_BACK, "nose down"),
        ({"tilt_fwd_deg": 6.0, "kf_rise_m": 0.001}, Fault.LIFT_FRONT, "nose down without rise"),
        ({"kf_rise_m": 0.03, "tilt_fwd_deg": -4.0}, Fault.LIFT_WHOLE, "rise"),
        ({"kf_rise_m": math.nan, "rise_m": 0.03}, Fault.LIFT_WHOLE, "rise"),
        ({"tilt_fwd_deg": -6.0}, Fault.LIFT_FRONT, "nose up"),
        ({"wheel_cmd_rad_s": 0.0, "accel_peak_m_s2": 3.0}, Fault.COLLISION, "push at rest"),
        ({"wheel_cmd_rad_s": 0.0, "wheel_speed_rad_s": 1.3}, Fault.WHEEL_SLIP, "wheels turn"),
        ({"accel_peak_before_m_s2": 5.0, "speed_error_rad_s": 2.0}, Fault.COLLISION, "impact"),
        ({"speed_error_rad_s": 2.0, "current_change_a": -0.3}, Fault.WHEEL_SLIP, "free spin"),
        (
            {"speed_error_rad_s": -1.0, "current_change_a": 0.4, "current_a": 0.4},
            Fault.COLLISION,
            "blocked",
        ),
        # a mower setting off against a wall: its wheels spin up against it at full grip
        ({"speed_error_rad_s": 2.0, "current_a": 0.8}, Fault.COLLISION, "pushing"),
        # held back but hardly driving (a slip while slowing down): not blocked
        (
            {"speed_error_rad_s": -1.0, "current_change_a": 0.4, "current_a": 0.1},
            Fault.WHEEL_SLIP,
            "grip lost",
        ),
        ({}, Fault.WHEEL_SLIP, "grip lost"),
    ],
)
def test_the_signature_table_names_each_class_by_its_signed_evidence(
    evidence_values: dict[str, float], fault: Fault, rule: str
) -> None:
    got, why = isolate(_quiet(**evidence_values), S)
    assert got is fault
    assert why.startswith(rule)


def test_a_small_tilt_counts_at_rest_but_not_while_driving() -> None:
    small = {"tilt_fwd_deg": 1.5, "kf_rise_m": 0.007}  # rises, but less than a whole lift
    assert isolate(_quiet(**small), S)[0] is Fault.WHEEL_SLIP
    assert isolate(_quiet(**small, wheel_cmd_rad_s=0.0), S)[0] is Fault.LIFT_BACK


def test_the_table_abstains_without_an_attitude() -> None:
    got, why = isolate(_quiet(tilt_fwd_deg=math.nan), S)
    assert got is None and "attitude" in why


# -- evidence from synthetic inputs --------------------------------------------------------


def _smooth(t_s: np.ndarray, t0: float, rise_s: float) -> np.ndarray:
    x = np.clip((t_s - t0) / rise_s, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _inputs(
    kind: str, *, speed_m_s: float = 0.5, yaw_rate: float = 0.0, slope_deg: float = 0.0
) -> dict[Group, GroupChunk]:
    """8 s of a mower driving (or standing, speed 0) on a plane, with an event from 5 s:
    ``back``/``front``/``side`` (8 deg tilt over 0.3 s), ``whole`` (5 cm rise over 0.4 s),
    ``hit`` (a 15 m/s^2 jolt, wheels held back, current up), ``slip`` (wheels 2 rad/s
    faster than commanded, current down), ``none``."""
    ti = np.arange(0.0, 8.0, 1.0 / IMU_HZ)
    tw = np.arange(0.0, 8.0, 1.0 / WHEEL_HZ)
    tc = np.arange(0.0, 8.0, 0.1)
    tilt = np.radians(8.0) * _smooth(ti, 5.0, 0.3)
    pitch = {"back": tilt, "front": -tilt}.get(kind, 0.0 * ti)
    roll = tilt if kind == "side" else 0.0 * ti
    yaw = yaw_rate * ti
    # a plane slope rising towards world +x: the body's attitude follows the heading
    slope = np.radians(slope_deg)
    pitch = pitch - slope * np.cos(yaw)
    roll = roll - slope * np.sin(yaw)  # heading +y: the right side is uphill
    q = quat_from_rpy(roll, pitch, yaw)
    acc = np.zeros((ti.shape[0], 3))
    acc[:, 2] = 9.82
    if kind == "whole":  # z = 0.05 * smooth(t): second derivative of the smoothstep
        u = np.clip((ti - 5.0) / 0.4, 0.0, 1.0)
        inside = (ti >= 5.0) & (ti <= 5.4)
        acc[:, 2] += np.where(inside, 0.05 * (6.0 - 12.0 * u) / 0.4**2, 0.0)
    if kind == "hit":
        acc[:, 0] += np.where((ti >= 5.0) & (ti < 5.05), -15.0, 0.0)
    gyro = np.zeros((ti.shape[0], 3))
    gyro[:, 2] = yaw_rate
    r, b = 0.1225, 0.46
    w_l = np.full(tw.shape[0], (speed_m_s - 0.5 * yaw_rate * b) / r)
    w_r = np.full(tw.shape[0], (speed_m_s + 0.5 * yaw_rate * b) / r)
    cur = np.full(tw.shape[0], 0.8 if speed_m_s else 0.0)
    after = tw >= 5.0
    if kind == "slip":
        w_l, w_r = w_l + 2.0 * after, w_r + 2.0 * after
        cur = cur - 0.3 * after
    if kind == "hit":
        w_l, w_r = w_l - 1.5 * after, w_r - 1.5 * after
        cur = cur + 0.5 * after
    imu = make_chunk(
        Group.IMU,
        T0 + np.round(ti * NS).astype(np.int64),
        {
            **{f"accel_{a}_m_s2": acc[:, i] for i, a in enumerate("xyz")},
            **{f"gyro_{a}_rad_s": gyro[:, i] for i, a in enumerate("xyz")},
            **{f"quat_{a}": q[:, i] for i, a in enumerate("wxyz")},
        },
    )
    wheels = make_chunk(
        Group.WHEELS,
        T0 + np.round(tw * NS).astype(np.int64),
        {
            "speed_left_rad_s": w_l,
            "speed_right_rad_s": w_r,
            "current_left_a": cur,
            "current_right_a": cur,
        },
    )
    cmd = make_chunk(
        Group.CMD,
        T0 + np.round(tc * NS).astype(np.int64),
        {
            "linear_m_s": np.full(tc.shape[0], speed_m_s),
            "angular_rad_s": np.full(tc.shape[0], yaw_rate),
        },
    )
    return {Group.IMU: imu, Group.WHEELS: wheels, Group.CMD: cmd}


def _evidence(data: dict[Group, GroupChunk], onset_s: float = 5.1) -> dict[str, float]:
    onset = T0 + round(onset_s * NS)
    t_r = onset + round(S.window_s * NS)
    rows = {g: (c.t_ns, c.values) for g, c in data.items()}
    return evidence(
        rows[Group.IMU], rows[Group.WHEELS], rows[Group.CMD], onset, t_r, S, MowerGeometry()
    )


@pytest.mark.parametrize(
    ("kind", "speed", "fault"),
    [
        ("back", 0.5, Fault.LIFT_BACK),
        ("front", 0.5, Fault.LIFT_FRONT),
        ("side", 0.5, Fault.LIFT_SIDE),
        ("whole", 0.5, Fault.LIFT_WHOLE),
        ("hit", 0.5, Fault.COLLISION),
        ("slip", 0.5, Fault.WHEEL_SLIP),
        ("back", 0.0, Fault.LIFT_BACK),
        ("whole", 0.0, Fault.LIFT_WHOLE),
    ],
)
def test_synthetic_events_are_named_by_their_evidence(
    kind: str, speed: float, fault: Fault
) -> None:
    f = _evidence(_inputs(kind, speed_m_s=speed))
    assert isolate(f, S)[0] is fault, f


def test_the_tilt_signs_follow_rep103() -> None:
    assert _evidence(_inputs("back"))["tilt_fwd_deg"] > 5.0  # nose down +
    assert _evidence(_inputs("front"))["tilt_fwd_deg"] < -5.0
    assert _evidence(_inputs("side"))["tilt_left_deg"] > 5.0  # left side up +
    assert _evidence(_inputs("whole"))["rise_m"] == pytest.approx(0.05, abs=0.015)


def test_turning_on_a_slope_is_not_a_tilt() -> None:
    # 1 rad/s on a 15 deg slope: pitch and roll swing by degrees within the lookback...
    data = _inputs("none", yaw_rate=1.0, slope_deg=15.0)
    imu = data[Group.IMU]
    pitch = pitch_rad(imu.cols("quat_w", "quat_x", "quat_y", "quat_z"))
    lookback = (imu.t_ns > T0 + round(3.5 * NS)) & (imu.t_ns <= T0 + round(5.3 * NS))
    assert np.degrees(np.ptp(pitch[lookback])) > 10.0
    f = _evidence(data)
    assert abs(f["tilt_fwd_deg"]) < 0.5 and abs(f["tilt_left_deg"]) < 0.5
    # ...and a lift on that slope still reads as one
    f = _evidence(_inputs("back", yaw_rate=1.0, slope_deg=15.0))
    assert f["tilt_fwd_deg"] > 5.0


# -- the combined decision with the isolation ---------------------------------------------


class _Fixed:
    """A detector double: alarms with ``label`` for IMU samples in [on_ns, off_ns)."""

    in_combined = True

    def __init__(self, name: str, label: Fault, on_ns: int, off_ns: int) -> None:
        self.name, self.label, self.on_ns, self.off_ns = name, label, on_ns, off_ns

    def output(self, batch: Batch) -> DetectorOutput:
        t = batch[Group.IMU].t_ns
        on = (t >= self.on_ns) & (t < self.off_ns)
        code = np.where(on, fault_code(self.label), 0).astype(np.int8)
        return DetectorOutput(t_ns=t, fault_code=code)


def _combine(
    data: dict[Group, GroupChunk], dets: list[_Fixed], cuts_ns: list[int], isolate_on: bool = True
) -> tuple[Combiner, list[tuple[int, int]], list[AlarmInterval]]:
    """Run a Combiner (with an Isolator) over ``data`` cut at ``cuts_ns``; return it, the
    level's change points and the intervals."""
    iso = Isolator() if isolate_on else None
    comb = Combiner([d.name for d in dets], iso)
    t_all = np.concatenate([c.t_ns for c in data.values()])
    edges = sorted({int(t_all.min()) - 1, *cuts_ns, int(t_all.max())})
    level: list[tuple[int, int]] = []
    for lo, hi in itertools.pairwise(edges):
        groups = {}
        for g, c in data.items():
            m = (c.t_ns > lo) & (c.t_ns <= hi)
            groups[g] = GroupChunk(g, c.t_ns[m], c.values[m])
        batch = Batch(lo, hi, groups)
        if iso is not None:
            iso.observe(batch)
        t, codes = comb.update({d.name: d.output(batch) for d in dets}, hi)
        if iso is not None:
            iso.trim(hi)
        level += list(zip(t.tolist(), codes.tolist(), strict=True))
    return comb, level, comb.finish(int(t_all.max()))


def _imu_time(data: dict[Group, GroupChunk], t_s: float) -> int:
    t = data[Group.IMU].t_ns
    return int(t[np.searchsorted(t, T0 + round(t_s * NS))])


def test_the_label_is_refined_once_at_onset_plus_the_window() -> None:
    data = _inputs("back")
    on, off = _imu_time(data, 5.1), _imu_time(data, 7.0)
    slip = _Fixed("slip", Fault.WHEEL_SLIP, on, off)
    later = _Fixed("later", Fault.COLLISION, _imu_time(data, 5.5), _imu_time(data, 5.6))
    comb, level, alarms = _combine(data, [slip, later], [])
    t_r = on + round(S.window_s * NS)
    # the stop at the detector's onset with its label, the class at onset + window, no more
    assert level == [(on, fault_code("wheel_slip")), (t_r, fault_code("lift_back")), (off, 0)]
    assert alarms == [AlarmInterval(on, off, "lift_back", "wheel_slip", t_r)]
    assert len(comb.decisions) == 1 and comb.decisions[0][0].rule == "nose down"


def test_an_alarm_that_cleared_before_its_isolation_still_gets_its_class() -> None:
    data = _inputs("back")
    on, off = _imu_time(data, 5.1), _imu_time(data, 5.15)
    _, level, alarms = _combine(data, [_Fixed("slip", Fault.WHEEL_SLIP, on, off)], [])
    assert level == [(on, fault_code("wheel_slip")), (off, 0)]  # the level is not rewritten
    assert alarms == [AlarmInterval(on, off, "lift_back", "wheel_slip", on + 200_000_000)]


def test_without_attitude_the_onset_label_stays() -> None:
    data = _inputs("back")
    imu = data[Group.IMU]
    values = imu.values.copy()
    values[:, 6:10] = np.nan  # no orientation
    data[Group.IMU] = GroupChunk(Group.IMU, imu.t_ns, values)
    on, off = _imu_time(data, 5.1), _imu_time(data, 6.0)
    comb, _, alarms = _combine(data, [_Fixed("slip", Fault.WHEEL_SLIP, on, off)], [])
    assert alarms == [AlarmInterval(on, off, "wheel_slip", "wheel_slip", None)]
    assert comb.decisions[0][0].fault is None


@settings(max_examples=25, deadline=None)
@given(cuts_s=st.lists(st.floats(0.0, 8.0, allow_nan=False), max_size=12))
def test_levels_intervals_and_decisions_do_not_depend_on_the_batch_cut(
    cuts_s: list[float],
) -> None:
    data = _inputs("side")
    dets = [
        _Fixed("a", Fault.WHEEL_SLIP, _imu_time(data, 5.1), _imu_time(data, 5.16)),
        _Fixed("b", Fault.COLLISION, _imu_time(data, 5.12), _imu_time(data, 6.0)),
        _Fixed("c", Fault.EXTERNAL_FORCE, _imu_time(data, 6.5), _imu_time(data, 7.9)),
    ]
    ref = _combine(data, dets, [])
    got = _combine(data, dets, [T0 + round(c * NS) for c in cuts_s])
    assert got[1] == ref[1] and got[2] == ref[2]
    assert [d for d, _ in got[0].decisions] == [d for d, _ in ref[0].decisions]


def test_onsets_and_ends_are_those_of_the_fast_decision() -> None:
    data = _inputs("front")
    dets = [
        _Fixed("a", Fault.WHEEL_SLIP, _imu_time(data, 5.1), _imu_time(data, 5.3)),
        _Fixed("b", Fault.COLLISION, _imu_time(data, 5.2), _imu_time(data, 6.0)),
        _Fixed("c", Fault.LIFT_SIDE, _imu_time(data, 6.5), _imu_time(data, 6.52)),
    ]
    _, _, with_iso = _combine(data, dets, [])
    _, _, fast = _combine(data, dets, [], isolate_on=False)
    assert [(a.start_ns, a.end_ns) for a in with_iso] == [(a.start_ns, a.end_ns) for a in fast]
    assert [a.fault for a in fast] == ["wheel_slip", "collision", "lift_side"]
    assert {a.fault for a in with_iso} == {"lift_front"}


# -- a simulated log through the real detectors ----------------------------------------------


@lru_cache(maxsize=1)
def _sim_lift_back() -> tuple[dict[Group, GroupChunk], list[object]]:
    from mowerwatch.sim import simulate

    res = simulate("lift_back_driving", 30.0, seed=3)
    return dict(res.groups), list(res.truth)


def _replay(batch_s: float, chunk_rows: int) -> tuple[list[AlarmInterval], MemorySink]:
    from mowerwatch.engine.setup import make_detectors

    data, _ = _sim_lift_back()
    src = ArraySource(data, chunk_rows=chunk_rows)
    dets, _ = make_detectors(src.available, None, None)
    sink = MemorySink()
    res = replay(src, dets, sink, batch_ns=round(batch_s * NS), batch_rows=10**9)
    return res.alarms, sink


def test_a_simulated_replay_gives_the_same_labels_however_it_is_batched() -> None:
    ref, ref_sink = _replay(100.0, 4096)
    assert ref and all(a.onset_fault is not None for a in ref)
    assert any(a.label_refined_at_ns is not None for a in ref)
    assert ref_sink.isolation and "isolation" in ref_sink.isolation[0][1]
    for batch_s, rows in ((0.37, 7), (1.3, 100), (5.0, 999)):
        got, sink = _replay(batch_s, rows)
        assert got == ref
        assert sink.isolation == ref_sink.isolation


def test_a_refined_alarm_says_so_in_the_report_form() -> None:
    a = AlarmInterval(1, 5, "lift_back", "wheel_slip", 3)
    assert a.to_dict() == {
        "start_ns": 1,
        "end_ns": 5,
        "fault": "lift_back",
        "onset_fault": "wheel_slip",
        "label_refined_at_ns": 3,
    }
    assert AlarmInterval(1, 5, "collision").to_dict() == {
        "start_ns": 1,
        "end_ns": 5,
        "fault": "collision",
    }


def test_the_recording_shows_why_each_label_was_chosen(tmp_path: Path) -> None:
    from mowerwatch.engine.setup import make_detectors
    from mowerwatch.engine.step import IsolationSink
    from mowerwatch.sinks.rerun_sink import ISOLATION_PATH, RerunSink
    from tests import rrdutil

    data, _ = _sim_lift_back()
    src = ArraySource(data)
    dets, _ = make_detectors(src.available, None, None)
    path = tmp_path / "iso.rrd"
    sink = RerunSink(recording_name="isolation", save=path)
    assert isinstance(sink, IsolationSink)
    res = replay(src, dets, sink)
    lines = rrdutil.text_log(path, ISOLATION_PATH)
    refined = [a for a in res.alarms if a.label_refined_at_ns is not None]
    assert [t for t, _, _ in lines] == [a.label_refined_at_ns for a in refined]
    for (_, level, text), a in zip(lines, refined, strict=True):
        assert level == "INFO"
        assert f": {a.fault} by " in text and f"(onset {a.onset_fault})" in text
        assert "tilt_fwd_deg" in text and "kf_rise_m" in text


def test_a_small_slow_side_lift_of_a_standing_mower_is_named_by_its_roll() -> None:
    # issue 12 (tuning logs, side lifts of 5-7 deg in pauses): rising over up to 1 s, the
    # mower has rolled only 0.7-0.9 deg at the decision time, no impact, a little rise; at
    # the 1 deg tilt of a standing lift this fell through to "push at rest" (collision)
    slow = {"tilt_left_deg": -0.7, "tilt_fwd_deg": 0.05, "accel_peak_m_s2": 0.2}
    slow |= {"kf_rise_m": 0.002, "rise_m": 0.004, "wheel_cmd_rad_s": 0.0}
    assert isolate(_quiet(**slow), S) == (Fault.LIFT_SIDE, "roll")
    # driving, the same roll is no evidence (rough ground rolls the mower by more)
    assert isolate(_quiet(**slow | {"wheel_cmd_rad_s": 10.0}), S)[0] is not Fault.LIFT_SIDE
    # a push at rest jolts (rule 1) before its roll is looked at; below the roll: a push
    assert isolate(_quiet(**slow | {"accel_peak_m_s2": 15.0}), S)[0] is Fault.COLLISION
    assert isolate(_quiet(**slow | {"tilt_left_deg": 0.3}), S)[0] is Fault.COLLISION


# -- a lift set down again ------------------------------------------------------------------


@pytest.mark.parametrize(
    ("set_down_s", "labels"),
    [(None, ["lift_front", "lift_front"]), (0.0, ["lift_front", "lift_back"])],
)
def test_a_front_lift_set_down_again_keeps_the_lifts_name(
    set_down_s: float | None, labels: list[str]
) -> None:
    """The shipped front lift: as it is set down the nose comes down (a back lift's sign) and
    a second alarm starts; its tilt brings the mower back toward the attitude before the
    lift, so the isolation names it as the front lift (rule ``set down``), not a back lift."""
    from mowerwatch.engine.isolation import IsolationSettings
    from mowerwatch.engine.setup import make_detectors
    from mowerwatch.sources.rosbag_source import open_log

    src = open_log(Path(__file__).resolve().parents[2] / "samples" / "lift_front_driving.bag")
    dets, skipped = make_detectors(src.available)
    settings = IsolationSettings() if set_down_s is None else IsolationSettings(set_down_s=0.0)
    res = replay(src, dets, MemorySink(), skipped=skipped, isolation=settings)
    assert [a.fault for a in res.alarms] == labels
    assert [a.onset_fault for a in res.alarms] == ["lift_front", "lift_back"]
