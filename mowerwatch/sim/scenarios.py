"""Scenario registry: what the mower is told to do, on which lawn, and which forces act.

A scenario turns ``(duration_s, seed)`` into a :class:`Plan` before anything is simulated:
the commanded velocity over time, the terrain, and the external-force events with their
randomised size, duration, onset and handling. Names:

* ``<case>_<mode>`` for the 12 fault cases, e.g. ``lift_front_driving``,
  ``lift_side_standing``, ``collision_driving``, ``wheel_slip_standing``;
* ``mowing_<case>`` for the 6 cases while mowing (straight legs, turns, arcs, start, stop,
  pauses; small lifts), ``fault_free_mowing`` the same pattern without events;
* ``fault_free_flat``, ``fault_free_slopes``, ``fault_free_rough``, ``fault_free_bumps``,
  ``fault_free_standing``, ``fault_free_turns`` and ``fault_free_mixed`` (a realistic mix of
  straight legs, turns, slopes, bumps and standing periods).
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from mowerwatch.errors import SimulationError
from mowerwatch.signals import Fault
from mowerwatch.sim.events import SimEvent, hull_closing_speed
from mowerwatch.sim.params import CRUISE_SPEED_M_S
from mowerwatch.sim.seeding import rng_for
from mowerwatch.sim.terrain import TERRAINS, TerrainSpec, terrain_spec

MODES = ("standing", "driving")
FAULT_CASES = (
    Fault.LIFT_FRONT,
    Fault.LIFT_BACK,
    Fault.LIFT_WHOLE,
    Fault.LIFT_SIDE,
    Fault.COLLISION,
    Fault.WHEEL_SLIP,
)


@dataclass(frozen=True)
class CmdSegment:
    """Constant commanded velocity from ``t0_s`` (inclusive) to the next segment."""

    t0_s: float
    linear_m_s: float
    angular_rad_s: float


@dataclass
class Plan:
    """Everything decided before simulating. Times in seconds from the start."""

    scenario: str
    duration_s: float
    terrain: TerrainSpec
    cmd: list[CmdSegment]
    events: list[SimEvent] = field(default_factory=list)
    start_yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        self._starts = [c.t0_s for c in self.cmd]

    def cmd_at(self, t_s: float) -> CmdSegment:
        """The command in force at ``t_s``."""
        i = bisect.bisect_right(self._starts, t_s) - 1
        return self.cmd[max(i, 0)]

    def fault_free_s(self) -> float:
        """Seconds of the run with no event acting (events plus 2 s after each excluded)."""
        busy = sum(min(ev.end_s + 2.0, self.duration_s) - ev.start_s for ev in self.events)
        return max(0.0, self.duration_s - busy)


@dataclass(frozen=True)
class Scenario:
    """A named plan generator."""

    name: str
    description: str
    build: Callable[[float, np.random.Generator, str | None], Plan]
    """(duration_s, rng, terrain override name) -> Plan."""


REGISTRY: dict[str, Scenario] = {}


def _terrain(override: str | None, default: str) -> TerrainSpec:
    return terrain_spec(override or default)


# ----------------------------------------------------------------------------- events
def _draw_event(
    kind: Fault,
    mode: str,
    start_s: float,
    rng: np.random.Generator,
    slope_deg: float = 0.0,
    *,
    min_tilt_deg: float = 6.0,
    min_height_m: float = 0.04,
    cmd: tuple[float, float] = (CRUISE_SPEED_M_S, 0.0),
) -> SimEvent:
    """A randomised event of ``kind`` starting at ``start_s`` (``slope_deg``: the slope a
    standing mower stands on, for a standing wheel slip; ``min_tilt_deg`` / ``min_height_m``:
    the smallest tilt lift, degrees, and whole lift, m; ``cmd``: the commanded (forward m/s,
    yaw rate rad/s) at the onset, which places a driving collision where the hull moves)."""
    u = rng.uniform
    wobble = tuple(
        (float(amp), float(u(0.3, 2.2)), float(u(0, 2 * math.pi)))
        for amp in (u(0.3, 1.2), u(0.1, 0.6))
    )
    if kind in (Fault.LIFT_FRONT, Fault.LIFT_BACK, Fault.LIFT_SIDE, Fault.LIFT_WHOLE):
        rise, fall = float(u(0.3, 1.0)), float(u(0.3, 1.0))
        hold = float(u(0.8, 4.0))
        handling = "carried" if rng.random() < 0.4 else "held"
        carry = 0.0
        if handling == "carried":
            if kind in (Fault.LIFT_FRONT, Fault.LIFT_SIDE):
                # a driven wheel is still on the ground: the person walks along with it
                carry = (
                    CRUISE_SPEED_M_S * float(u(0.85, 1.15))
                    if mode == "driving"
                    else float(u(0.2, 0.5))
                )
            else:
                carry = float(u(0.3, 0.9))
        if kind == Fault.LIFT_WHOLE:
            size, unit = float(u(min_height_m, 0.35)), "m"
            wobble = tuple((a * 0.01, f, p) for a, f, p in wobble)
            if handling == "carried":  # walking bounce
                wobble += ((0.012, float(u(1.6, 2.1)), float(u(0, 2 * math.pi))),)
        else:
            size, unit = float(u(min_tilt_deg, 35.0 if kind == Fault.LIFT_FRONT else 28.0)), "deg"
        side = str(rng.choice(["left", "right"])) if kind == Fault.LIFT_SIDE else ""
        return SimEvent(
            kind,
            mode,
            start_s,
            start_s + rise + hold + fall,
            size,
            unit,
            side=side,
            handling=handling,
            rise_s=rise,
            fall_s=fall,
            carry_speed_m_s=carry,
            wobble=wobble,
        )
    if kind == Fault.COLLISION:
        if mode == "driving":
            obstacle = float(u(0.0, 0.5)) if rng.random() < 0.4 else 0.0
            direction = float(u(-0.25, 0.25))
            contact = float(u(0.1, 0.3))
            v_cmd, w_cmd = cmd
            if v_cmd == 0.0 and w_cmd != 0.0:
                # turning on the spot: the nose does not move forward, its leading side
                # sweeps sideways; the obstacle stands there (same draw, mapped to 0.5-1.6 rad
                # on the side the nose turns to)
                direction = math.copysign(0.5 + (direction + 0.25) * 2.2, w_cmd)
            size = hull_closing_speed(direction, v_cmd, w_cmd) + obstacle
            return SimEvent(
                kind,
                mode,
                start_s,
                start_s + float(u(0.8, 3.0)),
                size,
                "m_s",
                direction_rad=direction,
                obstacle_speed_m_s=obstacle,
                contact_s=contact,
            )
        speed = float(u(0.3, 1.2))
        contact = float(u(0.06, 0.2))
        return SimEvent(
            kind,
            mode,
            start_s,
            start_s + contact,
            speed,
            "m_s",
            direction_rad=float(u(-math.pi, math.pi)),
            obstacle_speed_m_s=speed,
            contact_s=contact,
        )
    # wheel slip
    if mode == "driving":
        side = "" if rng.random() < 0.7 else str(rng.choice(["left", "right"]))
        return SimEvent(
            kind,
            mode,
            start_s,
            start_s + float(u(1.5, 5.0)),
            float(u(0.03, 0.2)),
            "ratio",
            side=side,
        )
    # standing: the grip drops just below what holds the mower on its slope, so it slides
    hold_ratio = math.tan(math.radians(max(slope_deg, 5.0))) / 0.8
    return SimEvent(
        kind,
        mode,
        start_s,
        start_s + float(u(0.8, 2.0)),
        hold_ratio * float(u(0.3, 0.7)),
        "ratio",
    )


def _event_starts(duration_s: float, typical_len_s: float, rng: np.random.Generator) -> list[float]:
    """Onset times: first after 8-12 s, then 12-25 s after the previous one ends."""
    first = float(rng.uniform(8.0, 12.0))
    if first + typical_len_s + 3.0 > duration_s:
        first = max(1.0, 0.35 * duration_s)
    starts = [first]
    t = first + typical_len_s + float(rng.uniform(12.0, 25.0))
    while t + typical_len_s + 5.0 < duration_s:
        starts.append(t)
        t += typical_len_s + float(rng.uniform(12.0, 25.0))
    return starts


PlanBuilder = Callable[[float, np.random.Generator, str | None], "Plan"]
"""(duration_s, rng, terrain override name) -> Plan."""


def _fault_builder(kind: Fault, mode: str) -> PlanBuilder:
    def build(duration_s: float, rng: np.random.Generator, terrain: str | None) -> Plan:
        name = f"{kind.value}_{mode}"
        spec = _terrain(terrain, "gentle" if mode == "driving" else "flat")
        yaw0 = float(rng.uniform(-math.pi, math.pi))
        if kind == Fault.WHEEL_SLIP and mode == "standing":
            # the mower stands on a slope, facing up or down, and starts to slide
            slope = float(rng.uniform(14.0, 20.0))
            if terrain is None:
                spec = TerrainSpec(slope_max_deg=0.5, bump_density=0.0, bump_height_m=0.0)
            spec = dataclasses.replace(spec, fixed_slope_deg=slope)
            yaw0 = 0.0 if rng.random() < 0.5 else math.pi
        events: list[SimEvent] = []
        for t in _event_starts(duration_s, 6.0, rng):
            ev = _draw_event(kind, mode, t, rng, spec.fixed_slope_deg)
            if ev.end_s + 1.0 > duration_s:
                break
            events.append(ev)
        cmd = [CmdSegment(0.0, 0.0, 0.0)]
        if mode == "driving":
            cmd = [CmdSegment(0.0, CRUISE_SPEED_M_S, 0.0)]
            # gentle steering between events, straight from 3 s before an event to 2 s after
            t = 0.0
            quiet = [(ev.start_s - 3.0, ev.end_s + 2.0) for ev in events]
            while t < duration_s:
                seg = float(rng.uniform(3.0, 8.0))
                busy = any(a - seg < t < b for a, b in quiet)
                turn = 0.0 if busy or rng.random() < 0.5 else float(rng.uniform(-0.15, 0.15))
                cmd.append(CmdSegment(t, CRUISE_SPEED_M_S, turn))
                t += seg
            cmd = _merge(cmd)
        return Plan(name, duration_s, spec, cmd, events, yaw0)

    return build


def _merge(cmd: list[CmdSegment]) -> list[CmdSegment]:
    """Sort by time, keep the last segment per start time, drop repeats."""
    by_t: dict[float, CmdSegment] = {}
    for c in cmd:
        by_t[c.t0_s] = c
    out: list[CmdSegment] = []
    for t in sorted(by_t):
        c = by_t[t]
        if out and (out[-1].linear_m_s, out[-1].angular_rad_s) == (c.linear_m_s, c.angular_rad_s):
            continue
        out.append(c)
    return out


# ----------------------------------------------------------------------------- fault-free
def _mowing_cmd(
    duration_s: float,
    rng: np.random.Generator,
    *,
    leg_s: tuple[float, float],
    p_stand: float,
    p_arc: float,
) -> list[CmdSegment]:
    """A mowing pattern: straight legs, in-place or arc turns, sometimes standing still."""
    cmd = [CmdSegment(0.0, 0.0, 0.0)]
    t = float(rng.uniform(1.0, 3.0))
    while t < duration_s:
        cmd.append(CmdSegment(t, CRUISE_SPEED_M_S, 0.0))
        t += float(rng.uniform(*leg_s))
        r = rng.random()
        if r < p_stand:
            cmd.append(CmdSegment(t, 0.0, 0.0))
            t += float(rng.uniform(4.0, 40.0))
        elif r < p_stand + p_arc:
            w = float(rng.choice([-1.0, 1.0]) * rng.uniform(0.2, 0.5))
            cmd.append(CmdSegment(t, CRUISE_SPEED_M_S, w))
            t += float(rng.uniform(2.0, 6.0))
        else:  # stop, turn on the spot by 90-200 degrees
            w = float(rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 0.9))
            angle = math.radians(float(rng.uniform(90.0, 200.0)))
            cmd.append(CmdSegment(t, 0.0, 0.0))
            t += float(rng.uniform(0.5, 1.5))
            cmd.append(CmdSegment(t, 0.0, w))
            t += angle / abs(w)
            cmd.append(CmdSegment(t, 0.0, 0.0))
            t += float(rng.uniform(0.3, 1.0))
    return _merge(cmd)


def _fault_free(
    name: str,
    terrain_default: str,
    *,
    leg_s: tuple[float, float],
    p_stand: float,
    p_arc: float,
    standing_only: bool = False,
) -> PlanBuilder:
    def build(duration_s: float, rng: np.random.Generator, terrain: str | None) -> Plan:
        spec = _terrain(terrain, terrain_default)
        yaw0 = float(rng.uniform(-math.pi, math.pi))
        if standing_only:
            cmd = [CmdSegment(0.0, 0.0, 0.0)]
        else:
            cmd = _mowing_cmd(duration_s, rng, leg_s=leg_s, p_stand=p_stand, p_arc=p_arc)
        return Plan(name, duration_s, spec, cmd, [], yaw0)

    return build


MOWING_SITUATIONS = ("straight", "turn", "arc", "start", "stop", "pause")
"""Where a ``mowing_<case>`` scenario puts its events, in turn: on a straight leg, during a
turn on the spot, during an arc, just after the mower sets off, just before it stops, while
it stands in a pause."""


def _onsets(cmd: list[CmdSegment], duration_s: float) -> dict[str, list[tuple[float, float]]]:
    """Per situation, the windows ``(a, b)`` in which an event onset falls into it, s."""
    out: dict[str, list[tuple[float, float]]] = {k: [] for k in MOWING_SITUATIONS}
    for i, c in enumerate(cmd):
        t1 = cmd[i + 1].t0_s if i + 1 < len(cmd) else duration_s
        prev_moving = i > 0 and cmd[i - 1].linear_m_s > 0.0
        if c.linear_m_s > 0.0 and c.angular_rad_s == 0.0 and t1 - c.t0_s > 4.0:
            out["straight"].append((c.t0_s + 1.5, t1 - 2.0))
        if c.linear_m_s == 0.0 and c.angular_rad_s != 0.0 and t1 - c.t0_s > 0.8:
            out["turn"].append((c.t0_s + 0.2, t1 - 0.4))
        if c.linear_m_s > 0.0 and c.angular_rad_s != 0.0 and t1 - c.t0_s > 1.2:
            out["arc"].append((c.t0_s + 0.3, t1 - 0.6))
        if c.linear_m_s > 0.0 and not prev_moving:
            out["start"].append((c.t0_s, c.t0_s + 0.4))
        if c.linear_m_s == 0.0 and prev_moving:
            out["stop"].append((c.t0_s - 0.3, c.t0_s))
        if c.linear_m_s == 0.0 and c.angular_rad_s == 0.0 and t1 - c.t0_s > 4.0:
            out["pause"].append((c.t0_s + 1.0, t1 - 2.5))
    return out


def _mowing_fault_builder(kind: Fault) -> PlanBuilder:
    """Events of ``kind`` while mowing: short legs, turns on the spot, arcs, standing
    pauses; each event in the next of :data:`MOWING_SITUATIONS` (wheel slip: not in a pause),
    lifts from 5 deg and 3 cm. ``mode`` is ``driving`` when a wheel is commanded to move at
    the onset, else ``standing``."""

    situations = [s for s in MOWING_SITUATIONS if kind != Fault.WHEEL_SLIP or s != "pause"]

    def build(duration_s: float, rng: np.random.Generator, terrain: str | None) -> Plan:
        name = f"mowing_{kind.value}"
        spec = _terrain(terrain, "steep_rough")
        yaw0 = float(rng.uniform(-math.pi, math.pi))
        cmd = _mowing_cmd(duration_s, rng, leg_s=(6.0, 20.0), p_stand=0.2, p_arc=0.35)
        plan = Plan(name, duration_s, spec, cmd, [], yaw0)
        windows = _onsets(cmd, duration_s)
        k = int(rng.integers(0, len(situations)))
        t = float(rng.uniform(8.0, 12.0))
        events: list[SimEvent] = []
        misses = 0
        while t < duration_s and misses < len(situations):
            # the next situation in turn whose window opens within 20 s, else the soonest
            nexts: list[tuple[float, float]] = []
            for j in range(len(situations)):
                later = [
                    (max(a, t), b)
                    for a, b in windows[situations[(k + j) % len(situations)]]
                    if b >= t and b >= a
                ]
                if later:
                    nexts.append(later[0])
                    if later[0][0] < t + 20.0:
                        k += j
                        break
            k += 1
            if not nexts:
                break
            a, b = min(nexts) if nexts[-1][0] >= t + 20.0 else nexts[-1]
            start = float(rng.uniform(a, b)) if b > a else a
            c = plan.cmd_at(start)
            mode = "driving" if c.linear_m_s != 0.0 or c.angular_rad_s != 0.0 else "standing"
            ev = _draw_event(
                kind,
                mode,
                start,
                rng,
                min_tilt_deg=5.0,
                min_height_m=0.03,
                cmd=(c.linear_m_s, c.angular_rad_s),
            )
            if ev.end_s + 2.0 > duration_s:
                misses += 1
                continue
            misses = 0
            events.append(ev)
            t = ev.end_s + float(rng.uniform(8.0, 15.0))
        plan.events = events
        return plan

    return build


def _register(name: str, description: str, build: Callable[..., Plan]) -> None:
    REGISTRY[name] = Scenario(name, description, build)


_FAULT_TEXT = {
    Fault.LIFT_FRONT: "a person lifts the front (tilt 6-35 deg about the rear axle)",
    Fault.LIFT_BACK: "a person lifts the back (tilt 6-28 deg about the casters; wheels spin free)",
    Fault.LIFT_WHOLE: "a person lifts the whole mower (4-35 cm)",
    Fault.LIFT_SIDE: "a person lifts one side (tilt 6-28 deg about the other wheel)",
    Fault.COLLISION: "an obstacle hits or stops the mower (closing speed 0.3-1.2 m/s)",
    Fault.WHEEL_SLIP: "the wheels lose grip (friction drops to 3-30 %)",
}

for _kind in FAULT_CASES:
    for _mode in MODES:
        _register(
            f"{_kind.value}_{_mode}",
            f"{_FAULT_TEXT[_kind]} while {_mode}; repeated every 20-30 s",
            _fault_builder(_kind, _mode),
        )

for _kind in FAULT_CASES:
    _register(
        f"mowing_{_kind.value}",
        f"{_FAULT_TEXT[_kind]} while mowing: on straight legs, in turns and arcs, at start "
        "and stop and in pauses (lifts from 5 deg / 3 cm); default terrain steep_rough",
        _mowing_fault_builder(_kind),
    )

_register(
    "fault_free_mowing",
    "mowing with short legs, turns on the spot, arcs and standing pauses "
    "(as mowing_<case> without the events; default terrain steep_rough)",
    _fault_free("fault_free_mowing", "steep_rough", leg_s=(6, 20), p_stand=0.2, p_arc=0.35),
)
_register(
    "fault_free_flat",
    "mowing on flat grass: straight legs and turns",
    _fault_free("fault_free_flat", "flat", leg_s=(15, 40), p_stand=0.0, p_arc=0.2),
)
_register(
    "fault_free_slopes",
    "mowing across hills up to about 20 deg (pitch and cross slope)",
    _fault_free("fault_free_slopes", "slopes", leg_s=(20, 60), p_stand=0.0, p_arc=0.2),
)
_register(
    "fault_free_rough",
    "mowing rough grass with many roots and tussocks",
    _fault_free("fault_free_rough", "rough", leg_s=(15, 40), p_stand=0.0, p_arc=0.2),
)
_register(
    "fault_free_bumps",
    "straight driving over roots and tussocks on gentle ground",
    _fault_free("fault_free_bumps", "rough", leg_s=(40, 90), p_stand=0.0, p_arc=0.0),
)
_register(
    "fault_free_standing",
    "standing still the whole time",
    _fault_free(
        "fault_free_standing", "flat", leg_s=(1, 1), p_stand=1.0, p_arc=0.0, standing_only=True
    ),
)
_register(
    "fault_free_turns",
    "short legs with many turns on the spot and arcs",
    _fault_free("fault_free_turns", "gentle", leg_s=(3, 10), p_stand=0.05, p_arc=0.4),
)
_register(
    "fault_free_mixed",
    "a realistic mix: straight legs, turns, slopes, bumps and standing periods",
    _fault_free("fault_free_mixed", "mixed", leg_s=(10, 45), p_stand=0.15, p_arc=0.25),
)


def scenario_names() -> list[str]:
    """All registered scenario names, sorted."""
    return sorted(REGISTRY)


def make_plan(name: str, duration_s: float, seed: int, terrain: str | None = None) -> Plan:
    """Build the plan of scenario ``name``; raises SimulationError for unknown names."""
    if name not in REGISTRY:
        raise SimulationError(
            f"unknown scenario {name!r}; run `mowerwatch simulate --list` to see them"
        )
    if not duration_s > 0:
        raise SimulationError(f"duration must be > 0 s, got {duration_s}")
    if seed < 0:
        raise SimulationError(f"seed must be >= 0, got {seed}")
    if terrain is not None and terrain not in TERRAINS:
        terrain_spec(terrain)  # raises with the list
    rng = rng_for(seed, name, "plan")
    return REGISTRY[name].build(float(duration_s), rng, terrain)
