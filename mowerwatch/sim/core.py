"""The mower simulator: physics loop, pose, sensors, chunked output.

Model (units SI, REP-103 body axes at the middle of the rear axle, positive pitch = nose
down, positive roll = left side up; the IMU sits there unless ``imu_offset_*_m`` moves it):

* **Planar rigid body** with forward speed ``v``, lateral speed ``vy`` and yaw rate ``wz`` at
  the rear-axle midpoint, and two wheel speeds ``wl``, ``wr``. Forces: motor torque
  ``kt*i`` minus Coulomb friction (tanh-smoothed) and viscous damping on each wheel; rolling
  resistance and band-limited grass drag at each contact; gravity along track
  (``m*g*sin(slope)`` from the rise of the centre of mass per metre travelled, so a caster
  climbing a root costs current too) and across track; the person's grip on a lifted mower;
  an obstacle's one-sided spring-damper (a surface tangent to the hull outline where it
  touches; a collision's truth starts at the first contact, one that never touches has none).
* **Traction**: each wheel is coupled to the body by a friction-limited contact impulse
  (stick when the needed force is below ``mu*N``, slide at ``mu*N`` otherwise), solved with
  two Gauss-Seidel passes per 1/180 s step. A wheel with ``N = 0`` spins free; the rear
  wheels also hold the body laterally up to ``mu*(Nl+Nr)``.
* **Speed loop**: per wheel a PI(D) controller at 18 Hz on the measured (tick-counted) wheel
  speed; its output is the motor current, limited to ``current_limit_a``.
* **Pose**: pitch, roll and height follow the terrain under the four contacts; a lift adds
  its tilt/height about the physically right pivot (:mod:`mowerwatch.sim.events`).
* **IMU** (180 Hz), at ``r = imu_offset_*_m`` from the rear-axle midpoint (body axes): specific
  force ``R^T (a + [0,0,g])`` from the second difference of the IMU's world position
  ``p_axle + R r``, so ``a = a_axle + dw/dt x r + w x (w x r)`` (+9.82 m/s^2 on z at rest,
  REP-145); gyro and orientation are the body's wherever the IMU sits: body angular rate
  from the Euler-angle rates, orientation quaternion (w, x, y, z) of the IMU's own filter
  (small noise, slow yaw drift); bias, white noise and blade-motor vibration.
* **Wheels** (18 Hz): speed from tick counts over the period (hall-sensor quantisation, plus
  small timing jitter while moving); current = the controller's output with sensor noise,
  quantised to ``current_lsb_a``.

The physics loop is plain Python floats (fast for scalars); everything at 180 Hz that does
not feed back (pose, IMU, noise) is vectorised per chunk. Chunks are 10 s; random draws are
made per chunk in a fixed order, so the output does not depend on how it is consumed. Every
random stream is seeded from ``(seed, scenario name, stream)`` (:mod:`mowerwatch.sim.seeding`):
two scenarios run with the same seed do not share noise.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from scipy.signal import lfilter

from mowerwatch.errors import SimulationError
from mowerwatch.geometry import quat_from_rpy
from mowerwatch.signals import (
    G_M_S2,
    F64Array,
    Fault,
    Group,
    GroupChunk,
    I64Array,
)
from mowerwatch.sim.events import SimEvent, active_event, hull_normal, hull_point
from mowerwatch.sim.params import MowerParams
from mowerwatch.sim.scenarios import Plan
from mowerwatch.sim.seeding import rng_for
from mowerwatch.sim.terrain import GrassLoad, Terrain
from mowerwatch.truth import TruthEvent

LOG_EPOCH_NS = 1_700_000_000 * 1_000_000_000
"""Log clock at the start of every simulated run (2023-11-14T22:13:20Z), ns."""

SUBSTEPS = 10
"""Physics steps per control period at the reference rates (180 Hz / 18 Hz)."""

PHYSICS_MIN_HZ = 180.0
"""Least physics step rate, Hz: the contact and hand springs are integrated explicitly, so the
step stays at or below that of the reference mower (1/180 s) whatever the sensor rates."""

CHUNK_PERIODS = 180
"""Control periods per chunk at the reference rate (10 s at 18 Hz)."""

CHUNK_S = 10.0
"""Length of a chunk, s (rounded to whole control periods)."""


def physics_steps(imu_rate_hz: float, control_rate_hz: float) -> tuple[int, int]:
    """(physics steps per control period, physics steps per IMU sample) for the sensor rates.

    The IMU rate must be a whole multiple of the control (wheel) rate; the physics runs at
    the IMU rate times the smallest whole factor that reaches :data:`PHYSICS_MIN_HZ`, and
    the IMU samples every that-many steps (1 at the reference 180/18 Hz: 10 steps per
    period, every step an IMU sample). Raises SimulationError otherwise.

    >>> physics_steps(180.0, 18.0), physics_steps(30.0, 10.0), physics_steps(50.0, 50.0)
    ((10, 1), (18, 6), (4, 4))
    """
    ratio = imu_rate_hz / control_rate_hz
    if not (control_rate_hz > 0 and imu_rate_hz > 0) or abs(ratio - round(ratio)) > 1e-9:
        raise SimulationError(
            f"imu_rate_hz = {imu_rate_hz:g} must be a whole multiple of control_rate_hz = "
            f"{control_rate_hz:g} (the simulator samples the IMU on its physics steps)"
        )
    every = max(1, math.ceil(PHYSICS_MIN_HZ / imu_rate_hz - 1e-9))
    return round(ratio) * every, every


CMD_RATE_HZ = 10.0
"""Rate of the commanded-velocity messages (geometry_msgs/Twist), Hz."""

TRANSPORT_DELAY_NS: dict[Group, int] = {
    Group.IMU: 700_000,
    Group.WHEELS: 1_200_000,
    Group.CMD: 300_000,
}
"""Fixed delay from sample stamp to log (receive) time per group, ns (plus <0.2 ms jitter)."""

STATE_FIELDS: tuple[str, ...] = (
    "x_m",
    "y_m",
    "z_m",
    "imu_x_m",
    "imu_y_m",
    "imu_z_m",
    "yaw_rad",
    "pitch_rad",
    "roll_rad",
    "speed_m_s",
    "lateral_speed_m_s",
    "yaw_rate_rad_s",
    "ground_pitch_rad",
    "ground_roll_rad",
)
"""True states recorded at the IMU times. ``x_m``/``y_m``/``z_m`` are the rear-axle midpoint
(the body reference point, at wheel-centre height); ``imu_*_m`` the IMU's own position (the
same point unless ``imu_offset_*_m`` is set)."""

WHEEL_STATE_FIELDS: tuple[str, ...] = (
    "true_speed_left_rad_s",
    "true_speed_right_rad_s",
    "current_cmd_left_a",
    "current_cmd_right_a",
    "contact_left",
    "contact_right",
    "contact_casters",
    "gravity_load_n",
)
"""True wheel-side states recorded at the wheel times. ``gravity_load_n`` is the thesis's
``A = m g sin(theta)`` in our sign (``-m*g*sin(ground pitch)``, > 0 uphill)."""


@dataclass(frozen=True)
class SimChunk:
    """Ten seconds (or the rest) of a run: samples per group, truth, true states."""

    groups: dict[Group, GroupChunk]
    log_ns: dict[Group, I64Array]
    truth: list[TruthEvent]
    states: dict[str, F64Array]
    """:data:`STATE_FIELDS` at the IMU times."""
    wheel_states: dict[str, F64Array]
    """:data:`WHEEL_STATE_FIELDS` at the wheel times."""


@dataclass
class _Loop:
    """Mutable physics state carried between chunks (plain floats)."""

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0
    v: float = 0.0
    vy: float = 0.0
    wz: float = 0.0
    wl: float = 0.0
    wr: float = 0.0
    ang_l: float = 0.0
    ang_r: float = 0.0
    ticks_l: int = 0
    ticks_r: int = 0
    il: float = 0.0
    ir: float = 0.0
    int_l: float = 0.0
    int_r: float = 0.0
    meas_l: float = 0.0
    meas_r: float = 0.0
    v_sp: float = 0.0
    w_sp: float = 0.0
    hand: dict[float, tuple[float, float, float, float]] = field(default_factory=dict)
    contact: dict[float, tuple[float, float]] = field(default_factory=dict)
    """Per collision (keyed by its planned onset): (time s, closing speed m/s) of the first
    physics step at which the hull touches the obstacle."""


class Simulator:
    """One run of a plan. Iterate :meth:`chunks` once."""

    def __init__(
        self, plan: Plan, params: MowerParams, seed: int, t0_ns: int = LOG_EPOCH_NS
    ) -> None:
        self.plan = plan
        self.p = params
        self.seed = seed
        self.t0_ns = t0_ns
        self.substeps, self.imu_every = physics_steps(params.imu_rate_hz, params.control_rate_hz)
        self.physics_rate_hz = params.control_rate_hz * self.substeps
        self.chunk_periods = max(1, round(CHUNK_S * params.control_rate_hz))
        scenario = plan.scenario
        self.terrain = Terrain(plan.terrain.scaled(params.terrain_scale), seed, scenario)
        # one independent stream per noise source, keyed by (seed, scenario): see seeding.py
        self._rng_imu = rng_for(seed, scenario, "imu")
        self._rng_wheel = rng_for(seed, scenario, "wheel")
        self._rng_grass = rng_for(seed, scenario, "grass")
        self._rng_log = rng_for(seed, scenario, "log")
        rb = rng_for(seed, scenario, "bias")
        ns = params.noise_scale
        self._accel_bias = rb.normal(0.0, params.accel_bias_m_s2 * ns, 3)
        self._gyro_bias = rb.normal(0.0, params.gyro_bias_rad_s * ns, 3)
        self._yaw_drift = float(rb.normal(0.0, params.yaw_drift_rad_s * ns))
        self._grass = GrassLoad(
            params.grass_drag_sigma_n * plan.terrain.scaled(params.terrain_scale).grass_scale,
            params.grass_drag_band_hz,
            params.control_rate_hz,
        )
        self.n_periods = max(1, round(plan.duration_s * params.control_rate_hz))
        self.n_cmd = max(1, math.ceil(plan.duration_s * CMD_RATE_HZ - 1e-9))
        half_tick = math.pi / params.wheel_ticks_per_rev  # start between two hall edges
        self._s = _Loop(yaw=plan.start_yaw_rad, ang_l=half_tick, ang_r=half_tick)
        self._blade_zi = np.zeros(1)
        self._blade_phase = 0.0
        self._prev_pos: F64Array | None = None
        self._prev_ang: F64Array | None = None
        self._att_prev: F64Array | None = None
        self._init_hold()

    # ------------------------------------------------------------------ helpers
    def _init_hold(self) -> None:
        """Pre-load the integrators with the current that holds the mower on its slope."""
        p = self.p
        load = self._ground_loads(self._s.x, self._s.y, self._s.yaw, (1.0, 1.0, 1.0))
        f_gx = load[0]
        i_hold = -f_gx * p.wheel_radius_m / (2.0 * p.torque_constant_nm_a)
        if p.pid_ki_a_rad > 0:
            self._s.int_l = self._s.int_r = i_hold / p.pid_ki_a_rad
        self._s.il = self._s.ir = i_hold

    def _ground_loads(
        self, x: float, y: float, yaw: float, contact: tuple[float, float, float]
    ) -> tuple[float, float, float, float, float, float]:
        """(F_gravity_x N, F_gravity_y N, N_left N, N_right N, N_casters N, cos_slope)."""
        p = self.p
        cy, sy = math.cos(yaw), math.sin(yaw)
        hd = 0.5 * p.track_width_m
        lb, cs, dlt = p.wheelbase_m, p.caster_half_spacing_m, 0.05
        height = self.terrain.height_at
        h = [
            height(x + cy * bx - sy * by, y + sy * bx + cy * by)
            for bx, by in (
                (0.0, hd),
                (0.0, -hd),
                (lb, cs),
                (lb, -cs),
                (dlt, hd),
                (dlt, -hd),
                (lb + dlt, cs),
                (lb + dlt, -cs),
            )
        ]
        wf = p.caster_weight_fraction
        z0 = (1.0 - wf) * 0.5 * (h[0] + h[1]) + wf * 0.5 * (h[2] + h[3])
        z1 = (1.0 - wf) * 0.5 * (h[4] + h[5]) + wf * 0.5 * (h[6] + h[7])
        grad = (z1 - z0) / dlt
        inv = 1.0 / math.sqrt(1.0 + grad * grad)
        sin_s, cos_s = grad * inv, inv
        roll_g = math.atan2(h[0] - h[1], p.track_width_m)
        cl, cr, cc = contact
        mg = p.mass_kg * G_M_S2
        support = (1.0 - wf) * 0.5 * (cl + cr) + wf * cc
        f_gx = -mg * sin_s * support
        f_gy = -mg * math.sin(roll_g) * support
        n_rear = 0.5 * (1.0 - wf) * mg * cos_s
        return f_gx, f_gy, n_rear * cl, n_rear * cr, wf * mg * cos_s * cc, cos_s

    # ------------------------------------------------------------------ run
    def chunks(self) -> Iterator[SimChunk]:
        """Simulate the whole plan, yielding 10 s chunks in time order."""
        k0 = 0
        while k0 < self.n_periods:
            n = min(self.chunk_periods, self.n_periods - k0)
            yield self._chunk(k0, n)
            k0 += n

    def _chunk(self, k0: int, n: int) -> SimChunk:
        phys = self._physics(k0, n)
        imu_t, imu_v, states = self._imu(k0, n, phys)
        wheel_t = self.t0_ns + (np.arange(k0, k0 + n, dtype=np.int64) * 1_000_000_000) // round(
            self.p.control_rate_hz
        )
        wheel_v = np.column_stack([phys["meas_l"], phys["meas_r"], phys["cur_l"], phys["cur_r"]])
        # commanded velocity messages whose stamps fall in this chunk
        t_lo = k0 / self.p.control_rate_hz
        t_hi = (k0 + n) / self.p.control_rate_hz
        m_lo = math.ceil(t_lo * CMD_RATE_HZ - 1e-9)
        m_hi = min(self.n_cmd, math.ceil(t_hi * CMD_RATE_HZ - 1e-9))
        ms = np.arange(m_lo, m_hi, dtype=np.int64)
        cmd_t = self.t0_ns + ms * round(1e9 / CMD_RATE_HZ)
        cmd_rows = [self.plan.cmd_at(m / CMD_RATE_HZ) for m in ms.tolist()]
        cmd_v = np.array(
            [[c.linear_m_s, c.angular_rad_s] for c in cmd_rows], dtype=np.float64
        ).reshape(-1, 2)
        groups = {
            Group.IMU: GroupChunk(Group.IMU, imu_t, imu_v),
            Group.WHEELS: GroupChunk(Group.WHEELS, wheel_t, wheel_v),
            Group.CMD: GroupChunk(Group.CMD, cmd_t, cmd_v),
        }
        log_ns = {
            g: c.t_ns + TRANSPORT_DELAY_NS[g] + self._rng_log.integers(0, 200_000, len(c))
            for g, c in groups.items()
        }
        truth = []
        for ev in self.plan.events:
            if ev.kind == Fault.COLLISION:  # labelled from its first contact, if any
                hit = self._s.contact.get(ev.start_s)
                if hit is not None and t_lo <= hit[0] < t_hi:
                    truth.append(ev.truth(self.t0_ns, start_s=hit[0], size=hit[1]))
            elif t_lo <= ev.start_s < t_hi:
                truth.append(ev.truth(self.t0_ns))
        wheel_states = {
            "true_speed_left_rad_s": phys["wl"],
            "true_speed_right_rad_s": phys["wr"],
            "current_cmd_left_a": phys["il"],
            "current_cmd_right_a": phys["ir"],
            "contact_left": phys["cl"],
            "contact_right": phys["cr"],
            "contact_casters": phys["cc"],
            "gravity_load_n": phys["fgx_thesis"],
        }
        return SimChunk(groups, log_ns, truth, states, wheel_states)

    # ------------------------------------------------------------------ physics (18/180 Hz)
    def _physics(self, k0: int, n: int) -> dict[str, F64Array]:
        p, s, plan = self.p, self._s, self.plan
        rate_c = p.control_rate_hz
        dtc = 1.0 / rate_c
        dt = dtc / self.substeps
        m, inv_m = p.mass_kg, 1.0 / p.mass_kg
        izz = p.yaw_inertia_kg_m2
        r = p.wheel_radius_m
        hd = 0.5 * p.track_width_m
        jw = p.reflected_inertia_kg_m2
        kt, tc, bw, ws = (
            p.torque_constant_nm_a,
            p.coulomb_friction_nm,
            p.viscous_damping_nm_s_rad,
            p.friction_smoothing_rad_s,
        )
        inv_k = 1.0 / (r * r / jw + inv_m + hd * hd / izz)
        r_j, hd_i = r / jw, hd / izz
        crr = p.rolling_resistance_coeff
        grass_mean_each = 0.5 * p.grass_drag_n
        turn_res = p.turn_resistance_nm
        mu0 = p.friction_coefficient
        imax = p.current_limit_a
        kp, ki, kd = p.pid_kp_a_s_rad, p.pid_ki_a_rad, p.pid_kd_a_s2_rad
        acc = p.accel_limit_m_s2 * dtc
        wacc = 2.0 * p.accel_limit_m_s2 / p.track_width_m * dtc
        tick_k = p.wheel_ticks_per_rev / (2.0 * math.pi)
        tick_rad_rate = 2.0 * math.pi / p.wheel_ticks_per_rev * rate_c
        ns = p.noise_scale
        jitter = 0.004 * ns
        cur_sigma = p.current_noise_a * ns
        lsb = p.current_lsb_a

        g_l, g_r = self._grass.draw(self._rng_grass, n)
        grass_l, grass_r = g_l.tolist(), g_r.tolist()
        wnoise = self._rng_wheel.standard_normal((n, 2)).tolist()
        inoise = (self._rng_wheel.standard_normal((n, 2)) * cur_sigma).tolist()

        n_imu = n * self.substeps
        xs = [0.0] * n_imu
        ys = [0.0] * n_imu
        yaws = [0.0] * n_imu
        vs = [0.0] * n_imu
        vys = [0.0] * n_imu
        wzs = [0.0] * n_imu
        out = {
            k: [0.0] * n
            for k in (
                "meas_l",
                "meas_r",
                "cur_l",
                "cur_r",
                "wl",
                "wr",
                "il",
                "ir",
                "cl",
                "cr",
                "cc",
                "fgx_thesis",
            )
        }
        x, y, yaw, v, vy, wz, wl, wr = s.x, s.y, s.yaw, s.v, s.vy, s.wz, s.wl, s.wr
        ang_l, ang_r, il, ir = s.ang_l, s.ang_r, s.il, s.ir
        idx = 0
        for kk in range(n):
            k = k0 + kk
            t = k * dtc
            # ---- wheel measurement at t (ticks counted over the last period)
            tl = math.floor(ang_l * tick_k)
            tr = math.floor(ang_r * tick_k)
            ml = (tl - s.ticks_l) * tick_rad_rate
            mr = (tr - s.ticks_r) * tick_rad_rate
            s.ticks_l, s.ticks_r = tl, tr
            ml += abs(ml) * jitter * wnoise[kk][0]
            mr += abs(mr) * jitter * wnoise[kk][1]
            out["meas_l"][kk] = ml
            out["meas_r"][kk] = mr
            out["cur_l"][kk] = round((il + inoise[kk][0]) / lsb) * lsb
            out["cur_r"][kk] = round((ir + inoise[kk][1]) / lsb) * lsb
            out["wl"][kk] = wl
            out["wr"][kk] = wr
            # ---- command: latest Twist message (10 Hz) at or before t, ramped
            seg = plan.cmd_at(math.floor(t * CMD_RATE_HZ + 1e-9) / CMD_RATE_HZ)
            dv = seg.linear_m_s - s.v_sp
            s.v_sp += acc if dv > acc else (-acc if dv < -acc else dv)
            dw = seg.angular_rad_s - s.w_sp
            s.w_sp += wacc if dw > wacc else (-wacc if dw < -wacc else dw)
            ref_l = (s.v_sp - s.w_sp * hd) / r
            ref_r = (s.v_sp + s.w_sp * hd) / r
            # ---- PI(D) per wheel, conditional integration as anti-windup
            el, er = ref_l - ml, ref_r - mr
            nil = s.int_l + el * dtc
            nir = s.int_r + er * dtc
            ul = kp * el + ki * nil - kd * (ml - s.meas_l) * rate_c
            ur = kp * er + ki * nir - kd * (mr - s.meas_r) * rate_c
            if -imax < ul < imax or (ul >= imax and el < 0) or (ul <= -imax and el > 0):
                s.int_l = nil
            if -imax < ur < imax or (ur >= imax and er < 0) or (ur <= -imax and er > 0):
                s.int_r = nir
            il = imax if ul > imax else (-imax if ul < -imax else ul)
            ir = imax if ur > imax else (-imax if ur < -imax else ur)
            s.meas_l, s.meas_r = ml, mr
            out["il"][kk] = il
            out["ir"][kk] = ir
            # ---- external event at t
            ev = active_event(plan.events, t)
            contact = ev.contact(t) if ev else (1.0, 1.0, 1.0)
            f_gx, f_gy, n_l, n_r, n_c, cos_s = self._ground_loads(x, y, yaw, contact)
            out["cl"][kk], out["cr"][kk], out["cc"][kk] = contact
            out["fgx_thesis"][kk] = -f_gx
            mu_l = mu_r = mu0
            grip = 0.0
            obstacle = False
            hx = hy = hvx = hvy = hyaw = 0.0
            if ev is not None:
                ratio = ev.friction_ratio(t)
                if ev.side in ("", "left") and ev.kind == Fault.WHEEL_SLIP:
                    mu_l = mu0 * ratio
                if ev.side in ("", "right") and ev.kind == Fault.WHEEL_SLIP:
                    mu_r = mu0 * ratio
                grip = ev.grip(t)
                key = ev.start_s
                if (grip > 0.0 or ev.kind == Fault.COLLISION) and key not in s.hand:
                    s.hand[key] = self._anchor(ev, x, y, yaw, v)
                if grip > 0.0:
                    ax0, ay0, ayaw, av0 = s.hand[key]
                    dist, spd = ev.hand_motion(t, av0)
                    hx = ax0 + math.cos(ayaw) * dist
                    hy = ay0 + math.sin(ayaw) * dist
                    hvx, hvy, hyaw = math.cos(ayaw) * spd, math.sin(ayaw) * spd, ayaw
                obstacle = ev.kind == Fault.COLLISION
            grass_fl = grass_mean_each + grass_l[kk]
            grass_fr = grass_mean_each + grass_r[kk]
            res_l0 = crr * n_l + max(0.0, grass_fl) * contact[0]
            res_r0 = crr * n_r + max(0.0, grass_fr) * contact[1]
            res_c0 = crr * n_c
            lim_l = mu_l * n_l * dt
            lim_r = mu_r * n_r * dt
            lim_y = (mu_l * n_l + mu_r * n_r) * dt
            for j in range(self.substeps):
                cyw = math.cos(yaw)
                syw = math.sin(yaw)
                xs[idx] = x
                ys[idx] = y
                yaws[idx] = yaw
                vs[idx] = v
                vys[idx] = vy
                wzs[idx] = wz
                idx += 1
                # wheel torques
                tau_l = kt * il - tc * math.tanh(wl / ws) - bw * wl
                tau_r = kt * ir - tc * math.tanh(wr / ws) - bw * wr
                # resistances at each contact, opposing that contact's motion
                vcl = v - wz * hd
                vcr = v + wz * hd
                rl = res_l0 * math.tanh(vcl * 50.0)
                rr = res_r0 * math.tanh(vcr * 50.0)
                fx = f_gx - rl - rr - res_c0 * math.tanh(v * 50.0)
                fy = f_gy
                mz = (rl - rr) * hd - turn_res * math.tanh(wz * 10.0)
                if grip > 0.0:
                    vxw = v * cyw - vy * syw
                    vyw = v * syw + vy * cyw
                    fwx = grip * (800.0 * (hx + hvx * j * dt - x) + 150.0 * (hvx - vxw))
                    fwy = grip * (800.0 * (hy + hvy * j * dt - y) + 150.0 * (hvy - vyw))
                    fx += cyw * fwx + syw * fwy
                    fy += -syw * fwx + cyw * fwy
                    dyaw = math.remainder(yaw - hyaw, 2.0 * math.pi)
                    mz += grip * (-30.0 * dyaw - 8.0 * wz)
                if obstacle and ev is not None:
                    ofx, ofy, omz = self._obstacle(ev, t + j * dt, x, y, yaw, v, vy, wz)
                    fx += ofx
                    fy += ofy
                    mz += omz
                v += fx * inv_m * dt
                vy += fy * inv_m * dt
                wz += mz / izz * dt
                wl += tau_l / jw * dt
                wr += tau_r / jw * dt
                # friction-limited contact impulses (accumulated, clamped)
                pl = pr = 0.0
                for _ in (0, 1):
                    sl = r * wl - (v - wz * hd)
                    pn = pl + sl * inv_k
                    pn = lim_l if pn > lim_l else (-lim_l if pn < -lim_l else pn)
                    dp = pn - pl
                    pl = pn
                    wl -= dp * r_j
                    v += dp * inv_m
                    wz -= dp * hd_i
                    sr = r * wr - (v + wz * hd)
                    pn = pr + sr * inv_k
                    pn = lim_r if pn > lim_r else (-lim_r if pn < -lim_r else pn)
                    dp = pn - pr
                    pr = pn
                    wr -= dp * r_j
                    v += dp * inv_m
                    wz += dp * hd_i
                py = -vy * m
                py = lim_y if py > lim_y else (-lim_y if py < -lim_y else py)
                vy += py * inv_m
                x += (v * cyw - vy * syw) * cos_s * dt
                y += (v * syw + vy * cyw) * cos_s * dt
                yaw += wz * dt
                ang_l += wl * dt
                ang_r += wr * dt
        s.x, s.y, s.yaw, s.v, s.vy, s.wz, s.wl, s.wr = x, y, yaw, v, vy, wz, wl, wr
        s.ang_l, s.ang_r, s.il, s.ir = ang_l, ang_r, il, ir
        res = {k: np.asarray(val, dtype=np.float64) for k, val in out.items()}
        res.update(
            x=np.asarray(xs),
            y=np.asarray(ys),
            yaw=np.asarray(yaws),
            v=np.asarray(vs),
            vy=np.asarray(vys),
            wz=np.asarray(wzs),
        )
        return res

    def _anchor(
        self, ev: SimEvent, x: float, y: float, yaw: float, v: float
    ) -> tuple[float, float, float, float]:
        """Where the hand (lifts) or the obstacle surface (collisions) starts (world x, y m,
        heading rad) and the mower's forward speed then, m/s."""
        if ev.kind != Fault.COLLISION:
            return x, y, yaw, v
        cbx, cby = hull_point(ev.direction_rad)
        cy, sy = math.cos(yaw), math.sin(yaw)
        return x + cy * cbx - sy * cby, y + sy * cbx + cy * cby, yaw, v

    def _obstacle(
        self,
        ev: SimEvent,
        t: float,
        x: float,
        y: float,
        yaw: float,
        v: float,
        vy: float,
        wz: float,
    ) -> tuple[float, float, float]:
        """Obstacle force (body x N, body y N) and yaw moment (N*m) at time ``t``.

        The obstacle is a flat surface placed at the onset tangent to the hull outline at the
        contact point (:func:`~mowerwatch.sim.events.hull_point`), its normal the hull's
        outward normal there; it moves in along that normal at ``obstacle_speed_m_s`` for
        ``contact_s``. The force is a one-sided spring-damper on how far that hull point has
        passed the surface (20 kN/m, 300 N s/m), applied at the point. The first physics step
        with the point past the surface is the event's first contact (its truth start) and
        the closing speed then its size; a collision that never touches is not labelled.
        """
        tau = t - ev.start_s
        if ev.mode == "standing" and tau > ev.contact_s:
            return 0.0, 0.0, 0.0  # the kick is over, the foot is gone
        ox0, oy0, yaw0, _ = self._s.hand[ev.start_s]
        nbx, nby = hull_normal(ev.direction_rad)
        c0, s0 = math.cos(yaw0), math.sin(yaw0)
        ux, uy = c0 * nbx - s0 * nby, s0 * nbx + c0 * nby
        travel = ev.obstacle_speed_m_s * min(tau, ev.contact_s)
        vo = ev.obstacle_speed_m_s if tau < ev.contact_s else 0.0
        ox, oy = ox0 - ux * travel, oy0 - uy * travel
        cbx, cby = hull_point(ev.direction_rad)
        cy, sy = math.cos(yaw), math.sin(yaw)
        rcx, rcy = cy * cbx - sy * cby, sy * cbx + cy * cby
        pen = (x + rcx - ox) * ux + (y + rcy - oy) * uy
        if pen <= 0.0:
            return 0.0, 0.0, 0.0
        vcx = v * cy - vy * sy - wz * rcy
        vcy = v * sy + vy * cy + wz * rcx
        rate = (vcx + ux * vo) * ux + (vcy + uy * vo) * uy
        if ev.start_s not in self._s.contact:
            self._s.contact[ev.start_s] = (t, rate)
        fmag = 20000.0 * pen + 300.0 * rate
        if fmag <= 0.0:
            return 0.0, 0.0, 0.0
        fwx, fwy = -fmag * ux, -fmag * uy
        fbx, fby = cy * fwx + sy * fwy, -sy * fwx + cy * fwy
        return fbx, fby, cbx * fby - cby * fbx

    # ------------------------------------------------------------------ pose + IMU (vectorised)
    def _imu(
        self, k0: int, n: int, phys: dict[str, F64Array]
    ) -> tuple[I64Array, F64Array, dict[str, F64Array]]:
        p = self.p
        rate = self.physics_rate_hz  # computed on every physics step, then sampled
        dt = 1.0 / rate
        n0 = k0 * self.substeps
        n_imu = n * self.substeps
        idx = np.arange(n0, n0 + n_imu, dtype=np.int64)
        t_ns = self.t0_ns + (idx * 1_000_000_000) // round(rate)
        t_s: F64Array = idx.astype(np.float64) * dt
        x, y, yaw = phys["x"], phys["y"], phys["yaw"]
        cy, sy = np.cos(yaw), np.sin(yaw)
        hd, lb, cs = 0.5 * p.track_width_m, p.wheelbase_m, p.caster_half_spacing_m
        h_l = self.terrain.height_m(x - sy * hd, y + cy * hd)
        h_r = self.terrain.height_m(x + sy * hd, y - cy * hd)
        h_cl = self.terrain.height_m(x + cy * lb - sy * cs, y + sy * lb + cy * cs)
        h_cr = self.terrain.height_m(x + cy * lb + sy * cs, y + sy * lb - cy * cs)
        h_rear = 0.5 * (h_l + h_r)
        ground_pitch = -np.arctan2(0.5 * (h_cl + h_cr) - h_rear, lb)
        ground_roll = np.arctan2(h_l - h_r, p.track_width_m)
        pitch = ground_pitch.copy()
        roll = ground_roll.copy()
        z = h_rear + p.imu_height_above_ground_m
        xw, yw = x.copy(), y.copy()
        t_lo, t_hi = float(t_s[0]), float(t_s[-1])
        for ev in self.plan.events:
            if ev.end_s < t_lo or ev.start_s > t_hi:
                continue
            dp, dr, dz, dxb, dyb = ev.pose_offsets(t_s, lb, hd)
            pitch += dp
            roll += dr
            z = z + dz
            xw += cy * dxb - sy * dyb
            yw += sy * dxb + cy * dyb
        # body-to-world rotation R = Rz(yaw) Ry(pitch) Rx(roll), columns = body axes in world
        phi, th = roll, pitch
        cph, sph, cth, sth = np.cos(phi), np.sin(phi), np.cos(th), np.sin(th)
        cps, sps = cy, sy
        r00, r10, r20 = cps * cth, sps * cth, -sth
        r01 = cps * sth * sph - sps * cph
        r11 = sps * sth * sph + cps * cph
        r21 = cth * sph
        r02 = cps * sth * cph + sps * sph
        r12 = sps * sth * cph - cps * sph
        r22 = cth * cph
        # the IMU is a point of the rigid body: p_imu = p_axle + R r. Its second difference
        # below is then a_axle + dw/dt x r + w x (w x r) (exactly, to the discretisation).
        ox, oy, oz = p.imu_offset_m
        xi = xw + r00 * ox + r01 * oy + r02 * oz
        yi = yw + r10 * ox + r11 * oy + r12 * oz
        zi = z + r20 * ox + r21 * oy + r22 * oz
        pos = np.column_stack([xi, yi, zi])
        ang = np.column_stack([roll, pitch, yaw])
        prev_pos = self._prev_pos if self._prev_pos is not None else np.repeat(pos[:1], 2, axis=0)
        prev_ang = self._prev_ang if self._prev_ang is not None else ang[:1]
        pos_ext = np.vstack([prev_pos, pos])
        ang_ext = np.vstack([prev_ang, ang])
        self._prev_pos = pos[-2:].copy()
        self._prev_ang = ang[-1:].copy()
        acc_w = (pos_ext[2:] - 2.0 * pos_ext[1:-1] + pos_ext[:-2]) / (dt * dt)
        acc_w[:, 2] += G_M_S2
        rates = np.diff(ang_ext, axis=0) / dt  # roll', pitch', yaw'
        ax, ay, az = acc_w[:, 0], acc_w[:, 1], acc_w[:, 2]
        f_b = np.column_stack(
            [
                r00 * ax + r10 * ay + r20 * az,
                r01 * ax + r11 * ay + r21 * az,
                r02 * ax + r12 * ay + r22 * az,
            ]
        )
        dphi, dth, dpsi = rates[:, 0], rates[:, 1], rates[:, 2]
        gyro = np.column_stack(
            [
                dphi - dpsi * sth,
                dth * cph + dpsi * sph * cth,
                -dth * sph + dpsi * cph * cth,
            ]
        )
        # ---- sensor errors
        ns = p.noise_scale
        rng = self._rng_imu
        blade = self._blade_level(t_s)
        freq = p.blade_rpm / 60.0 * blade
        phase = self._blade_phase + np.cumsum(2.0 * np.pi * freq * dt)
        self._blade_phase = float(np.remainder(phase[-1], 2.0 * np.pi))
        amp = blade * blade * ns
        vib_a = p.blade_vibration_m_s2 * amp
        vib_g = p.blade_vibration_gyro_rad_s * amp
        cph_b, sph_b = np.cos(phase), np.sin(phase)
        accel = (
            f_b
            + self._accel_bias
            + rng.standard_normal((n_imu, 3)) * (p.accel_noise_m_s2 * ns)
            + np.column_stack([vib_a * cph_b, vib_a * sph_b, 0.4 * vib_a * np.cos(phase + 0.7)])
        )
        gyro_m = (
            gyro
            + self._gyro_bias
            + rng.standard_normal((n_imu, 3)) * (p.gyro_noise_rad_s * ns)
            + np.column_stack([vib_g * sph_b, vib_g * cph_b, 0.2 * vib_g * sph_b])
        )
        roll_est, pitch_est = self._attitude_filter(accel, gyro_m, roll, pitch)
        o_noise = rng.standard_normal((n_imu, 3)) * (p.orientation_noise_rad * ns)
        quat = quat_from_rpy(
            roll_est + o_noise[:, 0],
            pitch_est + o_noise[:, 1],
            yaw + self._yaw_drift * t_s + o_noise[:, 2],
        )
        values = np.column_stack([accel, gyro_m, quat])
        states = {
            "x_m": xw,
            "y_m": yw,
            "z_m": z,
            "imu_x_m": xi,
            "imu_y_m": yi,
            "imu_z_m": zi,
            "yaw_rad": yaw,
            "pitch_rad": pitch,
            "roll_rad": roll,
            "speed_m_s": phys["v"],
            "lateral_speed_m_s": phys["vy"],
            "yaw_rate_rad_s": phys["wz"],
            "ground_pitch_rad": ground_pitch,
            "ground_roll_rad": ground_roll,
        }
        k = self.imu_every
        if k > 1:  # the IMU samples every k-th physics step (n0 is a multiple of k)
            return t_ns[::k], values[::k], {key: v[::k] for key, v in states.items()}
        return t_ns, values, states

    def _attitude_filter(
        self, accel: F64Array, gyro: F64Array, roll: F64Array, pitch: F64Array
    ) -> tuple[F64Array, F64Array]:
        """The IMU's own roll/pitch estimate (rad): a complementary filter of the measured
        gyro (integrated) and the accelerometer's gravity direction, time constant
        ``attitude_filter_s``. Like a real AHRS it is briefly pulled off by linear
        acceleration (impacts, lifts) and carries the gyro bias times the time constant."""
        p = self.p
        if p.attitude_filter_s <= 0.0:
            return roll, pitch
        dt = 1.0 / self.physics_rate_hz
        alpha = p.attitude_filter_s / (p.attitude_filter_s + dt)
        norm = np.maximum(np.linalg.norm(accel, axis=1), 1e-6)
        pitch_acc = np.arcsin(np.clip(-accel[:, 0] / norm, -1.0, 1.0))  # f_x = -g sin(pitch)
        roll_acc = np.arctan2(accel[:, 1], accel[:, 2])
        gp, gq, gr = gyro[:, 0], gyro[:, 1], gyro[:, 2]
        sr, cr = np.sin(roll), np.cos(roll)
        roll_rate = gp + (gq * sr + gr * cr) * np.tan(pitch)
        pitch_rate = gq * cr - gr * sr
        if self._att_prev is None:
            # the IMU has been running for a while: start at the filter's steady state
            # (gravity direction + time constant x gyro rate offset, from the first 0.5 s)
            head = slice(0, max(1, round(0.5 * self.physics_rate_hz)))
            tau = p.attitude_filter_s
            self._att_prev = np.array(
                [
                    np.median(roll_acc[head]) + tau * np.median(roll_rate[head]),
                    np.median(pitch_acc[head]) + tau * np.median(pitch_rate[head]),
                ]
            )
        out = []
        for col, (rate, meas) in enumerate(((roll_rate, roll_acc), (pitch_rate, pitch_acc))):
            u = alpha * rate * dt + (1.0 - alpha) * meas
            est, _ = lfilter([1.0], [1.0, -alpha], u, zi=[alpha * self._att_prev[col]])
            out.append(np.asarray(est, dtype=np.float64))
        self._att_prev = np.array([out[0][-1], out[1][-1]])
        return out[0], out[1]

    def _blade_level(self, t_s: F64Array) -> F64Array:
        """Blade speed as a fraction of nominal: on while told to move, 1.5 s spin-up/down."""
        plan = self.plan
        starts = np.array([c.t0_s for c in plan.cmd])
        moving = np.array([c.linear_m_s != 0.0 or c.angular_rad_s != 0.0 for c in plan.cmd])
        seg = np.searchsorted(starts, t_s, side="right") - 1
        target = moving[np.clip(seg, 0, len(moving) - 1)].astype(np.float64)
        pole = math.exp(-1.0 / (1.5 * self.physics_rate_hz))
        level, self._blade_zi = lfilter([1.0 - pole], [1.0, -pole], target, zi=self._blade_zi)
        return np.asarray(level, dtype=np.float64)


def quat_to_pitch_roll(quat_wxyz: F64Array) -> tuple[F64Array, F64Array]:
    """(pitch_rad, roll_rad) of (n, 4) quaternions (w, x, y, z); positive pitch = nose down."""
    w, x, y, z = quat_wxyz[:, 0], quat_wxyz[:, 1], quat_wxyz[:, 2], quat_wxyz[:, 3]
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    return pitch, roll
