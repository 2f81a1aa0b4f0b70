"""Physically based simulator of the thesis mower with labelled external forces.

``simulate(scenario, duration_s, seed)`` returns arrays; ``simulate_chunks`` streams them;
:mod:`mowerwatch.sim.writer` writes ROS1 .bag / MCAP logs; :mod:`mowerwatch.sim.source`
feeds the replay engine directly. See docs/simulator.md.
"""

from mowerwatch.sim.api import SimResult, rate_overrides, simulate, simulate_chunks
from mowerwatch.sim.params import MowerParams
from mowerwatch.sim.scenarios import REGISTRY, make_plan, scenario_names

__all__ = [
    "REGISTRY",
    "MowerParams",
    "SimResult",
    "make_plan",
    "rate_overrides",
    "scenario_names",
    "simulate",
    "simulate_chunks",
]
