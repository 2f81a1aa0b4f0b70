"""Random streams: keyed by (seed, scenario), and suites that never reuse a seed across roles."""

from __future__ import annotations

import numpy as np
import pytest

from mowerwatch.signals import Group
from mowerwatch.sim import simulate
from mowerwatch.sim.seeding import rng_for
from mowerwatch.sim.suites import (
    CALIBRATION_SEEDS_FROM,
    HELD_OUT_SEEDS_FROM,
    SUITES,
    SuiteEntry,
)

QUIET_S = 30.0
"""Run length for the noise comparisons; the first event starts at 8-12 s."""


def _quiet_imu(scenario: str, seed: int) -> np.ndarray:
    """IMU rows (GROUP_FIELDS order) of the first 7.5 s, before any event of the run."""
    res = simulate(scenario, QUIET_S, seed=seed)
    first_s = min((ev.start_s for ev in res.plan.events), default=QUIET_S)
    assert first_s >= 7.5
    t_s = res.t_s(Group.IMU)
    return np.asarray(res.groups[Group.IMU].values[t_s < 7.5])


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(a, b)[0, 1])


def test_two_standing_scenarios_with_the_same_seed_have_independent_imu_noise() -> None:
    a = _quiet_imu("lift_front_standing", 0)
    b = _quiet_imu("collision_standing", 0)
    n = min(len(a), len(b))
    assert n > 1000
    # gyro x, y, z and accel x, y, z: pure noise while standing; |r| of independent noise
    # over ~1350 samples is ~0.03 (1 sigma); before the fix it was exactly 1.0
    for col in (0, 1, 2, 3, 4, 5):
        assert abs(_corr(a[:n, col], b[:n, col])) < 0.12, col
    assert np.std(a[:n, 3]) > 0 and not np.array_equal(a[:n, 3], b[:n, 3])


def test_same_scenario_and_seed_repeat_the_noise_and_another_seed_does_not() -> None:
    a = _quiet_imu("lift_whole_standing", 1)
    b = _quiet_imu("lift_whole_standing", 1)
    c = _quiet_imu("lift_whole_standing", 2)
    np.testing.assert_array_equal(a, b)
    n = min(len(a), len(c))
    assert abs(_corr(a[:n, 3], c[:n, 3])) < 0.12


def test_standing_current_noise_is_not_shared_between_scenarios() -> None:
    cur = []
    for scenario in ("lift_back_standing", "wheel_slip_standing"):
        res = simulate(scenario, QUIET_S, seed=1)
        w = res.groups[Group.WHEELS]
        cur.append(w.col("current_left_a")[res.t_s(Group.WHEELS) < 7.5])
    assert len(cur[0]) > 100
    assert not np.array_equal(cur[0], cur[1])


def test_streams_differ_by_scenario_and_by_name_but_repeat_for_the_same_key() -> None:
    draw = {
        (s, k): rng_for(0, s, k).standard_normal(8)
        for s in ("fault_free_mixed", "fault_free_slopes")
        for k in ("imu", "wheel", "plan", "terrain")
    }
    values = [v.tobytes() for v in draw.values()]
    assert len(set(values)) == len(values)
    np.testing.assert_array_equal(
        rng_for(0, "fault_free_mixed", "imu").standard_normal(8), draw[("fault_free_mixed", "imu")]
    )


def _roles(entries: list[SuiteEntry]) -> tuple[set[int], set[int], set[int]]:
    """Fault, calibration and held-out seeds, split like scripts/reproduce_thesis.py does:
    of each fault-free scenario (per terrain) with several logs, the highest seed is held
    out."""
    fault = {e.seed for e in entries if not e.scenario.startswith("fault_free")}
    by_scenario: dict[tuple[str, str | None], list[int]] = {}
    for e in entries:
        if e.scenario.startswith("fault_free"):
            by_scenario.setdefault((e.scenario, e.terrain), []).append(e.seed)
    held = {max(s) for s in by_scenario.values() if len(s) > 1}
    calibration = {s for seeds in by_scenario.values() for s in seeds} - held
    return fault, calibration, held


@pytest.mark.parametrize("name", sorted(SUITES))
def test_suite_seeds_of_fault_calibration_and_held_out_logs_are_disjoint(name: str) -> None:
    _, entries = SUITES[name]
    assert len({(e.scenario, e.seed) for e in entries}) == len(entries)
    fault, calibration, held = _roles(entries)
    assert fault and calibration
    assert max(fault) < CALIBRATION_SEEDS_FROM
    assert all(CALIBRATION_SEEDS_FROM <= s < HELD_OUT_SEEDS_FROM for s in calibration)
    assert all(s >= HELD_OUT_SEEDS_FROM for s in held)
    if name == "thesis":
        assert held, "the thesis suite holds out fault-free time of its own"
