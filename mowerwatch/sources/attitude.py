"""Attitude from raw IMU data, and a check of the IMU's mounting.

Several detectors need the orientation (``imu.quat_*``) to remove gravity. Many IMU drivers
publish none (OpenMower's ``ll/imu/data_raw``, REP-145 ``orientation_covariance[0] == -1``) or
a placeholder (a constant identity quaternion). :class:`AttitudeEstimator` then estimates it
from angular rate and specific force with VQF (D. Laidig, T. Seel, "VQF: Highly accurate IMU
orientation estimation with bias estimation and magnetic disturbance rejection", Information
Fusion 2023; PyPI ``vqf``), 6D (no magnetometer: the yaw is relative and drifts, roll and
pitch are absolute), with its rest and motion gyro-bias estimation.

Why VQF and not imufusion (Madgwick's Fusion): ``benchmarks/bench_attitude.py`` compares both
against the simulator's true attitude; their roll/pitch errors are of the same size (below
1 deg RMS on slopes, bumps and mixed mowing, each better on some scenarios) while VQF runs a
whole batch in compiled code (``updateBatch``) at about a fifth of imufusion's time per
sample, which needs a Python call per sample.

Causal and cut-invariant: the filter is one VQF object fed every IMU row once, in log order;
its state is carried from one chunk to the next, so the estimate does not depend on where the
log is cut (tested). VQF needs a fixed sample period: the median log-time step of the IMU
topic's first 200 messages, read before the replay starts (a live stream: of its first
messages as they arrive, see :mod:`mowerwatch.sources.foxglove`).

One pipeline for every source: :class:`ImuSteps` holds the decision (:meth:`ImuSteps.choose`)
and the per-row steps (:meth:`ImuSteps.apply`: the ``[imu_mount]`` rotation, the estimate,
the mounting check), so that a log file and a live stream turn, estimate and check the same
rows the same way.

Rule for "no usable orientation" (:func:`orientation_problem`): the profile maps none, the
first message says ``orientation_covariance[0] == -1``, or the first messages' quaternions
are not unit quaternions or are exactly constant (a live filter's output always moves with
the sensor noise; a constant one is a placeholder).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterable, Sequence
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from vqf import VQF

from mowerwatch.geometry import QUAT_FIELDS
from mowerwatch.signals import GROUP_FIELDS, IMU_FIELDS, F64Array, Group
from mowerwatch.sources.decode import compile_getter

if TYPE_CHECKING:
    from mowerwatch.sources.mounting import Mount
    from mowerwatch.sources.profiles import ResolvedTopic

_COLS = GROUP_FIELDS[Group.IMU]
ACC = slice(_COLS.index("accel_x_m_s2"), _COLS.index("accel_x_m_s2") + 3)
GYR = slice(_COLS.index("gyro_x_rad_s"), _COLS.index("gyro_x_rad_s") + 3)
QUAT = slice(_COLS.index("quat_w"), _COLS.index("quat_w") + 4)

METHOD = "VQF 6D (vqf) from gyro_* and accel_*"
"""How the estimate is made, as shown by ``info``, the replay summary and the recording."""

CONSTANT_MIN_MESSAGES = 10
"""A quaternion is called constant only when at least this many first messages agree."""

PROBE_MESSAGES = 200
"""First messages of the IMU topic a source reads to judge its orientation and to measure
the filter's sample period."""

DEFAULT_PERIOD_S = 0.01
"""The filter's sample period when fewer than two of those messages are readable, s."""

IMU_MOTION_FIELDS = IMU_FIELDS[:6]
"""The IMU fields the estimate is made from (accel_*, gyro_*): without all of them there is
none."""


def median_period_s(times_ns: Iterable[int]) -> float | None:
    """The median positive step of consecutive times (ns, in arrival order), s; None with
    fewer than two increasing times."""
    steps = [b - a for a, b in itertools.pairwise(int(t) for t in times_ns) if b > a]
    if not steps:
        return None
    return float(sorted(steps)[len(steps) // 2]) * 1e-9


def orientation_problem(quats: Sequence[Sequence[float]]) -> str:
    """Why the first messages' quaternions (w, x, y, z) are no usable orientation, or ``""``.

    Not unit (norm off by more than 0.05, or not finite): a garbage field; exactly constant
    over at least :data:`CONSTANT_MIN_MESSAGES` messages: a placeholder."""
    if not quats:
        return ""
    q = np.asarray(quats, dtype=np.float64)
    with np.errstate(over="ignore", invalid="ignore"):
        norms = np.linalg.norm(q, axis=1)
    if not np.all(np.isfinite(norms)) or np.any(np.abs(norms - 1.0) > 0.05):
        return "the log's orientation is not a unit quaternion"
    if q.shape[0] >= CONSTANT_MIN_MESSAGES and float(np.ptp(q, axis=0).max()) == 0.0:
        w, x, y, z = (float(v) for v in q[0])
        return f"the log's orientation is a constant ({w:g}, {x:g}, {y:g}, {z:g}), a placeholder"
    return ""


class AttitudeEstimator:
    """VQF on the IMU group's rows; :meth:`apply` fills the quaternion columns in place."""

    def __init__(self, sample_period_s: float) -> None:
        if not (math.isfinite(sample_period_s) and sample_period_s > 0.0):
            raise ValueError(f"IMU sample period must be > 0 s, got {sample_period_s}")
        self.sample_period_s = sample_period_s
        self._vqf = VQF(sample_period_s)

    def apply(self, values: F64Array) -> None:
        """Estimate the orientation of rows ``values`` (n, GROUP_FIELDS[imu]) in order and
        write it to their ``quat_*`` columns (w, x, y, z). Rows with a non-finite gyro or
        accel value keep the filter state and get the previous estimate."""
        n = values.shape[0]
        if n == 0:
            return
        gyr = np.ascontiguousarray(values[:, GYR], dtype=np.float64)
        acc = np.ascontiguousarray(values[:, ACC], dtype=np.float64)
        good = cast("list[bool]", np.isfinite(np.hstack([gyr, acc])).all(axis=1).tolist())
        if all(good):
            values[:, QUAT] = self._vqf.updateBatch(gyr, acc)["quat6D"]
            return
        for k in range(n):
            if good[k]:
                self._vqf.update(gyr[k], acc[k])
            values[k, QUAT] = self._vqf.getQuat6D()


class ImuSteps:
    """What every source does to its IMU rows, in log order (a log file and a live stream
    alike): the mounting rotation (:attr:`mount`, from ``[imu_mount]``), the estimated
    attitude when the source has no usable orientation (:attr:`estimator`), and the check
    that gravity at rest is on +z (:class:`GravityCheck`). ``name`` prefixes the warning."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.mount: Mount | None = None
        self.estimator: AttitudeEstimator | None = None
        self.gravity = GravityCheck()
        self.orientation_source = ""
        """Where ``imu.quat_*`` comes from: ``"log"``, ``"estimated: ..."`` or ``""`` (no
        IMU, or one without all of :data:`IMU_MOTION_FIELDS`)."""

    def choose(
        self,
        imu: ResolvedTopic | None,
        have: list[str],
        first_msgs: Callable[[], Sequence[Any]],
        period: Callable[[], tuple[float, str]],
    ) -> bool:
        """Decide where the orientation comes from (rule in the module docstring) and set up
        the estimator when the source has no usable one; return whether it did.

        ``imu``: the IMU topic as the profile binds it; ``have``: the IMU fields the source
        gives (the quaternion fields are appended when estimating); ``first_msgs()``: up to
        :data:`PROBE_MESSAGES` first messages of the topic, deserialized (called only when
        the quaternion is mapped and available); ``period()``: the sample period, s, and how
        it was found (appended to :attr:`orientation_source`; called only when estimating).
        """
        if imu is None or not all(f in have for f in IMU_MOTION_FIELDS):
            return False
        if not all(f in have for f in QUAT_FIELDS):
            mapped = {fm.signal for fm in imu.spec.fields}
            reason = (
                "the log gives no orientation (orientation_covariance[0] = -1)"
                if all(f in mapped for f in QUAT_FIELDS)
                else "the profile maps no orientation"
            )
        else:
            paths = {fm.signal: fm for fm in imu.spec.fields}
            getters = [compile_getter(paths[f]) for f in QUAT_FIELDS]
            quats = []
            for msg in first_msgs():
                try:
                    quats.append([g(msg) for g in getters])
                except Exception:  # an unreadable field: the read counts that message
                    continue
            reason = orientation_problem(quats)
        if not reason:
            self.orientation_source = "log"
            return False
        period_s, how = period()
        self.estimator = AttitudeEstimator(period_s)
        self.orientation_source = (
            f"estimated: {METHOD} at {1.0 / period_s:.1f} Hz{how}, because {reason}"
        )
        for f in QUAT_FIELDS:
            if f not in have:
                have.append(f)
        return True

    def apply(self, values: F64Array) -> str:
        """Run the steps on IMU rows ``values`` (n, GROUP_FIELDS[imu]) in place; return the
        mounting warning (``"<name>: gravity at rest ..."``) once, on the call that decides
        it, else ``""``."""
        if self.mount is not None:
            self.mount.apply(values)
        if self.estimator is not None:
            self.estimator.apply(values)
        if not self.gravity.done:
            self.gravity.observe(values)
            if self.gravity.message:
                return f"{self.name}: {self.gravity.message}"
        return ""


GRAVITY_M_S2 = 9.82
MOUNT_WARN_DEG = 20.0
"""Gravity at rest further than this from the IMU's +z axis gives a mounting warning, deg."""
_REST_ROWS = 50


class GravityCheck:
    """Watches the first rows at rest (|gyro| < 0.05 rad/s, |accel| within 1 m/s^2 of g) and,
    once :data:`_REST_ROWS` of them are seen, tells whether the mean specific force is further
    than :data:`MOUNT_WARN_DEG` from +z (REP-145: about +9.8 m/s^2 on z at rest, z-up mount)."""

    def __init__(self) -> None:
        self._sum = np.zeros(3)
        self._n = 0
        self.message = ""
        self.done = False

    def observe(self, values: F64Array) -> None:
        """Feed IMU rows (n, GROUP_FIELDS[imu]); sets :attr:`message` once, when decided."""
        if self.done or values.shape[0] == 0:
            return
        acc, gyr = values[:, ACC], values[:, GYR]
        with np.errstate(over="ignore", invalid="ignore"):  # garbage rows: inf/NaN, not rest
            rest = (np.linalg.norm(gyr, axis=1) < 0.05) & (
                np.abs(np.linalg.norm(acc, axis=1) - GRAVITY_M_S2) < 1.0
            )
        take = acc[rest][: _REST_ROWS - self._n]
        self._sum += take.sum(axis=0)
        self._n += take.shape[0]
        if self._n < _REST_ROWS:
            return
        self.done = True
        mean = self._sum / self._n
        angle = math.degrees(math.acos(max(-1.0, min(1.0, mean[2] / np.linalg.norm(mean)))))
        if angle > MOUNT_WARN_DEG:
            x, y, z = (float(v) for v in mean)
            self.message = (
                f"gravity at rest reads ({x:.2f}, {y:.2f}, {z:.2f}) m/s^2 in the IMU frame, "
                f"{angle:.0f} deg from +z: the IMU is not mounted z-up (REP-145), so detectors "
                "read the mount as a tilt"
            )
