"""Standstill detector: any change beyond rest noise while no drive command is active."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from scipy.stats import norm

from mowerwatch.detectors.base import CalibrationData
from mowerwatch.detectors.standstill import CHANNELS, Standstill
from mowerwatch.engine.batching import make_chunk
from mowerwatch.errors import CalibrationError
from mowerwatch.signals import GROUP_FIELDS, Group, GroupChunk
from tests.detectors.detkit import (
    NS,
    detections,
    false_onsets,
    intervals,
    onsets_s,
    run,
    sim_calibration,
    sim_log,
)
from tests.detectors.synth import make_log

# drive 6-26 s; standing settles at 27 s, reference window 27-28 s, evaluated from 28 s
FAULT_T_S = 30.0


@pytest.mark.parametrize(
    ("fault", "label"),
    [
        ("lift_front", "lift_front"),
        ("lift_back", "lift_back"),
        ("lift_side", "lift_side"),
        ("lift_whole", "lift_whole"),
        ("collision", "collision"),
        ("push", "wheel_slip"),
    ],
)
def test_standstill_finds_a_standing_force_at_once_with_its_label(fault: str, label: str) -> None:
    data, _ = make_log(fault=fault, fault_t_s=FAULT_T_S)
    found = onsets_s(run(Standstill(), data), 0)
    assert found, "no alarm"
    t_first, first_label = found[0]
    assert FAULT_T_S <= t_first < FAULT_T_S + 0.15
    assert first_label == label


def test_standstill_stays_quiet_on_a_fault_free_log() -> None:
    data, _ = make_log(seed=1)
    out = run(Standstill(), data)
    assert not out.alarm.any()
    # it did evaluate the standing periods (0-6 s needs settle + learning: from 2 s on)
    t_s = out.t_ns / NS
    evaluated = np.isfinite(out.statistics["gyro_y"])
    assert evaluated[(t_s > 2.1) & (t_s < 6.0)].all() and evaluated[t_s > 28.1].all()
    # driving and settling: nothing; the second pause's reference window (27-28 s): the
    # gyros against the bias kept from the first pause, the other channels not yet
    assert not evaluated[(t_s > 6.0) & (t_s < 27.0)].any()
    learning = (t_s > 27.05) & (t_s < 27.95)
    assert evaluated[learning].all()
    assert not np.isfinite(out.statistics["roll"][learning]).any()


def test_standstill_ignores_forces_while_driving() -> None:
    data, _ = make_log(fault="lift_front", fault_t_s=15.0)
    assert not run(Standstill(), data).alarm.any()


def test_a_force_inside_the_reference_window_is_not_learned_as_noise() -> None:
    # tilt starts during the first reference window (27-28 s); the set-down ramp is 29.9-30.2 s
    data, _ = make_log(fault="lift_side", fault_t_s=27.2, fault_len_s=3.0)
    det = Standstill()
    found = onsets_s(run(det, data), 0)
    learned = np.median(np.vstack(det._imu.window_sigmas), axis=0)
    roll = list(det._imu.names).index("roll")
    assert learned[roll] < 0.005  # rest noise (0.002 rad), not the tilt ramp
    # the gyro test of the learning time finds the lift itself, not only its set-down
    assert found[0][1] == "lift_side" and 27.2 <= found[0][0] <= 27.3
    assert any(29.9 <= t_s <= 30.0 for t_s, _ in found)


def test_a_lift_soon_after_a_stop_is_found_while_the_reference_is_learned() -> None:
    # issue 12 (held-out lift_side/standing miss): the first window after a stop on rough
    # ground is rejected (the mower still settles), the next one holds the lift, and every
    # window after it too while the mower is held up: without the learning-time gyro test
    # the lift was never evaluated
    for fault, label in (("lift_side", "lift_side"), ("lift_front", "lift_front")):
        data, _ = make_log(fault=fault, fault_t_s=27.5, fault_len_s=4.0)
        found = onsets_s(run(Standstill(), data), 0)
        assert found and 27.5 <= found[0][0] < 27.6 and found[0][1] == label
        # the very first pause has no kept gyro bias: a lift there waits for a reference
        early, _ = make_log(fault=fault, fault_t_s=1.5, fault_len_s=3.0)
        out = run(Standstill(), early)
        assert not np.isfinite(out.statistics["gyro_x"][out.t_ns < 2 * NS]).any()


def test_without_commands_the_wheels_tell_standing_and_a_lift_is_found() -> None:
    data, _ = make_log(fault="lift_back", fault_t_s=FAULT_T_S, with_cmd=False)
    found = onsets_s(run(Standstill(), data), 0)
    assert found and found[0][1] == "lift_back" and FAULT_T_S <= found[0][0] < FAULT_T_S + 0.15


def test_with_the_imu_alone_standstill_never_alarms() -> None:
    data, _ = make_log(fault="lift_back", fault_t_s=FAULT_T_S, with_cmd=False)
    out = run(Standstill(), {Group.IMU: data[Group.IMU]})
    assert not out.alarm.any()
    assert all(np.isnan(v).all() for v in out.residuals.values())


def test_gaussian_evaluation_at_five_percent_alarms_far_more_often_than_cusum() -> None:
    data, _ = make_log(seed=2)
    gauss = run(Standstill(evaluation="gaussian", alpha=0.05), data)
    cusum = run(Standstill(), data)
    assert gauss.alarm.mean() > 0.3 and not cusum.alarm.any()


def test_fit_recovers_the_rest_noise_of_each_channel() -> None:
    logs = [make_log(seed=s)[0] for s in (3, 4)]
    table = Standstill.fit(CalibrationData(logs))
    assert table["gyro_x_sigma"] == pytest.approx(0.002, rel=0.1)
    assert table["accel_z_sigma"] == pytest.approx(0.03, rel=0.1)
    assert table["pitch_sigma"] == pytest.approx(0.002, rel=0.1)
    assert table["gyro_x_sigma_unit"] == "rad/s" and table["accel_z_sigma_unit"] == "m/s2"
    assert table["wheel_left_sigma"] == 0.0  # the synthetic wheels read exactly 0 at rest
    det = Standstill(calibration=table)
    assert det.settings()["accel_z_sigma"] == table["accel_z_sigma"]


def test_fit_without_a_standing_segment_says_what_is_missing() -> None:
    data, _ = make_log(duration_s=20.0, drive=((0.0, 20.0),))
    with pytest.raises(CalibrationError, match=r"no standing segment .* standstill needs one"):
        Standstill.fit(CalibrationData([data]))


STANDING_CASES = ["lift_front", "lift_back", "lift_side", "lift_whole", "collision", "wheel_slip"]


@pytest.mark.parametrize("kind", STANDING_CASES)
def test_standstill_detects_every_simulated_standing_event_with_its_label(kind: str) -> None:
    data, truth, _ = sim_log(f"{kind}_standing", 60.0, 3)
    table: dict[str, Any] = sim_calibration()["standstill"]
    out = run(Standstill(calibration=table), data)
    found = detections(out, truth)
    assert len(found) >= 2
    for event, hit in found:
        assert hit is not None, f"missed {event}"
        assert hit.start_ns - event.start_ns < 0.2 * NS
    # the label is among the event's alarm labels (the first may be a generic onset)
    labels = {iv.fault for iv in intervals(out)}
    assert kind in labels


@pytest.mark.parametrize(
    "scenario", ["fault_free_standing", "fault_free_mixed", "fault_free_turns"]
)
def test_standstill_is_quiet_on_fault_free_simulated_logs(scenario: str) -> None:
    data, truth, _ = sim_log(scenario, 120.0, 4)
    for det in (Standstill(), Standstill(calibration=sim_calibration()["standstill"])):
        out = run(det, data)
        assert false_onsets(out, truth) == []


def test_every_channel_has_a_residual_statistic_and_threshold() -> None:
    out = run(Standstill(), make_log(duration_s=10.0)[0])
    assert set(out.statistics) == set(CHANNELS) == set(out.thresholds)
    assert len(out.residuals) == len(CHANNELS)


def _with_creep(data: dict[Group, GroupChunk], start_s: float) -> dict[Group, GroupChunk]:
    """The log with a slow turn added to gyro z from ``start_s`` on, as the simulator's
    speed loop makes after a set-down or a push: unwinding its integrator, it creeps the
    wheels for 10-20 s (in gyro sigmas, 0.002 rad/s: 26 at the start, 6 after 3 s, 2.6
    after 6 s, below 1 after 11 s)."""
    imu = data[Group.IMU]
    t_s = imu.t_ns / NS
    dt_s = np.clip(t_s - start_s, 0.0, None)
    creep_rad_s = -0.002 * (20.0 * np.exp(-dt_s / 1.5) + 6.0 * np.exp(-dt_s / 6.0))
    values = imu.values.copy()
    values[:, GROUP_FIELDS[Group.IMU].index("gyro_z_rad_s")] += np.where(
        t_s >= start_s, creep_rad_s, 0.0
    )
    fields = dict(zip(GROUP_FIELDS[Group.IMU], values.T, strict=True))
    return {**data, Group.IMU: make_chunk(Group.IMU, imu.t_ns, fields)}


# the thesis reproduction's tuned test: |z| > 5.25 sigma per channel (docs/results.md, sec. 2)
TUNED_GAUSSIAN: dict[str, Any] = {
    "evaluation": "gaussian",
    "alpha": len(CHANNELS) * 2 * float(norm.sf(5.25)),
}


@pytest.mark.parametrize("settings", [{}, TUNED_GAUSSIAN], ids=["cusum", "tuned_gaussian"])
@pytest.mark.parametrize(
    ("fault", "creep_from_s"),
    [("lift_side", 32.0), ("collision", 30.15), ("collision", 32.0)],
    ids=["set_down_after_side_lift", "after_a_push", "starting_after_the_rearm"],
)
def test_a_standing_event_followed_by_a_slow_wheel_creep_raises_no_later_alarm(
    fault: str, creep_from_s: float, settings: dict[str, Any]
) -> None:
    # event 30-32 s; the creep decays within the re-arm, re-learn and evaluation that follow
    table = Standstill.fit(CalibrationData([make_log(seed=s)[0] for s in (3, 4)]))
    for seed in range(4):
        data, _ = make_log(duration_s=60.0, seed=seed, fault=fault, fault_t_s=30.0)
        found = onsets_s(
            run(Standstill(calibration=table, **settings), _with_creep(data, creep_from_s)), 0
        )
        assert found and found[0][1] == fault and 30.0 <= found[0][0] < 30.15
        later = [(t_s, label) for t_s, label in found if t_s > 33.0]  # event end + 1 s
        assert later == [], f"seed {seed}: alarms after the event {later}"


def _with_tilt(
    data: dict[Group, GroupChunk], t0_s: float, t1_s: float, deg: float
) -> dict[Group, GroupChunk]:
    """The log with the body pitched nose down by ``deg`` more, ramped in from t0 to t1 (s):
    quaternion and specific force (gravity's share on x) rotated about body y."""
    imu = data[Group.IMU]
    t_s = imu.t_ns / NS
    d = np.radians(deg) * np.clip((t_s - t0_s) / (t1_s - t0_s), 0.0, 1.0)
    cols = {f: imu.col(f).copy() for f in GROUP_FIELDS[Group.IMU]}
    w, x, y, z = (cols[f"quat_{c}"] for c in "wxyz")
    c, s = np.cos(d / 2), np.sin(d / 2)  # q * (c, 0, s, 0)
    cols["quat_w"], cols["quat_x"] = w * c - y * s, x * c - z * s
    cols["quat_y"], cols["quat_z"] = y * c + w * s, z * c + x * s
    ax, az = cols["accel_x_m_s2"], cols["accel_z_m_s2"]
    cols["accel_x_m_s2"] = ax * np.cos(d) - az * np.sin(d)
    cols["accel_z_m_s2"] = ax * np.sin(d) + az * np.cos(d)
    return {**data, Group.IMU: make_chunk(Group.IMU, imu.t_ns, cols)}


def test_a_slow_settling_tilt_in_a_pause_is_followed_and_a_lift_is_still_found() -> None:
    # issue 12: after a stop on rough ground the mower creeps over a root and tilts by
    # ~0.5 deg over seconds; a fixed reference summed that into an alarm
    table = Standstill.fit(CalibrationData([make_log(seed=s)[0] for s in (3, 4)]))
    data, _ = make_log(seed=1)  # standing from 26 s, evaluated from 28 s
    slow = _with_tilt(data, 29.0, 37.0, 0.6)
    assert onsets_s(run(Standstill(calibration=table, follow_s=0.0), slow), 0)  # it alarmed
    assert onsets_s(run(Standstill(calibration=table), slow), 0) == []
    # a 5 deg nose-down tilt within 0.5 s (no gyro in this synthetic tilt): found as soon
    # as with the fixed reference, with the same first labels
    lift = _with_tilt(data, 30.0, 30.5, 5.0)
    found = onsets_s(run(Standstill(calibration=table), lift), 0)
    fixed = onsets_s(run(Standstill(calibration=table, follow_s=0.0), lift), 0)
    assert found and 30.0 <= found[0][0] < 30.1 and found[0] == fixed[0]
    assert [label for _, label in found[:2]] == [label for _, label in fixed[:2]]
    assert all(abs(a[0] - b[0]) < 0.01 for a, b in zip(found[:2], fixed[:2], strict=True))
    assert any(label == "lift_back" for _, label in found)


def test_a_cut_inside_a_disturbance_does_not_move_the_rearm() -> None:
    # the first alarm of each batch inside an ongoing disturbance used to count as motion,
    # so a cut 2 s into a standing lift re-armed one sample later than the uncut log
    data, _ = make_log(fault="lift_front", fault_t_s=FAULT_T_S, fault_len_s=4.0)
    det = Standstill()
    whole = run(det, data)
    for cut_s in (FAULT_T_S + 0.5, FAULT_T_S + 2.0, FAULT_T_S + 3.9):
        cut = run(det, data, [int(cut_s * NS)])
        np.testing.assert_array_equal(whole.fault_code, cut.fault_code)
        for k, r in whole.residuals.items():
            np.testing.assert_array_equal(r, cut.residuals[k], err_msg=k)


def _with_yaw(data: dict[Group, GroupChunk], start_s: float, rate: Any) -> dict[Group, GroupChunk]:
    """The log with ``rate(dt)`` (rad/s, ``dt`` = s since ``start_s``) added to gyro z from
    ``start_s`` on."""
    imu = data[Group.IMU]
    t_s = imu.t_ns / NS
    values = imu.values.copy()
    dt_s = np.clip(t_s - start_s, 0.0, None)
    values[:, GROUP_FIELDS[Group.IMU].index("gyro_z_rad_s")] += np.where(
        t_s >= start_s, rate(dt_s), 0.0
    )
    fields = dict(zip(GROUP_FIELDS[Group.IMU], values.T, strict=True))
    return {**data, Group.IMU: make_chunk(Group.IMU, imu.t_ns, fields)}


def test_a_reference_learned_while_the_mower_still_turns_after_a_stop_is_not_taken() -> None:
    # issue 12 (tuning logs): after a stop, or a set-down while the reference was learned,
    # the speed loop turns the standing mower at ~8 gyro sigmas, decaying over ~6 s: too
    # slowly for the trend test, so a window still turning became the gyro reference and
    # the decay itself summed into a gyro-z external_force 5-10 s later. Every window must
    # now show the gyros at the rate bias kept from the last accepted reference (the first
    # pause's), as after a re-arm; a lift in that wait is still found by the gyro test.
    table = Standstill.fit(CalibrationData([make_log(seed=s)[0] for s in (3, 4)]))
    for seed in range(3):
        data, _ = make_log(duration_s=60.0, seed=seed)  # standing from 26 s
        turning = _with_yaw(data, 26.0, lambda dt: -0.002 * 12.0 * np.exp(-dt / 6.0))
        assert onsets_s(run(Standstill(calibration=table), turning), 0) == [], seed
        lift, _ = make_log(duration_s=60.0, seed=seed, fault="lift_side", fault_t_s=33.0)
        found = onsets_s(
            run(
                Standstill(calibration=table),
                _with_yaw(lift, 26.0, lambda dt: -0.002 * 12.0 * np.exp(-dt / 6.0)),
            ),
            0,
        )
        assert found and 33.0 <= found[0][0] < 33.15 and found[0][1] == "lift_side", found


def _with_steps(
    data: dict[Group, GroupChunk], steps: dict[str, tuple[float, float]]
) -> dict[Group, GroupChunk]:
    """The log with IMU field ``name`` raised by ``size`` (its unit) from ``t_s`` on, for
    ``steps = {name: (t_s, size)}``."""
    imu = data[Group.IMU]
    t_s = imu.t_ns / NS
    values = imu.values.copy()
    for name, (t0_s, size) in steps.items():
        values[:, GROUP_FIELDS[Group.IMU].index(name)] += np.where(t_s >= t0_s - 1e-9, size, 0.0)
    fields = dict(zip(GROUP_FIELDS[Group.IMU], values.T, strict=True))
    return {**data, Group.IMU: make_chunk(Group.IMU, imu.t_ns, fields)}


@pytest.mark.parametrize(("gyro", "label"), [("gyro_x", "lift_side"), ("gyro_y", "lift_front")])
def test_a_vertical_push_while_a_gyro_builds_up_is_named_as_that_tilt_lift(
    gyro: str, label: str
) -> None:
    # issue 12 (tuning logs: side lifts of 5-10 deg in pauses, 12 of 19 first labelled
    # lift_whole): a tilt lift pushes the IMU up (accel z, 10 sigmas) a sample before the
    # gyro about the lifted axis starts (7 sigmas, nose up: gyro y < 0); the vertical
    # alarm comes while that gyro builds up but before it alarms
    table = Standstill.fit(CalibrationData([make_log(seed=s)[0] for s in (3, 4)]))
    dt = 1.0 / 180.0
    rate = (1.0 if gyro == "gyro_x" else -1.0) * 7.0 * table[f"{gyro}_sigma"]
    for seed in range(3):
        data, _ = make_log(seed=seed)  # standing from 26 s, evaluated from 28 s
        steps = {"accel_z_m_s2": (30.0, 0.3), f"{gyro}_rad_s": (30.0 + dt, rate)}
        found = onsets_s(run(Standstill(calibration=table), _with_steps(data, steps)), 0)
        assert found and 30.0 <= found[0][0] < 30.03, found
        assert found[0][1] == label, found
    # the vertical push alone is a whole lift
    data, _ = make_log(seed=0)
    found = onsets_s(
        run(Standstill(calibration=table), _with_steps(data, {"accel_z_m_s2": (30.0, 0.3)})), 0
    )
    assert found and found[0][1] == "lift_whole", found
