"""External-force events: what a person, an obstacle or the ground does to the mower.

An :class:`SimEvent` is planned before the run (from the seed) and acts in two places:

* in the physics loop (18 Hz decisions, 180 Hz forces): which wheels touch the ground
  (:meth:`SimEvent.contact`), the friction under the wheels (wheel slip), the grip of the
  person who holds or carries a lifted mower (a horizontal spring-damper towards the hand),
  and the obstacle of a collision (a one-sided stiff spring-damper);
* in the pose (vectorised, 180 Hz): the tilt and height the person imposes
  (:meth:`SimEvent.pose_offsets`), about the physically right pivot: a front lift rotates
  about the rear axle (the IMU does not rise), a back lift about the caster line (the IMU
  rises ``L sin(theta)``), a side lift about the other wheel, a whole lift is a vertical lift.

Sign conventions: positive pitch = nose down, positive roll = left side up (REP-103).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mowerwatch.signals import F64Array, Fault
from mowerwatch.truth import TruthEvent

LIFTS = (Fault.LIFT_FRONT, Fault.LIFT_BACK, Fault.LIFT_WHOLE, Fault.LIFT_SIDE)

HULL_CENTRE_X_M = 0.2
"""Body x of the centre of the hull's outline (an ellipse), m ahead of the rear axle."""
HULL_HALF_LENGTH_M = 0.35
"""Half length of the hull's outline along body x, m (it spans x = -0.15 .. 0.55 m)."""
HULL_HALF_WIDTH_M = 0.3
"""Half width of the hull's outline along body y, m."""


def hull_point(direction_rad: float) -> tuple[float, float]:
    """Body-frame point (x m, y m) of the hull outline at ellipse angle ``direction_rad``
    about the hull centre (0 = the nose, pi/2 = the left side)."""
    return (
        HULL_CENTRE_X_M + HULL_HALF_LENGTH_M * math.cos(direction_rad),
        HULL_HALF_WIDTH_M * math.sin(direction_rad),
    )


def hull_normal(direction_rad: float) -> tuple[float, float]:
    """Outward unit normal (body x, y) of the hull outline at :func:`hull_point`: the
    direction in which an obstacle touching the hull there pushes back (its negative)."""
    nx = math.cos(direction_rad) / HULL_HALF_LENGTH_M
    ny = math.sin(direction_rad) / HULL_HALF_WIDTH_M
    norm = math.hypot(nx, ny)
    return nx / norm, ny / norm


def hull_closing_speed(direction_rad: float, v_m_s: float, wz_rad_s: float) -> float:
    """Speed (m/s) at which the hull point at ``direction_rad`` moves along its outward
    normal when the body moves forward at ``v_m_s`` and turns at ``wz_rad_s`` about the
    rear-axle midpoint: how fast it runs into a fixed obstacle touching it there."""
    px, py = hull_point(direction_rad)
    nx, ny = hull_normal(direction_rad)
    return (v_m_s - wz_rad_s * py) * nx + wz_rad_s * px * ny


@dataclass(frozen=True)
class SimEvent:
    """One planned external force. Times in seconds from the start of the run.

    ``size`` is in ``size_unit``: ``deg`` (tilt of a front/back/side lift), ``m`` (height of
    a whole lift), ``m_s`` (closing speed of a collision), ``ratio`` (friction left under the
    wheels during a slip, as a fraction of the normal friction coefficient).
    ``handling``: ``"held"`` (the person keeps the mower where it was) or ``"carried"`` (walks
    along with it at ``carry_speed_m_s``); empty for collisions and slips.
    """

    kind: Fault
    mode: str
    start_s: float
    end_s: float
    size: float
    size_unit: str
    side: str = ""
    handling: str = ""
    rise_s: float = 0.5
    fall_s: float = 0.5
    carry_speed_m_s: float = 0.0
    direction_rad: float = 0.0
    """Collision: where the obstacle touches the hull, as the ellipse angle of
    :func:`hull_point` (0 = dead ahead, pi/2 = left). The obstacle's surface is tangent to the
    hull there; it pushes along the hull's inward normal (:func:`hull_normal`)."""
    obstacle_speed_m_s: float = 0.0
    """Collision: speed of the obstacle towards the mower (along the hull normal) while it
    pushes, m/s."""
    contact_s: float = 0.0
    """Collision: how long the obstacle moves into the mower, s."""
    wobble: tuple[tuple[float, float, float], ...] = field(default=())
    """Hand tremor/walking sway: (amplitude in size units, frequency Hz, phase rad) terms."""

    def truth(
        self, t0_ns: int, start_s: float | None = None, size: float | None = None
    ) -> TruthEvent:
        """The ground-truth record of this event on the log clock. A collision passes the
        time of its first contact as ``start_s`` and the closing speed then as ``size``
        (the simulator measures both); by default the planned onset and size."""
        return TruthEvent(
            kind=self.kind.value,
            mode=self.mode,
            start_ns=t0_ns + round((self.start_s if start_s is None else start_s) * 1e9),
            end_ns=t0_ns + round(self.end_s * 1e9),
            side=self.side,
            size=round(self.size if size is None else size, 4),
            size_unit=self.size_unit,
        )

    def details(self) -> dict[str, object]:
        """How the event was acted out (for sidecar metadata; not part of the truth)."""
        d: dict[str, object] = {"kind": self.kind.value, "start_s": round(self.start_s, 4)}
        if self.handling:
            d.update(
                handling=self.handling,
                rise_s=round(self.rise_s, 3),
                fall_s=round(self.fall_s, 3),
                carry_speed_m_s=round(self.carry_speed_m_s, 3),
            )
        if self.kind == Fault.COLLISION:
            d.update(
                direction_deg=round(math.degrees(self.direction_rad), 1),
                obstacle_speed_m_s=round(self.obstacle_speed_m_s, 3),
                contact_s=round(self.contact_s, 3),
            )
        return d

    # ---------------------------------------------------------------- lift profile
    def lift_progress(self, t_s: float) -> float:
        """Lift progress 0..1 at one time (raised-cosine up, hold, raised-cosine down)."""
        if self.kind not in LIFTS or t_s <= self.start_s or t_s >= self.end_s:
            return 0.0
        up = (t_s - self.start_s) / self.rise_s
        down = (self.end_s - t_s) / self.fall_s
        x = min(1.0, up, down)
        return 0.5 - 0.5 * math.cos(math.pi * x)

    def lift_progress_array(self, t_s: F64Array) -> F64Array:
        """Vectorised :meth:`lift_progress`."""
        if self.kind not in LIFTS:
            return np.zeros_like(t_s)
        up = (t_s - self.start_s) / self.rise_s
        down = (self.end_s - t_s) / self.fall_s
        x = np.clip(np.minimum(up, down), 0.0, 1.0)
        return np.asarray(0.5 - 0.5 * np.cos(np.pi * x), dtype=np.float64)

    def _magnitude(self, t_s: F64Array) -> F64Array:
        """Imposed tilt (deg) or height (m) over time, including hand wobble."""
        s = self.lift_progress_array(t_s)
        mag = self.size * s
        for amp, freq, phase in self.wobble:
            mag = mag + amp * s * np.sin(2.0 * np.pi * freq * t_s + phase)
        return np.asarray(mag, dtype=np.float64)

    def pose_offsets(
        self, t_s: F64Array, wheelbase_m: float, half_track_m: float
    ) -> tuple[F64Array, F64Array, F64Array, F64Array, F64Array]:
        """(d_pitch_rad, d_roll_rad, d_z_m, d_x_body_m, d_y_body_m) of the IMU at ``t_s``."""
        zero = np.zeros_like(t_s)
        if self.kind not in LIFTS:
            return zero, zero, zero, zero, zero
        mag = self._magnitude(t_s)
        if self.kind == Fault.LIFT_WHOLE:
            return zero, zero, mag, zero, zero
        theta = np.radians(mag)
        if self.kind == Fault.LIFT_FRONT:  # pivot: rear axle, nose up = negative pitch
            return -theta, zero, zero, zero, zero
        if self.kind == Fault.LIFT_BACK:  # pivot: caster line ahead, nose down
            return (
                theta,
                zero,
                wheelbase_m * np.sin(theta),
                wheelbase_m * (1.0 - np.cos(theta)),
                zero,
            )
        # side lift: pivot about the other wheel; left up = positive roll
        sign = 1.0 if self.side == "left" else -1.0
        return (
            zero,
            sign * theta,
            half_track_m * np.sin(theta),
            zero,
            -sign * half_track_m * (1.0 - np.cos(theta)),
        )

    # ---------------------------------------------------------------- loop effects
    def contact(self, t_s: float) -> tuple[float, float, float]:
        """Ground-contact factors (left wheel, right wheel, casters), 1 = normal load."""
        s = self.lift_progress(t_s)
        if s <= 0.0:
            return 1.0, 1.0, 1.0
        # a wheel leaves the ground after a few millimetres of lift
        off = max(0.0, 1.0 - s * self.size / (0.4 if self.size_unit == "deg" else 0.004))
        if self.kind == Fault.LIFT_FRONT:
            return 1.0, 1.0, off
        if self.kind == Fault.LIFT_BACK:
            return off, off, 1.0
        if self.kind == Fault.LIFT_WHOLE:
            return off, off, off
        if self.side == "left":
            return off, 1.0, 1.0
        return 1.0, off, 1.0

    def friction_ratio(self, t_s: float) -> float:
        """Multiplier on the wheels' friction coefficient (wheel slip), 1 = normal."""
        if self.kind != Fault.WHEEL_SLIP or t_s < self.start_s or t_s >= self.end_s:
            return 1.0
        ramp = min(1.0, (t_s - self.start_s) / 0.15, (self.end_s - t_s) / 0.15)
        return 1.0 - (1.0 - self.size) * ramp

    def hand_motion(self, t_s: float, v0_m_s: float) -> tuple[float, float]:
        """(distance m, speed m/s) the hand has moved along the start heading since onset.

        The person takes the mower at its speed ``v0_m_s`` and, over the rise time, brings it
        to rest (held) or to the walking speed (carried), then keeps that speed.
        """
        tau = max(0.0, t_s - self.start_s)
        v1 = self.carry_speed_m_s if self.handling == "carried" else 0.0
        rise = self.rise_s
        if tau < rise:
            return v0_m_s * tau + (v1 - v0_m_s) * tau * tau / (2.0 * rise), (
                v0_m_s + (v1 - v0_m_s) * tau / rise
            )
        return v0_m_s * rise + (v1 - v0_m_s) * rise / 2.0 + v1 * (tau - rise), v1

    def grip(self, t_s: float) -> float:
        """How firmly the person holds the mower horizontally (0..1), for lifts.

        Held: the lift progress (the hand keeps the mower where it was). Carried: the same,
        except when a driven wheel is still on the ground while driving (front or side lift):
        then the person walks along and leaves the propulsion to the mower (0).
        """
        if not self.handling:
            return 0.0
        if (
            self.handling == "carried"
            and self.mode == "driving"
            and self.kind in (Fault.LIFT_FRONT, Fault.LIFT_SIDE)
        ):
            return 0.0
        return self.lift_progress(t_s)


def active_event(events: list[SimEvent], t_s: float, margin_s: float = 0.0) -> SimEvent | None:
    """The event acting at ``t_s`` (events never overlap), or None."""
    for ev in events:
        if ev.start_s - margin_s <= t_s < ev.end_s + margin_s:
            return ev
    return None
