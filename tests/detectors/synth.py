"""A small synthetic mower log for detector unit tests (not the project simulator).

IMU at 180 Hz (specific force, rates, quaternion from roll/pitch), wheels at 18 Hz on every
10th IMU stamp (so the CMD < WHEELS < IMU tie rule is exercised), commands at 10 Hz. While
driving straight the pitch follows a sinusoidal lawn along the distance driven and the mean
current is exactly the thesis model ``a * (-m g sin(pitch)) + F`` plus white noise.

Faults (``fault=``) start at ``fault_t_s`` and last ``fault_len_s``:

* ``lift_front`` / ``lift_back`` / ``lift_side``: the body tilts by ``fault_deg`` (nose up,
  nose down, roll) over 0.3 s and back at the end; while driving, lifting the drive wheels
  (back, side) drops the current to free-spin, lifting the front leaves it at the flat value;
* ``lift_whole``: vertical specific-force pulses (+2 m/s^2 up, -2 m/s^2 down, 0.25 s) and,
  while driving, free-spin current;
* ``collision``: a horizontal specific-force spike and, while driving, stall current;
* ``push``: wheels turn at 1 rad/s while standing (pushed).

Two generators, one argument order ``(duration_s, seed, *, ...)``:

* :func:`make_log`: the log above (thesis static current model, faults by ``fault=``);
  returns the chunks and a :class:`SynthTruth`.
* :func:`make_arx_log`: a log that is kinematically exact for the IMU (specific force built
  from a known body velocity and attitude, REP-145) and whose mean current follows a known
  ARX model of ``u1 = m g sin(theta_up)`` (:class:`ArxTruth`, mass :data:`MASS_KG`). It
  stands still for ``stand_s``, then drives straight at 0.3 m/s over gently rolling ground;
  an optional fault (``lift_back``, ``lift_side``, ``lift_whole``) starts at ``fault_t_s``
  and lasts ``fault_s``. Returns a :class:`SynthLog` (chunks and the fault's true start and
  end, ns). Used by the odometry, ARX and frequency tests.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.signal import lfilter

from mowerwatch.detectors.base import DetectorOutput
from mowerwatch.engine.batching import make_chunk
from mowerwatch.geometry import quat_from_rpy
from mowerwatch.signals import G_M_S2, WHEEL_RADIUS_M, F64Array, Group, GroupChunk

IMU_HZ = 180
WHEEL_EVERY = 10  # wheels on every 10th IMU sample -> 18 Hz
CMD_HZ = 10
NS = 1_000_000_000

ARX_IMU_HZ = 180.0
ARX_WHEEL_HZ = 18.0
ARX_CMD_HZ = 10.0
MASS_KG = 10.0
"""Mass of the :func:`make_arx_log` mower, kg."""


@dataclass(frozen=True)
class SynthTruth:
    """What the generator used."""

    a_a_per_n: float
    f_a: float
    mass_kg: float
    current_sigma_a: float
    fault: str
    fault_t_s: float
    fault_len_s: float


def _ramp(t: np.ndarray, t0: float, t1: float, rise: float) -> np.ndarray:
    """0 before t0, up to 1 over ``rise`` s, 1 until t1, down to 0 over ``rise`` s."""
    up = np.clip((t - t0) / rise, 0.0, 1.0)
    down = np.clip((t1 - t) / rise, 0.0, 1.0)
    return np.minimum(up, down)


def make_log(
    duration_s: float = 40.0,
    seed: int = 0,
    *,
    drive: tuple[tuple[float, float], ...] = ((6.0, 26.0),),
    fault: str = "",
    fault_t_s: float = 0.0,
    fault_len_s: float = 2.0,
    fault_deg: float = 10.0,
    a_a_per_n: float = 0.0131,
    f_a: float = 0.2827,
    mass_kg: float = 11.0,
    slope_deg: float = 4.0,
    lawn_wavelength_m: float = 20.0,
    current_sigma_a: float = 0.02,
    speed_m_s: float = 0.3,
    with_cmd: bool = True,
) -> tuple[dict[Group, GroupChunk], SynthTruth]:
    """A whole log as group chunks plus its truth."""
    rng = np.random.default_rng(seed)
    n = int(duration_s * IMU_HZ)
    k = np.arange(n)
    t_ns = (k * NS) // IMU_HZ
    t = t_ns / NS
    driving = np.zeros(n, dtype=bool)
    for t0, t1 in drive:
        driving |= (t >= t0) & (t < t1)
    dist = np.cumsum(np.where(driving, speed_m_s / IMU_HZ, 0.0))
    pitch = np.radians(slope_deg) * np.sin(2 * np.pi * dist / lawn_wavelength_m)
    roll = np.zeros(n)
    extra_acc = np.zeros((n, 3))
    wheel_extra = np.zeros(n)
    mode = np.zeros(n)  # 0 normal, 1 free-spin current, 2 stall current, 3 flat current
    if fault:
        ramp = _ramp(t, fault_t_s, fault_t_s + fault_len_s, 0.3)
        on = (t >= fault_t_s) & (t < fault_t_s + fault_len_s)
        tilt = np.radians(fault_deg) * ramp
        if fault == "lift_front":
            pitch = pitch - tilt
            mode[on] = 3
        elif fault == "lift_back":
            pitch = pitch + tilt
            mode[on] = 1
        elif fault == "lift_side":
            roll = roll + tilt
            mode[on] = 1
        elif fault == "lift_whole":
            up = (t >= fault_t_s) & (t < fault_t_s + 0.25)
            down = (t >= fault_t_s + fault_len_s - 0.25) & (t < fault_t_s + fault_len_s)
            extra_acc[up, 2] = 2.0
            extra_acc[down, 2] = -2.0
            mode[on] = 1
        elif fault == "collision":
            spike = (t >= fault_t_s) & (t < fault_t_s + 0.15)
            extra_acc[spike, 0] = -4.0
            mode[on] = 2
        elif fault == "push":
            wheel_extra[on] = 1.0
            extra_acc[(t >= fault_t_s) & (t < fault_t_s + 0.2), 0] = 0.5
        else:
            raise ValueError(f"unknown synthetic fault {fault!r}")

    f_body = np.column_stack(
        (
            -G_M_S2 * np.sin(pitch),
            G_M_S2 * np.sin(roll) * np.cos(pitch),
            G_M_S2 * np.cos(roll) * np.cos(pitch),
        )
    )
    acc = f_body + extra_acc + rng.normal(0.0, 0.03, (n, 3)) + np.array([0.02, -0.03, 0.05])
    rates = np.column_stack((np.gradient(roll, t), np.gradient(pitch, t), np.zeros(n)))
    gyro = rates + rng.normal(0.0, 0.002, (n, 3)) + np.array([0.003, -0.002, 0.004])
    q_noisy = quat_from_rpy(
        roll + rng.normal(0.0, 0.002, n), pitch + rng.normal(0.0, 0.002, n), np.zeros(n)
    )
    imu = make_chunk(
        Group.IMU,
        t_ns,
        {
            "accel_x_m_s2": acc[:, 0],
            "accel_y_m_s2": acc[:, 1],
            "accel_z_m_s2": acc[:, 2],
            "gyro_x_rad_s": gyro[:, 0],
            "gyro_y_rad_s": gyro[:, 1],
            "gyro_z_rad_s": gyro[:, 2],
            "quat_w": q_noisy[:, 0],
            "quat_x": q_noisy[:, 1],
            "quat_y": q_noisy[:, 2],
            "quat_z": q_noisy[:, 3],
        },
    )

    w = k[::WHEEL_EVERY]
    m = w.shape[0]
    drv = driving[w]
    load = -mass_kg * G_M_S2 * np.sin(pitch[w])
    flat = a_a_per_n * 0.0 + f_a
    mean_i = np.where(drv, a_a_per_n * load + f_a, 0.0)
    mean_i = np.where(drv & (mode[w] == 1), 0.06, mean_i)
    mean_i = np.where(drv & (mode[w] == 2), 0.9, mean_i)
    mean_i = np.where(drv & (mode[w] == 3), flat, mean_i)
    noise = rng.normal(0.0, current_sigma_a, (m, 2))
    i_l = mean_i + noise[:, 0]
    i_r = mean_i + noise[:, 1]
    spd = np.where(drv, speed_m_s / WHEEL_RADIUS_M, 0.0) + wheel_extra[w]
    spd_noise = np.where(drv[:, None], rng.normal(0.0, 0.01, (m, 2)), 0.0)
    wheels = make_chunk(
        Group.WHEELS,
        t_ns[w],
        {
            "speed_left_rad_s": spd + spd_noise[:, 0],
            "speed_right_rad_s": spd + spd_noise[:, 1],
            "current_left_a": i_l,
            "current_right_a": i_r,
        },
    )
    out = {Group.IMU: imu, Group.WHEELS: wheels}
    if with_cmd:
        c_ns = np.arange(int(duration_s * CMD_HZ)) * (NS // CMD_HZ)
        ct = c_ns / NS
        c_drive = np.zeros(c_ns.shape[0], dtype=bool)
        for t0, t1 in drive:
            c_drive |= (ct >= t0) & (ct < t1)
        out[Group.CMD] = make_chunk(
            Group.CMD,
            c_ns,
            {
                "linear_m_s": np.where(c_drive, speed_m_s, 0.0),
                "angular_rad_s": np.zeros(c_ns.shape[0]),
            },
        )
    truth = SynthTruth(a_a_per_n, f_a, mass_kg, current_sigma_a, fault, fault_t_s, fault_len_s)
    return out, truth


# ------------------------------------------------- standing, then straight driving (ARX)


@dataclass(frozen=True)
class ArxTruth:
    """A known ARX model ``A(q) i = B(q) u1(k - nk) + c + e`` of the mean current, A."""

    a: tuple[float, ...] = (-0.5, 0.1)
    b: tuple[float, ...] = (0.006, 0.004)
    nk: int = 1
    c_a: float = 0.15
    noise_a: float = 0.01


@dataclass(frozen=True)
class SynthLog:
    """One synthetic log."""

    chunks: dict[Group, GroupChunk]
    fault_start_ns: int | None
    fault_end_ns: int | None


def _smooth_step(t: F64Array, t0: float, rise_s: float) -> F64Array:
    x = np.clip((t - t0) / rise_s, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _window(t: F64Array, t0: float, t1: float, rise_s: float) -> F64Array:
    return _smooth_step(t, t0, rise_s) - _smooth_step(t, t1, rise_s)


def make_arx_log(
    duration_s: float = 40.0,
    seed: int = 0,
    *,
    stand_s: float = 4.0,
    fault: str | None = None,
    fault_t_s: float = 25.0,
    fault_s: float = 3.0,
    arx: ArxTruth | None = None,
    hill_amp_deg: float = 4.0,
    ground_a: float = 0.03,
    pitch_bump_deg: float = 1.0,
    t0_ns: int = 1_000_000_000,
) -> SynthLog:
    """A seeded log: standing ``stand_s``, then driving straight at 0.3 m/s."""
    rng = np.random.default_rng(seed)
    arx = arx or ArxTruth()
    t_imu = np.arange(0.0, duration_s, 1.0 / ARX_IMU_HZ)
    drive = _smooth_step(t_imu, stand_s, 0.5)
    lifted = (
        np.zeros_like(t_imu)
        if fault is None
        else _window(t_imu, fault_t_s, fault_t_s + fault_s, 0.4)
    )
    # attitude: rolling ground (pitch), plus the fault's tilt
    phase = rng.uniform(0, 2 * np.pi)
    ground_pitch = np.deg2rad(hill_amp_deg) * np.sin(2 * np.pi * t_imu / 17.0 + phase)
    bumps = lfilter([0.02], [1.0, -0.98], rng.standard_normal(t_imu.size))
    ground_pitch += np.deg2rad(pitch_bump_deg) * bumps / max(float(np.std(bumps)), 1e-12)
    ground_pitch *= _smooth_step(t_imu, stand_s, 2.0)
    pitch = ground_pitch.copy()
    roll = np.zeros_like(t_imu)
    lift_z = np.zeros_like(t_imu)
    if fault == "lift_back":
        pitch = ground_pitch + np.deg2rad(10.0) * lifted
        lift_z = 0.10 * lifted
    elif fault == "lift_side":
        roll = np.deg2rad(10.0) * lifted
        lift_z = 0.04 * lifted
    elif fault == "lift_whole":
        lift_z = 0.15 * lifted
    held = lifted if fault is not None else np.zeros_like(t_imu)
    vx = 0.3 * drive * (1.0 - held)
    vz = np.gradient(lift_z, t_imu)
    v_body = np.column_stack((vx, np.zeros_like(vx), vz))
    omega = np.column_stack(
        (np.gradient(roll, t_imu), np.gradient(pitch, t_imu), np.zeros_like(vx))
    )
    a_body = np.gradient(v_body, t_imu, axis=0) + np.cross(omega, v_body)
    quat = quat_from_rpy(roll, pitch, np.zeros_like(roll))
    up = np.column_stack(
        (-np.sin(pitch), np.sin(roll) * np.cos(pitch), np.cos(roll) * np.cos(pitch))
    )
    vib = 0.15 + 0.25 * drive * (1.0 - 0.8 * held)
    accel = a_body + G_M_S2 * up + vib[:, None] * rng.standard_normal((t_imu.size, 3))
    accel += np.array([0.03, -0.02, 0.05])  # accelerometer bias
    gyro = omega + 0.005 * rng.standard_normal((t_imu.size, 3))

    def to_ns(t_s: F64Array) -> npt.NDArray[np.int64]:
        return (t0_ns + np.round(t_s * 1e9)).astype(np.int64)

    imu = make_chunk(
        Group.IMU,
        to_ns(t_imu),
        {
            "accel_x_m_s2": accel[:, 0],
            "accel_y_m_s2": accel[:, 1],
            "accel_z_m_s2": accel[:, 2],
            "gyro_x_rad_s": gyro[:, 0],
            "gyro_y_rad_s": gyro[:, 1],
            "gyro_z_rad_s": gyro[:, 2],
            "quat_w": quat[:, 0],
            "quat_x": quat[:, 1],
            "quat_y": quat[:, 2],
            "quat_z": quat[:, 3],
        },
    )
    # wheels at 18 Hz: the PID holds the commanded speed, lifted or not
    t_w = np.arange(0.5 / ARX_IMU_HZ, duration_s, 1.0 / ARX_WHEEL_HZ)
    drive_w = _smooth_step(t_w, stand_s, 0.5)
    w_cmd = 0.3 * drive_w / WHEEL_RADIUS_M
    speeds = w_cmd[:, None] + 0.03 * rng.standard_normal((t_w.size, 2))
    pitch_w = np.interp(t_w, t_imu, ground_pitch)
    u1 = -MASS_KG * G_M_S2 * np.sin(pitch_w)
    e = arx.noise_a * rng.standard_normal(t_w.size)
    u_del = np.concatenate((np.zeros(arx.nk), u1[: t_w.size - arx.nk]))
    num = np.asarray(arx.b)
    den = np.concatenate(([1.0], arx.a))
    c_ss = arx.c_a  # constant input enters like noise: i = (B u + c + e) / A
    mean_i = lfilter(num, den, u_del) + lfilter([1.0], den, c_ss + e)
    mean_i *= drive_w  # standing: no current
    ground = ground_a * lfilter([1.0], [1.0, 0.3], rng.standard_normal((t_w.size, 2)), axis=0)
    cur = mean_i[:, None] + ground * drive_w[:, None]
    lift_w = np.zeros(t_w.size) if fault is None else np.interp(t_w, t_imu, lifted)
    off = {"lift_back": (1, 1), "lift_whole": (1, 1), "lift_side": (1, 0)}.get(fault or "", (0, 0))
    free_a = 0.05 + 0.002 * rng.standard_normal((t_w.size, 2))
    for j in range(2):
        if off[j]:
            cur[:, j] = (1 - lift_w) * cur[:, j] + lift_w * free_a[:, j] * drive_w
    wheels = make_chunk(
        Group.WHEELS,
        to_ns(t_w),
        {
            "speed_left_rad_s": speeds[:, 0],
            "speed_right_rad_s": speeds[:, 1],
            "current_left_a": cur[:, 0],
            "current_right_a": cur[:, 1],
        },
    )
    t_c = np.arange(0.0, duration_s, 1.0 / ARX_CMD_HZ)
    lin = np.where(t_c >= stand_s, 0.3, 0.0)
    cmd = make_chunk(Group.CMD, to_ns(t_c), {"linear_m_s": lin, "angular_rad_s": 0.0 * lin})
    chunks = {Group.IMU: imu, Group.WHEELS: wheels, Group.CMD: cmd}
    if fault is None:
        return SynthLog(chunks, None, None)
    return SynthLog(
        chunks, int(to_ns(np.array([fault_t_s]))[0]), int(to_ns(np.array([fault_t_s + fault_s]))[0])
    )


def first_alarm_s(out: DetectorOutput, t0_ns: int) -> float | None:
    """Seconds from ``t0_ns`` to the first alarm, or None."""
    idx = np.flatnonzero(out.alarm)
    return None if idx.size == 0 else float(out.t_ns[idx[0]] - t0_ns) / 1e9
