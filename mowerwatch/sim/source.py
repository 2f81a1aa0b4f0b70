"""Feed a simulation straight into the replay engine, without a file.

:class:`SimSource` implements :class:`mowerwatch.sources.base.Source`: it yields the same
samples a written log would give (the same generator as :func:`mowerwatch.sim.simulate`),
as :class:`~mowerwatch.sources.base.RawChunk` rows in SI with columns in ``GROUP_FIELDS``
order, at full speed or paced to the wall clock (``realtime=True``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from mowerwatch.errors import SimulationError
from mowerwatch.rates import SampleRate
from mowerwatch.signals import GROUP_FIELDS, Group
from mowerwatch.sim.api import simulate_chunks
from mowerwatch.sim.core import LOG_EPOCH_NS
from mowerwatch.sim.writer import CMD_TOPIC, IMU_TOPIC, WHEELS_TOPIC
from mowerwatch.sources.base import RawChunk, TopicStats
from mowerwatch.truth import TRUTH_TOPIC, TruthEvent

_TOPICS: dict[Group, tuple[str, str]] = {
    Group.IMU: (IMU_TOPIC, "sensor_msgs/msg/Imu"),
    Group.WHEELS: (WHEELS_TOPIC, "sensor_msgs/msg/JointState"),
    Group.CMD: (CMD_TOPIC, "geometry_msgs/msg/Twist"),
}

_ORDER = (Group.CMD, Group.WHEELS, Group.IMU)


class SimSource:
    """A simulated run as a :class:`~mowerwatch.sources.base.Source`.

    ``realtime``: sleep so that samples are handed over no earlier than their log time after
    the first :meth:`chunks` call (wall-clock pace, 0.5 s pieces); otherwise full speed in
    10 s pieces. ``speed``: pace multiplier when ``realtime`` (2.0 = twice real time).
    ``overrides``: :class:`~mowerwatch.sim.params.MowerParams` fields.

    >>> src = SimSource("fault_free_standing", 1.0, seed=0)
    >>> sum(len(c) for c in src.chunks() if c.group == "imu")
    180
    """

    profile_name = "default"

    def __init__(
        self,
        scenario: str,
        duration_s: float,
        seed: int = 0,
        *,
        terrain: str | None = None,
        realtime: bool = False,
        speed: float = 1.0,
        t0_ns: int = LOG_EPOCH_NS,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        **overrides: Any,
    ) -> None:
        if speed <= 0:
            raise SimulationError(f"speed must be > 0, got {speed}")
        self.name = f"sim:{scenario}"
        self.scenario = scenario
        self.duration_s = duration_s
        self.seed = seed
        self.realtime = realtime
        self.speed = speed
        self.t0_ns = t0_ns
        self._clock = clock
        self._sleep = sleep
        # validate now (unknown scenario/parameter raises here, not mid-replay)
        self.plan, self.params, self._gen = simulate_chunks(
            scenario, duration_s, seed, terrain=terrain, t0_ns=t0_ns, **overrides
        )
        self.available: dict[Group, tuple[str, ...]] = dict(GROUP_FIELDS)
        self.group_topics: dict[Group, tuple[str, ...]] = {
            g: (topic,) for g, (topic, _) in _TOPICS.items()
        }
        self.truth: list[TruthEvent] = []
        self._stats = {
            g: TopicStats(topic=topic, msgtype=msgtype, group=g.value)
            for g, (topic, msgtype) in _TOPICS.items()
        }
        self._truth_stats = TopicStats(TRUTH_TOPIC, "std_msgs/msg/String", "truth")
        self._started = False

    def chunks(self) -> Iterator[RawChunk]:
        """Yield the run's rows group by group, 10 s (or 0.5 s when paced) at a time."""
        if self._started:
            raise SimulationError(f"{self.name}: chunks() can only be iterated once")
        self._started = True
        wall0 = self._clock()
        piece_ns = 500_000_000 if self.realtime else None
        for chunk in self._gen:
            self.truth += chunk.truth
            self._truth_stats.read += len(chunk.truth)
            self._truth_stats.decoded += len(chunk.truth)
            imu_t = chunk.groups[Group.IMU].t_ns
            edges = [int(imu_t[-1]) + 1]
            if piece_ns is not None:
                first = int(imu_t[0])
                edges = list(range(first + piece_ns, int(imu_t[-1]) + 1, piece_ns)) + edges
            lo = {g: 0 for g in _ORDER}
            for edge in edges:
                if self.realtime:
                    due = (edge - self.t0_ns) * 1e-9 / self.speed
                    wait = wall0 + due - self._clock()
                    if wait > 0:
                        self._sleep(wait)
                for g in _ORDER:
                    gc = chunk.groups[g]
                    hi = int(np.searchsorted(gc.t_ns, edge, side="left"))
                    if hi > lo[g]:
                        sl = slice(lo[g], hi)
                        st = self._stats[g]
                        st.read += hi - lo[g]
                        st.decoded += hi - lo[g]
                        yield RawChunk(g, gc.t_ns[sl], chunk.log_ns[g][sl], gc.values[sl])
                        lo[g] = hi

    def sample_rates(self) -> dict[Group, SampleRate]:
        """The simulated IMU and wheel rates (exact: the simulation's parameters)."""
        return {
            Group.IMU: SampleRate(float(self.params.imu_rate_hz), "log", "simulation"),
            Group.WHEELS: SampleRate(float(self.params.control_rate_hz), "log", "simulation"),
        }

    def topic_stats(self) -> list[TopicStats]:
        """Per-topic counters (every simulated message is decoded)."""
        return [*self._stats.values(), self._truth_stats]

    def warnings(self) -> list[str]:
        """A simulation has no damage to report."""
        return []
