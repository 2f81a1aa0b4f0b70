"""Public entry points: :func:`simulate` (whole arrays) and :func:`simulate_chunks` (stream).

Both run the same generator, so for the same arguments they give identical samples.

>>> from mowerwatch.sim import simulate
>>> res = simulate("fault_free_standing", 2.0, seed=1)
>>> res.groups["imu"].values.shape
(360, 10)
>>> abs(float(res.groups["imu"].col("accel_z_m_s2").mean()) - 9.82) < 0.1
True
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from mowerwatch.errors import SimulationError
from mowerwatch.signals import GROUP_FIELDS, F64Array, Group, GroupChunk, I64Array
from mowerwatch.sim.core import (
    LOG_EPOCH_NS,
    STATE_FIELDS,
    WHEEL_STATE_FIELDS,
    SimChunk,
    Simulator,
    physics_steps,
)
from mowerwatch.sim.params import MowerParams
from mowerwatch.sim.scenarios import Plan, make_plan
from mowerwatch.truth import TruthEvent


@dataclass(frozen=True)
class SimResult:
    """A whole simulated run as arrays.

    ``groups``: per :class:`~mowerwatch.signals.Group`, the samples (``t_ns`` int64 log clock,
    ``values`` in :data:`~mowerwatch.signals.GROUP_FIELDS` order, SI). ``log_ns``: receive
    time per group. ``truth``: the ground-truth events. ``states``: true states at the IMU
    times (:data:`~mowerwatch.sim.core.STATE_FIELDS`, e.g. ``pitch_rad``, ``z_m``).
    ``wheel_states``: true wheel-side states at the wheel times. ``plan``/``params``: what
    was simulated.
    """

    scenario: str
    seed: int
    duration_s: float
    groups: dict[Group, GroupChunk]
    log_ns: dict[Group, I64Array]
    truth: list[TruthEvent]
    states: dict[str, F64Array]
    wheel_states: dict[str, F64Array]
    plan: Plan
    params: MowerParams
    t0_ns: int = LOG_EPOCH_NS

    def t_s(self, group: Group) -> F64Array:
        """Seconds since the start of the run for one group's samples."""
        return np.asarray((self.groups[group].t_ns - self.t0_ns) * 1e-9, dtype=np.float64)


def rate_overrides(
    imu_rate_hz: float | None = None, wheel_rate_hz: float | None = None
) -> dict[str, Any]:
    """Simulator parameter overrides for other sensor rates: ``imu_rate_hz`` and
    ``wheel_rate_hz`` (the wheel samples and the speed loop, ``control_rate_hz``), Hz; None
    keeps the reference mower's (180 / 18 Hz). Raises SimulationError for a rate that is not
    > 0, or an IMU rate that is not a whole multiple of the wheel rate.

    >>> rate_overrides(30, 10)
    {'imu_rate_hz': 30.0, 'control_rate_hz': 10.0}
    >>> simulate("fault_free_standing", 2.0, seed=1, **rate_overrides(50, 50)).groups[
    ...     "wheels"].values.shape
    (100, 4)
    """
    out: dict[str, Any] = {}
    if imu_rate_hz is not None:
        out["imu_rate_hz"] = float(imu_rate_hz)
    if wheel_rate_hz is not None:
        out["control_rate_hz"] = float(wheel_rate_hz)
    for key, value in out.items():
        if not value > 0:
            what = "IMU" if key == "imu_rate_hz" else "wheel"
            raise SimulationError(f"the {what} rate must be > 0 Hz, got {value:g}")
    base = MowerParams()
    physics_steps(
        out.get("imu_rate_hz", base.imu_rate_hz), out.get("control_rate_hz", base.control_rate_hz)
    )
    return out


def _setup(
    scenario: str,
    duration_s: float,
    seed: int,
    terrain: str | None,
    overrides: dict[str, Any],
    t0_ns: int,
) -> Simulator:
    params = MowerParams().with_overrides(**overrides)
    plan = make_plan(scenario, duration_s, seed, terrain)
    return Simulator(plan, params, seed, t0_ns)


def simulate_chunks(
    scenario: str,
    duration_s: float,
    seed: int,
    *,
    terrain: str | None = None,
    t0_ns: int = LOG_EPOCH_NS,
    **overrides: Any,
) -> tuple[Plan, MowerParams, Iterator[SimChunk]]:
    """Plan and parameters of a run, plus the generator of its 10 s chunks.

    ``overrides`` are :class:`~mowerwatch.sim.params.MowerParams` fields (e.g.
    ``mass_kg=12.0``, ``noise_scale=0``, ``terrain_scale=0``; other sensor rates with
    :func:`rate_overrides`, e.g. ``**rate_overrides(30, 10)``). Raises SimulationError on an
    unknown scenario, terrain or parameter.
    """
    sim = _setup(scenario, duration_s, seed, terrain, overrides, t0_ns)
    return sim.plan, sim.p, sim.chunks()


def simulate(
    scenario: str,
    duration_s: float,
    seed: int = 0,
    *,
    terrain: str | None = None,
    t0_ns: int = LOG_EPOCH_NS,
    **overrides: Any,
) -> SimResult:
    """Simulate a whole run in memory and return its arrays (see :class:`SimResult`)."""
    plan, params, chunks = simulate_chunks(
        scenario, duration_s, seed, terrain=terrain, t0_ns=t0_ns, **overrides
    )
    parts = list(chunks)
    groups: dict[Group, GroupChunk] = {}
    log_ns: dict[Group, I64Array] = {}
    for g in GROUP_FIELDS:
        groups[g] = GroupChunk(
            g,
            np.concatenate([c.groups[g].t_ns for c in parts]),
            np.concatenate([c.groups[g].values for c in parts]),
        )
        log_ns[g] = np.concatenate([c.log_ns[g] for c in parts])
    states = {k: np.concatenate([c.states[k] for c in parts]) for k in STATE_FIELDS}
    wheel_states = {
        k: np.concatenate([c.wheel_states[k] for c in parts]) for k in WHEEL_STATE_FIELDS
    }
    truth = [e for c in parts for e in c.truth]
    return SimResult(
        scenario,
        seed,
        duration_s,
        groups,
        log_ns,
        truth,
        states,
        wheel_states,
        plan,
        params,
        t0_ns,
    )
