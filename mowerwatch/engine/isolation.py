"""Fault isolation: which external force it was, from the signed residuals of a short
evidence window after the combined decision's onset.

The combined decision (:class:`~mowerwatch.engine.step.Combiner`) stops the blade as soon as
any detector alarms, with the leading detector's label. :class:`Isolator` then names the
class once, ``window_s`` (0.2 s) after that onset, from what the IMU, the wheels and the
command did around it, with a fault-signature table extended from the thesis's (Norin 2017
§4.3, table 4.1: pitch change sign for front/back lifts, the wheels spinning free for lifted
drive wheels): see :func:`isolate` and ``docs/detectors.md`` ("Isolation"). The table's
thresholds were chosen on the ``mowing_tune`` suite (seeds 50-54) only.

Evidence (all causal, from samples up to the decision time ``t_r = onset + window_s``):

* **tilt change** ``tilt_fwd_deg`` (nose down +) and ``tilt_left_deg`` (left side up +): the
  body z axis in world axes at ``t_r`` (mean of the last ``end_s``) minus its mean over
  ``reference_s`` ending ``lookback_s`` before the onset, both seen along the heading at
  ``t_r``. Turning on a plane slope leaves the body z axis where it is in world axes, so a
  turn on a slope does not read as a tilt; a lift does.
* **rise** ``kf_rise_m``: the change of ``odometry_kf``'s unexplained height (its ``dz_m``
  residual, sign turned so that up is +) from the baseline to ``t_r``; without that
  detector ``rise_m``: the body's vertical displacement from ``baseline_gap_s`` before the
  onset to ``t_r``, the world-vertical specific force (minus its baseline mean) integrated
  twice.
* **impact** ``accel_peak_m_s2``: the largest horizontal specific force change (body x, y,
  minus the baseline mean) from 0.1 s before the onset to ``t_r``; ``accel_peak_before_m_s2``
  the same from ``impact_before_s`` before the onset (an impact that the detectors caught
  late).
* **wheels vs command** ``speed_error_rad_s``: how much faster than commanded the driven
  wheels turn (mean of both, signed along the command, change from the baseline), and
  ``current_change_a``: the change of their mean current from the baseline.
* **standing**: the command and the wheels at rest (commanded plus baseline measured wheel
  speeds below ``standing_speed_rad_s``); ``wheel_speed_rad_s``: how fast the wheels turn at
  ``t_r`` (a mower sliding at rest turns them).

Baseline: the ``baseline_s`` before ``onset - baseline_gap_s``. Time is the log's clock, ns.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from mowerwatch.detectors.base import DetectorOutput
from mowerwatch.detectors.common import MowerGeometry, Settings, setting
from mowerwatch.geometry import ACCEL_FIELDS, QUAT_FIELDS, up_in_body
from mowerwatch.signals import (
    FAULT_CODES,
    GROUP_FIELDS,
    Batch,
    F64Array,
    Fault,
    Group,
    I64Array,
)

NS_PER_S = 1_000_000_000
_GROUPS: tuple[Group, ...] = (Group.IMU, Group.WHEELS, Group.CMD)

HEIGHT_RESIDUAL: tuple[str, str] = ("odometry_kf", "dz_m")
"""The detector residual the isolation reads: ``odometry_kf``'s unexplained height."""

FEATURES: tuple[str, ...] = (
    "tilt_fwd_deg",
    "tilt_left_deg",
    "kf_rise_m",
    "rise_m",
    "accel_peak_m_s2",
    "accel_peak_before_m_s2",
    "speed_error_rad_s",
    "current_change_a",
    "wheel_cmd_rad_s",
    "wheel_speed_rad_s",
    "speed_error_end_rad_s",
    "current_a",
)
"""Evidence names, unit in the suffix (``wheel_cmd_rad_s``: commanded plus measured baseline
wheel speed magnitudes, the standing test; ``wheel_speed_rad_s``: mean wheel speed magnitude
at the decision time; ``speed_error_end_rad_s``: the wheels' speed minus the command at the
decision time, signed along the command, not against the baseline; ``current_a``: their
mean current then, signed along the command, i.e. the drive force they deliver)."""


@dataclass(frozen=True, kw_only=True)
class IsolationSettings(Settings):
    """Settings of the isolation step (defaults chosen on the ``mowing_tune`` suite)."""

    detector = "isolation"

    window_s: float = setting(0.2, "s", gt=0.0, le=2.0, doc="evidence window after the onset")
    lookback_s: float = setting(1.5, "s", gt=0.0, le=5.0, doc="attitude reference before onset")
    reference_s: float = setting(0.1, "s", gt=0.0, le=1.0, doc="length of the attitude reference")
    end_s: float = setting(0.05, "s", gt=0.0, le=1.0, doc="IMU mean at the decision time")
    wheel_end_s: float = setting(0.12, "s", gt=0.0, le=1.0, doc="wheel mean at decision time")
    baseline_s: float = setting(0.3, "s", gt=0.0, le=2.0, doc="baseline length")
    baseline_gap_s: float = setting(0.1, "s", ge=0.0, le=2.0, doc="baseline end before onset")
    impact_before_s: float = setting(1.0, "s", ge=0.0, le=5.0, doc="impact search before onset")
    tilt_driving_deg: float = setting(2.5, "deg", gt=0.0, doc="tilt change of a lift, driving")
    tilt_standing_deg: float = setting(1.0, "deg", gt=0.0, doc="tilt change of a lift, standing")
    roll_standing_deg: float = setting(0.5, "deg", gt=0.0, doc="roll of a side lift, standing")
    impact_m_s2: float = setting(8.0, "m/s^2", gt=0.0, doc="horizontal impact of a collision")
    impact_before_m_s2: float = setting(4.0, "m/s^2", gt=0.0, doc="impact before the onset")
    rise_m: float = setting(0.01, "m", gt=0.0, doc="rise of a whole lift (accelerometer)")
    kf_rise_m: float = setting(0.008, "m", gt=0.0, doc="rise of a whole lift (odometry_kf)")
    back_rise_m: float = setting(0.005, "m", gt=0.0, doc="least rise of a back lift (odometry_kf)")
    free_spin_rad_s: float = setting(0.5, "rad/s", gt=0.0, doc="wheels faster than commanded")
    blocked_current_a: float = setting(0.15, "A", gt=0.0, doc="current rise of a blocked mower")
    blocked_speed_rad_s: float = setting(0.3, "rad/s", gt=0.0, doc="wheels slower than commanded")
    blocked_drive_a: float = setting(0.3, "A", gt=0.0, doc="least drive current when blocked")
    pushing_current_a: float = setting(
        0.55, "A", gt=0.0, doc="drive current of a mower pushing against an obstacle"
    )
    standing_speed_rad_s: float = setting(0.5, "rad/s", gt=0.0, doc="at rest below this")
    set_down_s: float = setting(
        4.0,
        "s",
        ge=0.0,
        doc="a tilt within this of a tilt lift's onset that brings the attitude back toward the "
        "one before that lift is its set-down (named as that lift); 0: off",
    )

    @property
    def history_ns(self) -> int:
        """How much input history the isolation needs before a decision time, ns."""
        before = max(self.lookback_s + self.reference_s, self.baseline_gap_s + self.baseline_s)
        before = max(before, self.impact_before_s, 0.1)
        return round((before + self.window_s + 0.5) * NS_PER_S)


@dataclass(frozen=True)
class Isolation:
    """One isolation decision: the class named at ``t_ns`` for the episode that began at
    ``onset_ns``, the rule of the signature table that named it, and the evidence
    (:data:`FEATURES`; NaN where an input was missing). ``fault`` is None when the evidence
    was incomplete (no IMU attitude or no wheel samples in the window): the onset label
    then stays."""

    onset_ns: int
    t_ns: int
    fault: str | None
    rule: str
    features: dict[str, float] = field(default_factory=dict)

    def text(self, onset_fault: str) -> str:
        """One line for the recording: the decision, its rule and the evidence."""
        ev = ", ".join(f"{k} {v:.3g}" for k, v in self.features.items())
        dt = (self.t_ns - self.onset_ns) / NS_PER_S
        name = self.fault if self.fault is not None else f"{onset_fault} (kept)"
        return (
            f"isolation {dt:.2f} s after onset: {name} by {self.rule} (onset {onset_fault}); {ev}"
        )


_TEXT_LINE = re.compile(
    r"^isolation (?P<dt>[0-9.]+) s after onset: (?P<fault>\S+)(?P<kept> \(kept\))? by .*?"
    r"\(onset (?P<onset>\S+)\)"
)


def parse_text(line: str) -> tuple[float, str | None, str] | None:
    """Read back a line of :meth:`Isolation.text` (as a recording keeps it): the decision's
    delay after the onset, s (to 0.01 s), its class (None: the onset label was kept) and the
    onset label; None for another line."""
    m = _TEXT_LINE.match(line)
    if m is None:
        return None
    return float(m["dt"]), None if m["kept"] else m["fault"], m["onset"]


def isolate(f: dict[str, float], s: IsolationSettings) -> tuple[Fault | None, str]:
    """The fault-signature table: the class and the rule that named it, first match wins.

    ====  =========================================  ============  ==========================
    rule  evidence                                   class         physics
    ====  =========================================  ============  ==========================
    1     ``accel_peak`` >= ``impact_m_s2``          collision     a hit: a horizontal jolt
    2     abs(``tilt_left``) >= tilt (standing:      lift_side     one side raised (roll)
          ``roll_standing_deg``), > abs(fwd)
    3     ``tilt_fwd`` >= tilt and ``kf_rise`` >=    lift_back     nose down about the caster
          ``back_rise_m`` (or no odometry_kf)                      line: the IMU rises too
    3b    ``tilt_fwd`` >= tilt, ``kf_rise`` below    lift_front    nose down about the rear
          ``back_rise_m``                                          axle: a front lift set down
    4     ``kf_rise`` >= ``kf_rise_m`` (else, with-  lift_whole    raised without tilting
          out odometry_kf, ``rise`` >= ``rise_m``)
    5     ``tilt_fwd`` <= -tilt                      lift_front    nose up about the rear axle
    6     standing, ``wheel_speed`` >= standing      wheel_slip    sliding: the wheels turn
          speed                                                    without a command or jolt
    6b    standing (command and wheels at rest)      collision     a push (no tilt, no rise)
    7     ``accel_peak_before`` >= impact_before     collision     a jolt the detectors saw late
    7b    ``current`` >= ``pushing_current_a``       collision     the drive pushes with full
                                                                   grip (a slip cannot take
                                                                   that force): against an
                                                                   obstacle met slowly
    8     ``speed_error`` >= ``free_spin``           wheel_slip    wheels faster than commanded
    9     ``current_change`` >= blocked current,     collision     wheels held back, loaded
          ``speed_error`` <= -blocked speed and
          ``current`` >= ``blocked_drive_a``
    10    otherwise (driving)                        wheel_slip    wheels and body disagree
    ====  =========================================  ============  ==========================

    ``tilt`` is ``tilt_standing_deg`` at rest, else ``tilt_driving_deg``. Returns
    ``(None, reason)`` when an essential input (tilt, impact) is missing.
    """
    tf, tl = f["tilt_fwd_deg"], f["tilt_left_deg"]
    if not (math.isfinite(tf) and math.isfinite(tl) and math.isfinite(f["accel_peak_m_s2"])):
        return None, "no IMU attitude in the window"
    standing = f["wheel_cmd_rad_s"] < s.standing_speed_rad_s
    tilt = s.tilt_standing_deg if standing else s.tilt_driving_deg
    if f["accel_peak_m_s2"] >= s.impact_m_s2:
        return Fault.COLLISION, "impact"
    # a small side lift of a standing mower rolls it slowly: 5-7 deg over up to 1 s is only
    # 0.7-0.9 deg at the decision time, and at rest nothing else rolls it (a push jolts: rule 1)
    if abs(tl) >= (s.roll_standing_deg if standing else tilt) and abs(tl) > abs(tf):
        return Fault.LIFT_SIDE, "roll"
    kf_rise = f.get("kf_rise_m", math.nan)
    if tf >= tilt:
        if kf_rise < s.back_rise_m:  # NaN compares False: without odometry_kf, a back lift
            return Fault.LIFT_FRONT, "nose down without rise"
        return Fault.LIFT_BACK, "nose down"
    if kf_rise >= s.kf_rise_m or (not math.isfinite(kf_rise) and f["rise_m"] >= s.rise_m):
        return Fault.LIFT_WHOLE, "rise"
    if tf <= -tilt:
        return Fault.LIFT_FRONT, "nose up"
    if standing and f["wheel_speed_rad_s"] >= s.standing_speed_rad_s:
        return Fault.WHEEL_SLIP, "wheels turn at rest"  # sliding (a push jolts: rule 1)
    if standing:
        return Fault.COLLISION, "push at rest"
    if f["accel_peak_before_m_s2"] >= s.impact_before_m_s2:
        return Fault.COLLISION, "impact before onset"
    err, cur = f["speed_error_rad_s"], f["current_change_a"]
    drive = f.get("current_a", math.nan)
    if drive >= s.pushing_current_a:
        return Fault.COLLISION, "pushing"  # NaN compares False
    if math.isfinite(err) and err >= s.free_spin_rad_s:
        return Fault.WHEEL_SLIP, "free spin"
    if cur >= s.blocked_current_a and err <= -s.blocked_speed_rad_s and drive >= s.blocked_drive_a:
        return Fault.COLLISION, "blocked"  # NaN compares False
    return Fault.WHEEL_SLIP, "grip lost"


class _History:
    """Recent rows of one input group or residual (strictly increasing in time)."""

    def __init__(self, n_cols: int) -> None:
        self.t_ns: I64Array = np.empty(0, dtype=np.int64)
        self.values: F64Array = np.empty((0, n_cols), dtype=np.float64)

    def push(self, t_ns: I64Array, values: F64Array) -> None:
        """Append rows (later than those held)."""
        if t_ns.shape[0]:
            self.t_ns = np.concatenate([self.t_ns, t_ns])
            self.values = np.concatenate([self.values, values])

    def trim(self, t_min_ns: int, *, keep_one_older: bool = False) -> None:
        """Drop rows at or before ``t_min_ns`` (with ``keep_one_older``: all but the last of
        them, e.g. the command still in force)."""
        k = int(np.searchsorted(self.t_ns, t_min_ns, side="right"))
        if keep_one_older:
            k = max(k - 1, 0)
        if k:
            self.t_ns, self.values = self.t_ns[k:], self.values[k:]

    def rows(self, lo_ns: int, hi_ns: int, *, one_older: bool = False) -> tuple[I64Array, F64Array]:
        """Rows with ``lo_ns < t <= hi_ns`` (with ``one_older``: plus the last row before)."""
        a = int(np.searchsorted(self.t_ns, lo_ns, side="right"))
        if one_older:
            a = max(a - 1, 0)
        b = int(np.searchsorted(self.t_ns, hi_ns, side="right"))
        return self.t_ns[a:b], self.values[a:b]


def height_change(
    height: tuple[I64Array, F64Array], onset_ns: int, t_ns: int, s: IsolationSettings
) -> float:
    """Rise, m (up +), from ``odometry_kf``'s unexplained height channel (``dz_m``, which
    falls when the IMU rises and the wheels do not): its mean over the last
    ``wheel_end_s`` before ``t_ns`` against its baseline mean; NaN without it."""
    t, v = height
    b1 = onset_ns - round(s.baseline_gap_s * NS_PER_S)
    b0 = b1 - round(s.baseline_s * NS_PER_S)
    base = v[(t > b0) & (t <= b1), 0]
    end = v[(t > t_ns - round(s.wheel_end_s * NS_PER_S)) & (t <= t_ns), 0]
    base, end = base[np.isfinite(base)], end[np.isfinite(end)]
    if not end.shape[0]:
        return math.nan
    return -(float(np.mean(end)) - (float(np.mean(base)) if base.shape[0] else 0.0))


def _body_z_world(q: F64Array) -> tuple[F64Array, F64Array]:
    """World x, y components of the body z axis, (n, 2), and the yaw, rad, of (n, 4)
    quaternions w, x, y, z (body to world; need not be unit length)."""
    n = np.sqrt(np.sum(q * q, axis=1))
    n = np.where(n > 0, n, np.nan)
    w, x, y, z = (q[:, i] / n for i in range(4))
    zx = 2.0 * (x * z + w * y)
    zy = 2.0 * (y * z - w * x)
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.column_stack([zx, zy]), yaw


def _mean(x: F64Array) -> float:
    return float(np.mean(x)) if x.shape[0] else math.nan


def _mean_z_world(
    imu: tuple[I64Array, F64Array], lo_ns: int, hi_ns: int
) -> tuple[float, float] | None:
    """Mean world x, y components of the body z axis over IMU rows with ``lo < t <= hi``
    (unitless, ~ tilt in rad for small tilts); None without finite attitudes there."""
    t, x = imu
    m = (t > lo_ns) & (t <= hi_ns)
    f = GROUP_FIELDS[Group.IMU]
    q = x[m][:, [f.index(c) for c in QUAT_FIELDS]]
    if not q.shape[0] or not np.isfinite(q).all():
        return None
    zxy, _ = _body_z_world(q)
    mean = zxy.mean(axis=0)
    return float(mean[0]), float(mean[1])


TILT_LIFTS: frozenset[str] = frozenset(
    {Fault.LIFT_FRONT.value, Fault.LIFT_BACK.value, Fault.LIFT_SIDE.value}
)
"""Lifts that tilt the mower: setting one down tilts it back (see ``set_down_s``)."""


def evidence(
    imu: tuple[I64Array, F64Array],
    wheels: tuple[I64Array, F64Array],
    cmd: tuple[I64Array, F64Array],
    onset_ns: int,
    t_ns: int,
    s: IsolationSettings,
    geometry: MowerGeometry,
) -> dict[str, float]:
    """The isolation's evidence (:data:`FEATURES`) at ``t_ns`` for an onset at ``onset_ns``,
    from input rows (time ns, values in :data:`~mowerwatch.signals.GROUP_FIELDS` order) that
    reach at least ``s.history_ns`` back; only rows with ``t <= t_ns`` are used."""
    ns = NS_PER_S
    ti, xi = imu
    tw, xw = wheels
    tc, xc = cmd
    out = dict.fromkeys(FEATURES, math.nan)
    b1 = onset_ns - round(s.baseline_gap_s * ns)
    b0 = b1 - round(s.baseline_s * ns)

    def sel(t: I64Array, lo: int, hi: int) -> np.ndarray:
        return (t > lo) & (t <= hi)

    imu_f = GROUP_FIELDS[Group.IMU]
    q = xi[:, [imu_f.index(c) for c in QUAT_FIELDS]]
    acc = xi[:, [imu_f.index(c) for c in ACCEL_FIELDS]]
    m_base = sel(ti, b0, b1)
    m_end = sel(ti, t_ns - round(s.end_s * ns), t_ns)
    ref1 = onset_ns - round(s.lookback_s * ns)
    end_z = _mean_z_world(imu, t_ns - round(s.end_s * ns), t_ns)
    ref_z = _mean_z_world(imu, ref1 - round(s.reference_s * ns), ref1)
    if end_z is not None and ref_z is not None:
        d = (end_z[0] - ref_z[0], end_z[1] - ref_z[1])
        psi = float(_body_z_world(q[m_end][-1:])[1][0])
        c, sn = math.cos(psi), math.sin(psi)
        # body z axis tilts forward when the nose goes down, to the right when the left rises
        out["tilt_fwd_deg"] = math.degrees(c * d[0] + sn * d[1])
        out["tilt_left_deg"] = math.degrees(sn * d[0] - c * d[1])
    if m_base.any() and np.isfinite(acc[m_base]).all():
        da = acc[:, :2] - acc[m_base, :2].mean(axis=0)
        norm = np.hypot(da[:, 0], da[:, 1])
        m_win = sel(ti, onset_ns - round(0.1 * ns), t_ns)
        m_long = sel(ti, onset_ns - round(s.impact_before_s * ns), t_ns)
        if m_win.any():
            out["accel_peak_m_s2"] = float(np.max(norm[m_win]))
        if m_long.any():
            out["accel_peak_before_m_s2"] = float(np.max(norm[m_long]))
        m_rise = sel(ti, b1, t_ns)
        if m_rise.any() and np.isfinite(q[m_base]).all() and np.isfinite(q[m_rise]).all():
            # world-vertical specific force, m/s^2 (the world z row of the rotation)
            az_base = np.sum(up_in_body(q[m_base]) * acc[m_base], axis=1).mean()
            az = np.sum(up_in_body(q[m_rise]) * acc[m_rise], axis=1) - az_base
            t_rise = ti[m_rise]
            dt = np.diff(np.concatenate([[t_rise[0]], t_rise])) / ns
            vz = np.cumsum(az * dt)
            out["rise_m"] = float(np.sum(vz * dt))
    wf = GROUP_FIELDS[Group.WHEELS]
    w_base = sel(tw, b0, b1)
    w_end = sel(tw, t_ns - round(s.wheel_end_s * ns), t_ns)
    r, b = geometry.wheel_radius_m, geometry.track_width_m
    if tw.shape[0]:
        k = np.searchsorted(tc, tw, side="right") - 1
        held = k >= 0
        kk = np.maximum(k, 0)
        cf = GROUP_FIELDS[Group.CMD]
        lin = np.where(held, xc[kk, cf.index("linear_m_s")], 0.0) if tc.shape[0] else 0.0 * tw
        ang = np.where(held, xc[kk, cf.index("angular_rad_s")], 0.0) if tc.shape[0] else 0.0 * tw
        lin = np.nan_to_num(np.asarray(lin, dtype=np.float64))
        ang = np.nan_to_num(np.asarray(ang, dtype=np.float64))
        cmd_l = (lin - 0.5 * ang * b) / r
        cmd_r = (lin + 0.5 * ang * b) / r
        sp_l, sp_r = xw[:, wf.index("speed_left_rad_s")], xw[:, wf.index("speed_right_rad_s")]
        cur = 0.5 * (xw[:, wf.index("current_left_a")] + xw[:, wf.index("current_right_a")])
        err = 0.5 * ((sp_l - cmd_l) * np.sign(cmd_l) + (sp_r - cmd_r) * np.sign(cmd_r))
        at_rest = np.abs(cmd_l[w_end]).mean() + np.abs(cmd_r[w_end]).mean() if w_end.any() else 0
        moving = np.abs(sp_l[w_base]).mean() + np.abs(sp_r[w_base]).mean() if w_base.any() else 0
        out["wheel_cmd_rad_s"] = float(np.nan_to_num(at_rest + moving))
        out["wheel_speed_rad_s"] = 0.5 * (_mean(np.abs(sp_l[w_end])) + _mean(np.abs(sp_r[w_end])))
        out["speed_error_rad_s"] = _mean(err[w_end]) - _mean(err[w_base])
        out["current_change_a"] = _mean(cur[w_end]) - _mean(cur[w_base])
        out["speed_error_end_rad_s"] = _mean(err[w_end])
        cur_l, cur_r = xw[:, wf.index("current_left_a")], xw[:, wf.index("current_right_a")]
        drive = 0.5 * (cur_l * np.sign(cmd_l) + cur_r * np.sign(cmd_r))
        out["current_a"] = _mean(drive[w_end])
    else:
        out["wheel_cmd_rad_s"] = 0.0
    return out


class Isolator:
    """Keeps the recent inputs and names the class of a combined alarm at onset +
    ``window_s`` (causal: the decision at ``t_r`` uses samples up to ``t_r`` only, so it is
    the same however the log is cut into batches).

    Call :meth:`observe` with every batch before asking :meth:`decide` for decision times
    up to that batch's end.
    """

    def __init__(
        self, settings: IsolationSettings | None = None, geometry: MowerGeometry | None = None
    ) -> None:
        self.settings = settings if settings is not None else IsolationSettings()
        self.geometry = geometry if geometry is not None else MowerGeometry()
        self.reset()

    @property
    def window_ns(self) -> int:
        """Evidence window after the onset, ns."""
        return round(self.settings.window_s * NS_PER_S)

    def reset(self) -> None:
        """Forget the input history."""
        self._hist = {g: _History(len(GROUP_FIELDS[g])) for g in _GROUPS}
        self._height = _History(1)
        self._lift: tuple[str, int, tuple[float, float]] | None = None
        """The latest tilt lift named: class, onset ns and the attitude before it."""

    def observe(self, batch: Batch) -> None:
        """Add a batch's inputs to the history."""
        for g, h in self._hist.items():
            chunk = batch[g]
            h.push(chunk.t_ns, chunk.values)

    def observe_outputs(self, outputs: Mapping[str, DetectorOutput]) -> None:
        """Add the detectors' residuals the isolation reads (:data:`HEIGHT_RESIDUAL`) of the
        same batch."""
        name, key = HEIGHT_RESIDUAL
        out = outputs.get(name)
        if out is not None and len(out) and key in out.residuals:
            self._height.push(out.t_ns, out.residuals[key][:, None])

    def trim(self, t_end_ns: int) -> None:
        """Drop what no decision at or after ``t_end_ns`` needs (call after the decisions up
        to a batch's end); the last command before the history is kept (it still holds)."""
        lo = t_end_ns - self.settings.history_ns
        for g, h in self._hist.items():
            h.trim(lo, keep_one_older=g is Group.CMD)
        self._height.trim(lo)

    def decide(self, onset_ns: int, t_ns: int) -> Isolation:
        """The class of the episode that began at ``onset_ns``, named at ``t_ns``."""
        s = self.settings
        lo = t_ns - s.history_ns
        imu = self._hist[Group.IMU].rows(lo, t_ns)
        wheels = self._hist[Group.WHEELS].rows(lo, t_ns)
        cmd = self._hist[Group.CMD].rows(lo, t_ns, one_older=True)
        f = evidence(imu, wheels, cmd, onset_ns, t_ns, s, self.geometry)
        f["kf_rise_m"] = height_change(self._height.rows(lo, t_ns), onset_ns, t_ns, s)
        fault, rule = isolate(f, s)
        if fault is not None and wheels[0].shape[0] == 0:
            fault, rule = None, "no wheel samples in the window"
        name = None if fault is None else fault.value
        if name in TILT_LIFTS:
            name, rule = self._set_down(name, rule, imu, onset_ns, t_ns)
        return Isolation(onset_ns, t_ns, name, rule, f)

    def _set_down(
        self,
        name: str,
        rule: str,
        imu: tuple[I64Array, F64Array],
        onset_ns: int,
        t_ns: int,
    ) -> tuple[str, str]:
        """A tilt named within ``set_down_s`` of the previous tilt lift's onset that brings
        the attitude at least ``tilt_driving_deg`` closer to the one before that lift is the
        lift's set-down (the nose coming down after a front lift reads as a back lift):
        named as that lift, rule ``set down``. Otherwise the tilt is a lift of its own and
        its attitude before the onset is kept for the next decision."""
        s = self.settings
        ref1 = onset_ns - round(s.lookback_s * NS_PER_S)
        before = _mean_z_world(imu, ref1 - round(s.reference_s * NS_PER_S), ref1)
        now = _mean_z_world(imu, t_ns - round(s.end_s * NS_PER_S), t_ns)
        prev = self._lift
        if (
            prev is not None
            and now is not None
            and before is not None
            and prev[0] != name
            and onset_ns - prev[1] <= round(s.set_down_s * NS_PER_S)
        ):
            ground = prev[2]
            off_now = math.degrees(math.hypot(now[0] - ground[0], now[1] - ground[1]))
            off_before = math.degrees(math.hypot(before[0] - ground[0], before[1] - ground[1]))
            if off_now + s.tilt_driving_deg <= off_before:
                return prev[0], "set down"
        if before is not None:
            self._lift = (name, onset_ns, before)
        return name, rule


def fault_index(fault: str) -> int:
    """Integer code of a fault label (see :data:`~mowerwatch.signals.FAULT_CODES`)."""
    return FAULT_CODES.index(fault)
