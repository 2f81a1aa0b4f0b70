"""Physical and sensor parameters of the simulated mower, with calibrated defaults.

Calibration targets (thesis §4.2.1 / §5.1.2, eq. 4.8 and 5.1-5.2): the mean of both motor
currents on flat ground is about ``F = 0.2827 A`` and rises by ``a = 13.1 mA`` per newton of
the along-track gravity load. In this project's sign convention (positive pitch = nose down)
that load is ``A = -m*g*sin(pitch)``: driving uphill (pitch < 0) makes ``A > 0`` and needs
**more** current. The static relation is therefore::

    i_mean = a * (-m*g*sin(pitch)) + F,    a = 1/K = 0.0131 A/N,  F = F0/K = 0.2827 A

Both numbers follow from the drive physics rather than being imposed on the output:

* two wheels each with torque constant ``kt`` (at the wheel, gearbox included) give a drive
  force ``2*kt*i_mean/r``, so ``a = r/(2*kt)`` and ``kt = r/(2*a) = 4.676 N*m/A``;
* on flat ground the force balance is ``2*kt*i/r = 2*(tau_c + b*w)/r + c_rr*m*g + F_grass``,
  and the defaults split ``F0 = F/a = 21.6 N`` into motor friction/damping (4.6 N, the
  free-spin current of a lifted wheel is ``(tau_c + b*w)/kt = 0.060 A``), rolling resistance on
  grass (``c_rr*m*g``) and the mean grass drag.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from mowerwatch.errors import SimulationError
from mowerwatch.signals import G_M_S2, TRACK_WIDTH_M, WHEEL_RADIUS_M

CAL_SLOPE_A_PER_N = 0.0131
"""Thesis eq. 5.1: mean-current rise per newton of along-track gravity load, A/N."""

CAL_FLAT_CURRENT_A = 0.2827
"""Thesis eq. 5.1: mean current on flat ground at 0.3 m/s, A."""

CRUISE_SPEED_M_S = 0.3
"""Commanded forward speed of the thesis mower, m/s (§2.1)."""

MASS_RANGE_KG = (7.7, 14.3)
"""Allowed mower mass, kg: the thesis's 11 kg +-30 % (its own range is 9-13 kg). Over this
range the drive stays inside its current limit on 20 deg slopes (14.3 kg: ~0.95 A of 2.5 A),
the share of grip used on a slope barely changes (gravity and grip both scale with the mass)
and the explicit contact/obstacle integration stays stable (obstacle spring at 7.7 kg:
51 rad/s, 0.28 rad per 1/180 s step). See docs/simulator.md, Mower variants."""

IMU_OFFSET_LIMIT_M = 0.5
"""Largest modelled distance of the IMU from the rear-axle midpoint per axis, m."""


@dataclass(frozen=True)
class MowerParams:
    """Everything the physics and the sensor models need. Units are in the names.

    ``mass_kg`` is the only parameter the thesis leaves open (9-13 kg; modelled here 7.7-14.3
    kg, 11 kg +-30 %); the resistance terms are calibrated at :attr:`calibration_mass_kg` so
    that the flat-ground current matches the thesis there. A heavier mower needs a little more
    current on flat ground (rolling resistance grows with weight) and proportionally more on
    slopes.
    """

    mass_kg: float = 11.0
    calibration_mass_kg: float = 11.0
    yaw_inertia_kg_m2: float = 0.55
    """Yaw moment of inertia about the rear-axle midpoint, kg*m^2."""
    wheel_radius_m: float = WHEEL_RADIUS_M
    track_width_m: float = TRACK_WIDTH_M
    wheelbase_m: float = 0.40
    """Rear axle to caster contact line, m."""
    caster_half_spacing_m: float = 0.15
    caster_weight_fraction: float = 0.30
    """Share of the weight carried by the front casters on level ground."""
    imu_height_above_ground_m: float = WHEEL_RADIUS_M
    """Height of the rear-axle midpoint (the body reference point) above the ground, m: the
    wheel-centre height. The thesis's IMU sits there (Fig. 2.1); see ``imu_offset_*_m``."""
    imu_offset_x_m: float = 0.0
    """IMU position from the rear-axle midpoint along body x (forward, REP-103), m."""
    imu_offset_y_m: float = 0.0
    """IMU position from the rear-axle midpoint along body y (left), m."""
    imu_offset_z_m: float = 0.0
    """IMU position from the rear-axle midpoint along body z (up), m."""

    # --- motor and gearbox, per wheel, referred to the wheel shaft ---
    # the motor constant: torque per ampere at the wheel (gearbox included); the thesis's
    # current-per-newton slope is r/(2 kt), so a different kt changes the calibration
    torque_constant_nm_a: float = WHEEL_RADIUS_M / (2.0 * CAL_SLOPE_A_PER_N)
    coulomb_friction_nm: float = 0.16
    viscous_damping_nm_s_rad: float = 0.05
    friction_smoothing_rad_s: float = 0.05
    """Speed scale of the tanh that smooths Coulomb friction through zero, rad/s."""
    reflected_inertia_kg_m2: float = 0.045
    """Rotor inertia times gear ratio squared plus the wheel itself, kg*m^2."""
    current_limit_a: float = 2.5

    # --- speed loop (per wheel, 18 Hz, output = current command) ---
    control_rate_hz: float = 18.0
    pid_kp_a_s_rad: float = 0.12
    pid_ki_a_rad: float = 0.5
    pid_kd_a_s2_rad: float = 0.0
    accel_limit_m_s2: float = 0.6
    """Ramp limit applied to the commanded wheel-speed set-point, m/s^2."""

    # --- ground contact ---
    friction_coefficient: float = 0.8
    rolling_resistance_coeff: float = 0.10
    grass_drag_mean_n: float = 0.0
    """Mean grass drag; 0 here means "derive it so the flat current matches the thesis"."""
    grass_drag_sigma_n: float = 0.9
    """Standard deviation of the band-limited grass load per wheel, N (before terrain scale)."""
    grass_drag_band_hz: float = 1.5
    """Corner frequency of the grass-load noise, Hz."""
    turn_resistance_nm: float = 2.0
    """Yaw resistance of the casters and tyre scrub while turning, N*m."""

    # --- sensors ---
    imu_rate_hz: float = 180.0
    accel_noise_m_s2: float = 0.03
    accel_bias_m_s2: float = 0.05
    gyro_noise_rad_s: float = 0.002
    gyro_bias_rad_s: float = 0.004
    orientation_noise_rad: float = 0.002
    attitude_filter_s: float = 1.0
    """Time constant of the IMU's own roll/pitch filter (gyro vs gravity), s; 0 = ideal."""
    yaw_drift_rad_s: float = 2e-4
    blade_rpm: float = 2800.0
    blade_vibration_m_s2: float = 0.25
    blade_vibration_gyro_rad_s: float = 0.01
    wheel_ticks_per_rev: int = 2048
    """Encoder resolution: hall/encoder edges per wheel revolution (speed steps of
    2 pi / ticks * 18 Hz rad/s)."""
    wheel_speed_noise_rad_s: float = 0.01
    current_noise_a: float = 0.010
    current_lsb_a: float = 0.002
    noise_scale: float = 1.0
    """Scales every sensor noise, bias and vibration amplitude (0 = ideal sensors)."""
    terrain_scale: float = 1.0
    """Scales grass load and bump heights (0 = billiard table)."""

    def __post_init__(self) -> None:
        lo, hi = MASS_RANGE_KG
        if not lo - 1e-9 <= self.mass_kg <= hi + 1e-9:  # 0.7 * 11 is 7.699999...
            raise SimulationError(f"mass {self.mass_kg} kg outside the modelled {lo}-{hi} kg")
        if self.noise_scale < 0 or self.terrain_scale < 0:
            raise SimulationError("noise_scale and terrain_scale must be >= 0")
        for name in ("imu_offset_x_m", "imu_offset_y_m", "imu_offset_z_m"):
            if abs(getattr(self, name)) > IMU_OFFSET_LIMIT_M:
                raise SimulationError(
                    f"{name} {getattr(self, name)} m outside the modelled +-{IMU_OFFSET_LIMIT_M} m"
                )
        if not isinstance(self.wheel_ticks_per_rev, int) or self.wheel_ticks_per_rev < 1:
            raise SimulationError(
                f"wheel_ticks_per_rev must be a whole number >= 1, got {self.wheel_ticks_per_rev}"
            )
        positive = ("torque_constant_nm_a", "control_rate_hz", "imu_rate_hz", "current_limit_a")
        for name in positive:
            if not getattr(self, name) > 0:
                raise SimulationError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("pid_kp_a_s_rad", "pid_ki_a_rad", "pid_kd_a_s2_rad"):
            if getattr(self, name) < 0:
                raise SimulationError(f"{name} must be >= 0, got {getattr(self, name)}")

    @property
    def imu_offset_m(self) -> tuple[float, float, float]:
        """IMU position from the rear-axle midpoint in body axes (x fwd, y left, z up), m."""
        return self.imu_offset_x_m, self.imu_offset_y_m, self.imu_offset_z_m

    def differences(self) -> dict[str, Any]:
        """The fields that differ from the defaults (name -> value), in field order."""
        base = MowerParams()
        return {
            name: getattr(self, name)
            for name in self.__dataclass_fields__
            if getattr(self, name) != getattr(base, name)
        }

    @property
    def free_spin_torque_nm(self) -> float:
        """Motor friction + damping torque at cruise wheel speed, N*m."""
        w = CRUISE_SPEED_M_S / self.wheel_radius_m
        return self.coulomb_friction_nm + self.viscous_damping_nm_s_rad * w

    @property
    def grass_drag_n(self) -> float:
        """Mean grass drag on the whole mower, N (derived from the thesis F when 0)."""
        if self.grass_drag_mean_n > 0:
            return self.grass_drag_mean_n
        f0_n = CAL_FLAT_CURRENT_A / CAL_SLOPE_A_PER_N
        motor_n = 2.0 * self.free_spin_torque_nm / self.wheel_radius_m
        roll_n = self.rolling_resistance_coeff * self.calibration_mass_kg * G_M_S2
        return max(0.0, f0_n - motor_n - roll_n)

    def with_overrides(self, **overrides: Any) -> MowerParams:
        """A copy with some fields replaced; raises SimulationError on unknown names."""
        names = set(self.__dataclass_fields__)
        bad = sorted(set(overrides) - names)
        if bad:
            known = ", ".join(sorted(names))
            raise SimulationError(
                f"unknown simulator parameter(s) {', '.join(bad)}; known: {known}"
            )
        return replace(self, **overrides)


def coerce_overrides(raw: Mapping[str, Any], source: str) -> dict[str, Any]:
    """Check and convert ``{field: value}`` overrides of :class:`MowerParams` read from a
    file or the command line (``source`` names it in errors): unknown names and values of the
    wrong type raise SimulationError with one line. Integers are accepted for float fields;
    numeric strings (``--param mass_kg=12``) are converted."""
    fields = MowerParams.__dataclass_fields__
    bad = sorted(set(raw) - set(fields))
    if bad:
        raise SimulationError(
            f"{source}: unknown simulator parameter(s) {', '.join(bad)} "
            f"(known: {', '.join(fields)})"
        )
    out: dict[str, Any] = {}
    for name, value in raw.items():
        want = type(getattr(MowerParams(), name))
        try:
            if isinstance(value, bool):
                raise TypeError
            if want is int:
                number = float(value) if isinstance(value, str) else value
                if not isinstance(number, (int, float)) or number != int(number):
                    raise TypeError
                out[name] = int(number)
            else:
                if not isinstance(value, (int, float, str)):
                    raise TypeError
                out[name] = float(value)
        except (TypeError, ValueError):
            kind = "a whole number" if want is int else "a number"
            raise SimulationError(f"{source}: {name} must be {kind}, got {value!r}") from None
        if not math.isfinite(out[name]):
            raise SimulationError(f"{source}: {name} must be finite, got {value!r}")
    return out


def parse_param_assignments(items: Sequence[str]) -> dict[str, Any]:
    """``["mass_kg=12.5", "imu_offset_x_m=0.1"]`` -> checked overrides (``--param``)."""
    raw: dict[str, str] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise SimulationError(f"--param {item!r}: expected NAME=VALUE, e.g. mass_kg=12.5")
        raw[name.strip()] = value.strip()
    return coerce_overrides(raw, "--param")


def load_variant(path: Path) -> dict[str, Any]:
    """Read a mower variant file: a TOML table ``[sim]`` of :class:`MowerParams` overrides,
    e.g. ``[sim]\nmass_kg = 14.3\nimu_offset_x_m = 0.10``; returns the checked overrides.
    Raises SimulationError (one line) for a missing/unreadable file, bad TOML, a missing
    ``[sim]`` table, other tables, unknown names or bad values."""
    try:
        doc = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as err:
        raise SimulationError(f"cannot read mower variant {path}: {err.strerror or err}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise SimulationError(f"{path}: not valid TOML: {err}") from None
    extra = sorted(set(doc) - {"sim"})
    if extra:
        raise SimulationError(f"{path}: unknown table(s) or key(s) {', '.join(extra)}; use [sim]")
    table = doc.get("sim")
    if not isinstance(table, dict):
        raise SimulationError(f"{path}: no [sim] table of simulator parameters")
    overrides = coerce_overrides(table, str(path))
    try:
        MowerParams().with_overrides(**overrides)  # range checks now, with the file's name
    except SimulationError as err:
        raise SimulationError(f"{path}: {err}") from None
    return overrides


def gravity_load_n(p: MowerParams, pitch_rad: float) -> float:
    """Thesis ``A = m g sin(theta)`` in our sign: ``-m*g*sin(pitch)`` (uphill > 0), N."""
    return -p.mass_kg * G_M_S2 * math.sin(pitch_rad)
