"""Shared helpers for the simulator tests: windows around events, measured pitch/roll."""

from __future__ import annotations

import numpy as np

from mowerwatch.signals import F64Array, Group
from mowerwatch.sim import SimResult, make_plan
from mowerwatch.sim.core import quat_to_pitch_roll
from mowerwatch.sim.events import SimEvent


def first_seed(scenario: str, duration_s: float, ok: object, start: int = 0) -> int:
    """The first seed whose plan's first event satisfies ``ok(event)``."""
    assert callable(ok)
    for seed in range(start, start + 200):
        plan = make_plan(scenario, duration_s, seed)
        if plan.events and ok(plan.events[0]):
            return seed
    raise AssertionError(f"no seed of {scenario} satisfies the condition")


def window(t_s: F64Array, a_s: float, b_s: float) -> np.ndarray:
    """Boolean mask of a_s <= t < b_s."""
    return np.asarray((t_s >= a_s) & (t_s < b_s))


def measured_pitch_roll(res: SimResult) -> tuple[F64Array, F64Array]:
    """Pitch and roll (rad) from the IMU's own quaternion."""
    return quat_to_pitch_roll(res.groups[Group.IMU].values[:, 6:10])


def hold_window(ev: SimEvent) -> tuple[float, float]:
    """The part of a lift where it is fully up (after the rise, before the fall), s."""
    return ev.start_s + ev.rise_s + 0.2, ev.end_s - ev.fall_s - 0.1


def mean_current_a(res: SimResult) -> F64Array:
    """Mean of the two measured motor currents, A."""
    w = res.groups[Group.WHEELS]
    return np.asarray(0.5 * (w.col("current_left_a") + w.col("current_right_a")))
