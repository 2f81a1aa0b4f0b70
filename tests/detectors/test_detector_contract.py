"""Contract tests run over every registered detector (the Detector interface's promises)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import mowerwatch.detectors  # noqa: F401  (registers every built-in detector)
from mowerwatch.detectors.base import REGISTRY, Detector, DetectorOutput
from mowerwatch.engine.batching import make_chunk
from mowerwatch.signals import FAULT_CODES, G_M_S2, GROUP_FIELDS, Batch, Group, GroupChunk
from tests.detectors.detkit import NS, assert_identical, run, sim_log
from tests.detectors.synth import make_log

NAMES = sorted(REGISTRY)


@lru_cache(maxsize=4)
def _synth(fault: str, t_s: float) -> dict[Group, GroupChunk]:
    return make_log(30.0, seed=5, drive=((4.0, 18.0),), fault=fault, fault_t_s=t_s)[0]


def _logs() -> list[dict[Group, GroupChunk]]:
    return [
        _synth("lift_front", 12.0),
        _synth("lift_back", 23.0),
        sim_log("fault_free_mixed", 40.0, 2)[0],
    ]


def _constant_log(driving: bool, seconds: float = 20.0) -> dict[Group, GroupChunk]:
    n = int(seconds * 180)
    t = np.arange(n, dtype=np.int64) * NS // 180
    ones, zeros = np.ones(n), np.zeros(n)
    imu = make_chunk(
        Group.IMU,
        t,
        {
            "accel_x_m_s2": zeros,
            "accel_y_m_s2": zeros,
            "accel_z_m_s2": ones * G_M_S2,
            "gyro_x_rad_s": zeros,
            "gyro_y_rad_s": zeros,
            "gyro_z_rad_s": zeros,
            "quat_w": ones,
            "quat_x": zeros,
            "quat_y": zeros,
            "quat_z": zeros,
        },
    )
    wt = t[::10]
    m = wt.shape[0]
    spd = np.full(m, 2.449 if driving else 0.0)
    cur = np.full(m, 0.2827 if driving else 0.0)
    wheels = make_chunk(
        Group.WHEELS,
        wt,
        {
            "speed_left_rad_s": spd,
            "speed_right_rad_s": spd,
            "current_left_a": cur,
            "current_right_a": cur,
        },
    )
    ct = t[::18]
    cmd = make_chunk(
        Group.CMD,
        ct,
        {
            "linear_m_s": np.full(ct.shape[0], 0.3 if driving else 0.0),
            "angular_rad_s": np.zeros(ct.shape[0]),
        },
    )
    return {Group.IMU: imu, Group.WHEELS: wheels, Group.CMD: cmd}


def _check_shape(out: DetectorOutput) -> None:
    n = len(out)
    assert out.t_ns.dtype == np.int64 and out.fault_code.dtype == np.int8
    assert np.all(np.diff(out.t_ns) > 0)
    assert set(out.statistics) == set(out.thresholds)
    for arrays in (out.residuals, out.statistics, out.thresholds):
        for v in arrays.values():
            assert v.shape == (n,) and v.dtype == np.float64
    assert np.all((out.fault_code >= 0) & (out.fault_code < len(FAULT_CODES)))


@pytest.mark.parametrize("name", NAMES)
def test_detector_declares_its_interface(name: str) -> None:
    cls = REGISTRY[name]
    assert cls.name == name and cls.title and cls.requires
    for group, fields in cls.requires.items():
        assert set(fields) <= set(GROUP_FIELDS[group])
    det = cls()
    assert all(isinstance(v, float | int | str | bool) for v in det.settings().values())
    assert det.alarm is False


@pytest.mark.parametrize("name", NAMES)
def test_reset_restores_the_start_state_and_runs_are_deterministic(name: str) -> None:
    for data in _logs():
        det = REGISTRY[name]()
        first = run(det, data)
        _check_shape(first)
        again = run(det, data)  # run() resets first
        assert_identical(first, again)
        assert_identical(first, run(REGISTRY[name](), data))


@pytest.mark.parametrize("name", NAMES)
@settings(
    max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(cuts_s=st.lists(st.floats(0.0, 40.0, allow_nan=False), max_size=25), which=st.integers(0, 2))
def test_output_does_not_depend_on_how_the_log_is_cut(
    name: str, cuts_s: list[float], which: int
) -> None:
    data = _logs()[which]
    t0 = min(int(c.t_ns[0]) for c in data.values() if len(c))
    cuts = sorted({t0 + int(c * NS) for c in cuts_s})
    det = REGISTRY[name]()
    assert_identical(run(det, data), run(det, data, cuts))


@pytest.mark.parametrize("name", NAMES)
def test_output_is_the_same_when_fed_in_small_slices(name: str) -> None:
    data = _synth("lift_front", 12.0)
    cuts = list(range(0, 30 * NS, 37 * NS // 1000))  # every 37 ms, across every group
    det = REGISTRY[name]()
    assert_identical(run(det, data), run(det, data, cuts))


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("driving", [False, True])
def test_constant_input_raises_nothing(name: str, driving: bool) -> None:
    det = REGISTRY[name]()
    out = run(det, _constant_log(driving))
    _check_shape(out)
    assert not out.alarm.any()


@pytest.mark.parametrize("name", NAMES)
def test_all_nan_inputs_give_nan_residuals_and_no_alarm(name: str) -> None:
    data = {
        g: GroupChunk(g, c.t_ns, np.full_like(c.values, np.nan))
        for g, c in _synth("lift_front", 12.0).items()
    }
    out = run(REGISTRY[name](), data)
    _check_shape(out)
    assert not out.alarm.any()
    for v in out.residuals.values():
        assert np.isnan(v).all()


@pytest.mark.parametrize("name", NAMES)
def test_an_empty_batch_gives_an_empty_output(name: str) -> None:
    det: Detector = REGISTRY[name]()
    out = det.update(Batch(0, 10, {g: GroupChunk.empty(g) for g in GROUP_FIELDS}))
    assert len(out) == 0
    _check_shape(out)
