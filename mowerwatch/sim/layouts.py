"""Topic layouts of simulated logs: which topics and message types carry the same run.

The simulator's run is the same in every layout (same seed, same samples, same truth); only
what a robot would have published differs:

=============  ===================================  ==========================================
layout         topics                               read with
=============  ===================================  ==========================================
``default``    ``/imu/data`` Imu with orientation,  ``--profile default`` (or detect)
               ``/wheels/state`` JointState (rad/s,
               effort = A), ``/cmd_vel`` Twist
``raw-imu``    as ``default``, but the Imu has no   ``--profile default``: the attitude is
               orientation (REP-145:                estimated (:mod:`mowerwatch.sources.
               ``orientation_covariance[0] = -1``,  attitude`)
               quaternion zero)
``openmower``  OpenMower's low level:               ``--profile openmower``: attitude
               ``/ll/imu/data_raw`` Imu without     estimated; speeds rpm * 2 pi / 60
               orientation, ``/ll/diff_drive/
               {left,right}_esc_status``
               mower_msgs/ESCStatus (``int16 rpm``
               of the wheel, ``float32 current``
               A, ``uint32 tacho``), ``/cmd_vel``
=============  ===================================  ==========================================

Every layout also carries the ``/mowerwatch/truth`` topic and, for an IMU off the axle,
``/tf_static``; the sidecar truth file is the same in every layout.

OpenMower's ESCStatus: both ESC messages of one low-level cycle are published together (the
right one 1 ns after the left, so that their order is fixed); ``rpm`` is the wheel speed in
rev/min rounded to an integer (int16, as the real message: 1 rpm = 0.105 rad/s, about 3 % of
the wheel speed at 0.3 m/s); ``tacho`` counts :data:`TACHO_PER_WHEEL_REV` steps per wheel
revolution, wrapping at 2^32 (uint32); ``status`` is 0 (OK); temperatures 30 degC. The ESC
message has no header: a reader can only use the log time.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from mowerwatch.errors import SimulationError
from mowerwatch.signals import GROUP_FIELDS, Group

LAYOUTS = ("default", "raw-imu", "openmower")
"""Layout names, as ``mowerwatch simulate --layout`` takes them."""

ESC_STATUS_TYPE = "mower_msgs/msg/ESCStatus"
ESC_STATUS_MSG = """\
uint8 status
float32 current
uint32 tacho
int16 rpm
float32 temperature_motor
float32 temperature_pcb
"""
"""OpenMower's mower_msgs/ESCStatus definition (as in OpenMower's ``mower_msgs`` package)."""

TACHO_PER_WHEEL_REV = 90
"""Tacho steps per wheel revolution written into ESCStatus.tacho (a 15-pole-pair hub motor's
commutation steps, 6 per electrical turn; nothing in mowerwatch reads it)."""

IMU_T = "sensor_msgs/msg/Imu"
JOINT_STATE_T = "sensor_msgs/msg/JointState"
TWIST_T = "geometry_msgs/msg/Twist"

_WHEEL_COLS = GROUP_FIELDS[Group.WHEELS]
_SPEED = (_WHEEL_COLS.index("speed_left_rad_s"), _WHEEL_COLS.index("speed_right_rad_s"))
_CURRENT = (_WHEEL_COLS.index("current_left_a"), _WHEEL_COLS.index("current_right_a"))
RAD_S_TO_RPM = 60.0 / (2.0 * math.pi)
INT16_MAX = 32767


@dataclass(frozen=True)
class Layout:
    """One topic layout: the topics (name -> message type), the IMU topic, what the IMU
    message's orientation holds, and the profile that reads it.

    ``imu_orientation``: ``"log"`` (the simulated attitude filter's output), ``"none"``
    (REP-145: quaternion zero, ``orientation_covariance[0] = -1``) or ``"identity"`` (a
    driver's placeholder: a constant identity quaternion, covariance 0)."""

    name: str
    description: str
    profile: str
    imu_topic: str
    imu_orientation: str
    wheel_topics: dict[str, str]
    cmd_topic: str

    def topics(self) -> dict[str, str]:
        """Every data topic -> its message type (truth and tf_static not included)."""
        return {self.imu_topic: IMU_T, **self.wheel_topics, self.cmd_topic: TWIST_T}


ESC_LEFT_TOPIC = "/ll/diff_drive/left_esc_status"
ESC_RIGHT_TOPIC = "/ll/diff_drive/right_esc_status"

LAYOUT_SPECS: dict[str, Layout] = {
    "default": Layout(
        "default",
        "Imu with orientation, JointState wheels, Twist cmd_vel",
        "default",
        "/imu/data",
        "log",
        {"/wheels/state": JOINT_STATE_T},
        "/cmd_vel",
    ),
    "raw-imu": Layout(
        "raw-imu",
        "the default layout with an Imu without orientation (attitude estimated)",
        "default",
        "/imu/data",
        "none",
        {"/wheels/state": JOINT_STATE_T},
        "/cmd_vel",
    ),
    "openmower": Layout(
        "openmower",
        "OpenMower: ll/imu/data_raw without orientation, two ESCStatus (int16 rpm, A)",
        "openmower",
        "/ll/imu/data_raw",
        "none",
        {ESC_LEFT_TOPIC: ESC_STATUS_TYPE, ESC_RIGHT_TOPIC: ESC_STATUS_TYPE},
        "/cmd_vel",
    ),
}
"""Layout name -> its topics."""


IMU_ORIENTATIONS = ("log", "none", "identity")


def get_layout(name: str | Layout) -> Layout:
    """The layout called ``name`` (a Layout is returned as it is); SimulationError naming the
    known ones otherwise."""
    if isinstance(name, Layout):
        if name.imu_orientation not in IMU_ORIENTATIONS:
            raise SimulationError(
                f"imu_orientation {name.imu_orientation!r}; known: {', '.join(IMU_ORIENTATIONS)}"
            )
        return name
    try:
        return LAYOUT_SPECS[name]
    except KeyError:
        raise SimulationError(f"unknown layout {name!r}; known: {', '.join(LAYOUTS)}") from None


def register_types(store: Any) -> None:
    """Add mower_msgs/ESCStatus to a rosbags typestore (once)."""
    if ESC_STATUS_TYPE not in store.types:
        from rosbags.typesys import get_types_from_msg

        store.register(get_types_from_msg(ESC_STATUS_MSG, ESC_STATUS_TYPE))


def rpm_int16(speed_rad_s: np.ndarray) -> np.ndarray:
    """Wheel speeds rad/s -> ESCStatus.rpm: rev/min rounded half to even, clipped to int16."""
    rpm = np.rint(np.asarray(speed_rad_s, dtype=np.float64) * RAD_S_TO_RPM)
    return np.asarray(np.clip(np.nan_to_num(rpm), -INT16_MAX - 1, INT16_MAX), dtype=np.int16)


class EscWriter:
    """Serialises the wheels group as two ESCStatus topics, carrying the tacho count (wheel
    angle integrated from the speeds, rad) from one chunk to the next."""

    def __init__(self, store: Any, serialise: Callable[[Any, str], Any]) -> None:
        register_types(store)
        self._cls = store.types[ESC_STATUS_TYPE]
        self._ser = serialise
        self._angle_rad = [0.0, 0.0]
        self._last_ns: int | None = None

    def messages(
        self, t_ns: np.ndarray, log_ns: np.ndarray, values: np.ndarray
    ) -> list[tuple[int, int, str, bytes]]:
        """(log_ns, tie-break, topic, bytes) of both ESCs for every wheels row."""
        out: list[tuple[int, int, str, bytes]] = []
        rpm = [rpm_int16(values[:, _SPEED[s]]) for s in (0, 1)]
        steps_per_rad = TACHO_PER_WHEEL_REV / (2.0 * math.pi)
        for k, (t, lt) in enumerate(zip(t_ns.tolist(), log_ns.tolist(), strict=True)):
            dt = 0.0 if self._last_ns is None else (t - self._last_ns) * 1e-9
            self._last_ns = t
            for side, topic in enumerate((ESC_LEFT_TOPIC, ESC_RIGHT_TOPIC)):
                speed = float(values[k, _SPEED[side]])
                if math.isfinite(speed):
                    self._angle_rad[side] += abs(speed) * dt
                tacho = int(self._angle_rad[side] * steps_per_rad) & 0xFFFFFFFF
                msg = self._cls(
                    status=0,
                    current=float(values[k, _CURRENT[side]]),
                    tacho=tacho,
                    rpm=int(rpm[side][k]),
                    temperature_motor=30.0,
                    temperature_pcb=30.0,
                )
                out.append((lt + side, 2, topic, bytes(self._ser(msg, ESC_STATUS_TYPE))))
        return out
