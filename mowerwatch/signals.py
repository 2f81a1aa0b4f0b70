"""The tool's signals, their units, fault labels, and the time-ordered batch passed from the
engine to detectors and sinks.

Conventions (fixed for the whole project):

* REP-103 body axes: x forward, y left, z up. REP-145 IMU: ``accel_*`` is specific force,
  about +9.82 m/s^2 on z at rest.
* Pitch is the rotation about body y (right-hand rule, REP-103): **positive pitch = nose
  down**. Driving uphill therefore has negative pitch, and gravity's along-track component
  that the wheels must overcome is ``-m*g*sin(pitch)``. Use the :mod:`mowerwatch.geometry`
  helpers rather than re-deriving.
* SI units inside; field names carry their unit suffix.
* Time is integer nanoseconds (``np.int64``) in the log's own clock.

Signals are grouped: every group is one clock (one timestamp per row).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
import numpy.typing as npt

G_M_S2 = 9.82
"""Gravitational acceleration used throughout (thesis value), m/s^2."""

WHEEL_RADIUS_M = 0.1225
"""Drive wheel radius of the thesis mower, m."""

TRACK_WIDTH_M = 0.46
"""Distance between the drive wheels, m (the thesis's 0.04645 m is a misprint)."""

F64Array = npt.NDArray[np.float64]
I64Array = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
I8Array = npt.NDArray[np.int8]


class Group(StrEnum):
    """Signal groups; each has its own timestamps."""

    IMU = "imu"
    WHEELS = "wheels"
    CMD = "cmd"


IMU_FIELDS: tuple[str, ...] = (
    "accel_x_m_s2",
    "accel_y_m_s2",
    "accel_z_m_s2",
    "gyro_x_rad_s",
    "gyro_y_rad_s",
    "gyro_z_rad_s",
    "quat_w",
    "quat_x",
    "quat_y",
    "quat_z",
)
WHEEL_FIELDS: tuple[str, ...] = (
    "speed_left_rad_s",
    "speed_right_rad_s",
    "current_left_a",
    "current_right_a",
)
CMD_FIELDS: tuple[str, ...] = ("linear_m_s", "angular_rad_s")

SAMPLE_LIMITS: dict[str, float] = {
    **{f"accel_{a}_m_s2": 16 * 9.80665 for a in "xyz"},  # 16 g, the usual MEMS full scale
    **{f"gyro_{a}_rad_s": 35.0 for a in "xyz"},  # ~2000 deg/s
    **{f"quat_{a}": 1.0 + 1e-6 for a in "wxyz"},  # a unit quaternion's components
    "speed_left_rad_s": 500.0,
    "speed_right_rad_s": 500.0,
    "current_left_a": 50.0,
    "current_right_a": 50.0,
    "linear_m_s": 20.0,
    "angular_rad_s": 35.0,
}
"""Largest physically possible magnitude of each field (SI units). A sample with a field
beyond it (or infinite) cannot come from a working sensor and is rejected as
``out_of_range`` by the engine's order checks; NaN means "not available" and passes."""

GROUP_FIELDS: dict[Group, tuple[str, ...]] = {
    Group.IMU: IMU_FIELDS,
    Group.WHEELS: WHEEL_FIELDS,
    Group.CMD: CMD_FIELDS,
}
"""Every field of every group, in column order. A source that lacks a field fills it with
NaN and leaves it out of its ``available`` set."""


class Fault(StrEnum):
    """Fault labels used in alarms, ground truth and report.json."""

    LIFT_FRONT = "lift_front"
    LIFT_BACK = "lift_back"
    LIFT_WHOLE = "lift_whole"
    LIFT_SIDE = "lift_side"
    COLLISION = "collision"
    WHEEL_SLIP = "wheel_slip"
    EXTERNAL_FORCE = "external_force"


FAULT_CODES: tuple[str, ...] = ("none", *[f.value for f in Fault])
"""Integer fault codes used in ``DetectorOutput.fault_code``: 0 = no alarm, i = FAULT_CODES[i]."""


def fault_code(fault: Fault | str) -> int:
    """Integer code of a fault label (see :data:`FAULT_CODES`)."""
    return FAULT_CODES.index(str(fault))


@dataclass(frozen=True)
class GroupChunk:
    """Consecutive rows of one signal group, strictly increasing in time.

    ``t_ns``: (n,) int64, log clock. ``values``: (n, len(GROUP_FIELDS[group])) float64, columns
    in :data:`GROUP_FIELDS` order; unavailable fields are NaN.
    """

    group: Group
    t_ns: I64Array
    values: F64Array

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    def col(self, name: str) -> F64Array:
        """One column by field name (a view)."""
        return self.values[:, GROUP_FIELDS[self.group].index(name)]

    def cols(self, *names: str) -> F64Array:
        """Several columns by field name, shape (n, len(names)) (a copy)."""
        idx = [GROUP_FIELDS[self.group].index(n) for n in names]
        return self.values[:, idx]

    @staticmethod
    def empty(group: Group) -> GroupChunk:
        """A chunk with no rows."""
        return GroupChunk(
            group,
            np.empty(0, dtype=np.int64),
            np.empty((0, len(GROUP_FIELDS[group])), dtype=np.float64),
        )


@dataclass(frozen=True)
class Batch:
    """All samples of all groups with ``t_start_ns < t <= t_end_ns``.

    Batches are contiguous and non-overlapping: batch k+1 starts where batch k ended. Every
    group key in :data:`GROUP_FIELDS` is present (possibly empty). A detector must give the
    same output whether the log arrives as one batch or cut at arbitrary boundaries; where
    samples of two groups have the same timestamp, treat CMD before WHEELS before IMU.
    """

    t_start_ns: int
    t_end_ns: int
    groups: dict[Group, GroupChunk] = field(default_factory=dict)

    def __getitem__(self, group: Group) -> GroupChunk:
        return self.groups.get(group) or GroupChunk.empty(group)
