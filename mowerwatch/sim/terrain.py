"""The lawn: a smooth hill field, discrete roots and tussocks, and the grass load.

Height is a function of world position ``(X, Y)`` (ENU, metres), evaluated vectorised:

* **Hills**: a sum of plane waves ``A_k cos(kx X + ky Y + phi_k)``. The amplitudes are chosen
  so that the steepest possible gradient is ``tan(slope_max_deg)``; driving a straight line
  across the field gives slowly changing pitch (along-track slope) and roll (cross slope).
* **Roots and tussocks**: the plane is cut into 1 m cells; a hash of ``(seed, scenario, cell)``
  decides whether a cell holds a bump, its kind, size and position (always well inside the
  cell, so a point only needs its own cell). Tussocks are round raised-cosine humps; roots
  are ridges (raised-cosine across, tapered along) at a random angle. The casters meet a bump before
  the rear wheels, so the body first pitches nose up and then nose down (thesis §3.2.1: a
  bump looks like a front lift).

The grass load (extra rolling drag per wheel, band-limited noise) is made by
:class:`GrassLoad`, whose filter state carries over between chunks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from mowerwatch.errors import SimulationError
from mowerwatch.signals import F64Array
from mowerwatch.sim.seeding import rng_for

CELL_M = 1.0
"""Side of a bump cell, m."""

ROOT_HALF_WIDTH_M = 0.08
"""Half-width of a root ridge, m (wide enough to stand for the wheel's envelope)."""

ROOT_HALF_LENGTH_M = 0.3
"""Half-length of a root ridge, m."""

_MASK64 = np.uint64(0xFFFFFFFFFFFFFFFF)


@dataclass(frozen=True)
class TerrainSpec:
    """How hilly and bumpy the lawn is.

    ``slope_max_deg``: steepest slope of the hill field, degrees. ``hill_wavelength_m``:
    typical hill wavelength, m. ``bump_density``: probability that a 1 m^2 cell holds a root or
    tussock. ``bump_height_m``: largest bump height, m. ``grass_scale``: multiplies the grass
    load's fluctuation (rough, uneven grass > 1).
    """

    slope_max_deg: float = 3.0
    hill_wavelength_m: float = 40.0
    bump_density: float = 0.05
    bump_height_m: float = 0.03
    grass_scale: float = 1.0
    fixed_slope_deg: float = 0.0
    """A constant slope added along world +X (climbing when heading east), degrees."""

    def scaled(self, terrain_scale: float) -> TerrainSpec:
        """Bumps and grass fluctuation multiplied by ``terrain_scale`` (hills unchanged)."""
        return TerrainSpec(
            self.slope_max_deg,
            self.hill_wavelength_m,
            self.bump_density if terrain_scale > 0 else 0.0,
            self.bump_height_m * terrain_scale,
            self.grass_scale * terrain_scale,
            self.fixed_slope_deg,
        )


TERRAINS: dict[str, TerrainSpec] = {
    "flat": TerrainSpec(slope_max_deg=0.5, bump_density=0.0, bump_height_m=0.0),
    "gentle": TerrainSpec(slope_max_deg=6.0, bump_density=0.04, bump_height_m=0.03),
    "slopes": TerrainSpec(slope_max_deg=20.0, hill_wavelength_m=45.0, bump_density=0.02),
    "rough": TerrainSpec(slope_max_deg=5.0, bump_density=0.35, bump_height_m=0.06, grass_scale=1.8),
    "mixed": TerrainSpec(
        slope_max_deg=15.0, bump_density=0.12, bump_height_m=0.05, grass_scale=1.3
    ),
    "bumpy": TerrainSpec(slope_max_deg=3.0, bump_density=0.6, bump_height_m=0.04, grass_scale=1.2),
    "steep_rough": TerrainSpec(
        slope_max_deg=20.0,
        hill_wavelength_m=35.0,
        bump_density=0.25,
        bump_height_m=0.05,
        grass_scale=1.6,
    ),
}
"""Named terrain presets (``--terrain``)."""


def terrain_spec(name: str) -> TerrainSpec:
    """A preset by name; raises SimulationError listing the known ones."""
    try:
        return TERRAINS[name]
    except KeyError:
        raise SimulationError(
            f"unknown terrain {name!r}; known: {', '.join(sorted(TERRAINS))}"
        ) from None


def _splitmix(x: np.ndarray) -> np.ndarray:
    """splitmix64 finaliser on uint64 arrays (wrapping arithmetic)."""
    with np.errstate(over="ignore"):
        z = (x + np.uint64(0x9E3779B97F4A7C15)) & _MASK64
        z = ((z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)) & _MASK64
        z = ((z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)) & _MASK64
        return z ^ (z >> np.uint64(31))


def _unit(h: np.ndarray) -> F64Array:
    """Map uint64 hashes to floats in [0, 1)."""
    return (h >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)


class Terrain:
    """Ground height of one lawn, deterministic in ``(seed, scenario)`` (the scenario name
    only keys the random stream, see :mod:`mowerwatch.sim.seeding`)."""

    def __init__(self, spec: TerrainSpec, seed: int, scenario: str = "") -> None:
        self.spec = spec
        rng = rng_for(seed, scenario, "terrain")
        n_waves = 3
        lam = spec.hill_wavelength_m * np.array([1.0, 0.63, 1.55])
        direction = rng.uniform(0.0, 2.0 * np.pi, n_waves)
        weights = rng.uniform(0.6, 1.0, n_waves)
        k = 2.0 * np.pi / lam
        # steepest gradient = sum(A_k * k_k) = tan(slope_max)
        grad_max = math.tan(math.radians(spec.slope_max_deg))
        amp = weights / np.sum(weights * k) * grad_max
        self._kx: F64Array = k * np.cos(direction)
        self._ky: F64Array = k * np.sin(direction)
        self._amp: F64Array = amp
        self._phase: F64Array = rng.uniform(0.0, 2.0 * np.pi, n_waves)
        self._fixed_grad = math.tan(math.radians(spec.fixed_slope_deg))
        self._seed_u64 = np.uint64(int(rng.integers(0, 2**63)))
        self._waves = list(
            zip(
                self._kx.tolist(),
                self._ky.tolist(),
                self._amp.tolist(),
                self._phase.tolist(),
                strict=True,
            )
        )
        self._cells: dict[tuple[int, int], tuple[float, ...] | None] = {}

    def height_at(self, x_m: float, y_m: float) -> float:
        """Ground height at one point, m: the scalar twin of :meth:`height_m` (same value to
        rounding), fast in a Python loop (bump parameters are cached per cell)."""
        h = self._fixed_grad * x_m
        for kx, ky, a, ph in self._waves:
            h += a * math.cos(kx * x_m + ky * y_m + ph)
        if self.spec.bump_density > 0.0 and self.spec.bump_height_m > 0.0:
            key = (math.floor(x_m / CELL_M), math.floor(y_m / CELL_M))
            if key not in self._cells:
                if len(self._cells) > 50_000:
                    self._cells.clear()
                self._cells[key] = self._cell_params(*key)
            cell = self._cells[key]
            if cell is not None:
                h += _bump_shape(x_m, y_m, cell)
        return h

    def _cell_params(self, ix: int, iy: int) -> tuple[float, ...] | None:
        """(is_root, cx, cy, height, radius, cos_a, sin_a) of a cell's bump, or None."""
        p = self._hash_params(np.array([float(ix)]), np.array([float(iy)]))
        if not p["present"][0]:
            return None
        return (
            float(p["is_root"][0]),
            float(p["cx"][0]),
            float(p["cy"][0]),
            float(p["height"][0]),
            float(p["radius"][0]),
            float(p["cos_a"][0]),
            float(p["sin_a"][0]),
        )

    def _hash_params(self, ix: F64Array, iy: F64Array) -> dict[str, np.ndarray]:
        """Bump parameters of cells (vectorised), from the cell hash."""
        key = (ix.astype(np.int64).astype(np.uint64) * np.uint64(0x1F1F1F1F)) ^ (
            iy.astype(np.int64).astype(np.uint64) + self._seed_u64
        )
        h0 = _splitmix(key)
        h1 = _splitmix(h0)
        h2 = _splitmix(h1)
        h3 = _splitmix(h2)
        h4 = _splitmix(h3)
        alpha = np.pi * _unit(_splitmix(h3 ^ h4))
        return {
            "present": _unit(h0) < self.spec.bump_density,
            "is_root": _unit(h1) < 0.5,
            "cx": (ix + 0.35 + 0.3 * _unit(h2)) * CELL_M,
            "cy": (iy + 0.35 + 0.3 * _unit(h3)) * CELL_M,
            "height": self.spec.bump_height_m * (0.4 + 0.6 * _unit(h4)),
            "radius": 0.12 + 0.13 * _unit(_splitmix(h4)),
            "cos_a": np.cos(alpha),
            "sin_a": np.sin(alpha),
        }

    def height_m(self, x_m: F64Array, y_m: F64Array) -> F64Array:
        """Ground height at world points, m (arrays of equal shape)."""
        x = np.asarray(x_m, dtype=np.float64)
        y = np.asarray(y_m, dtype=np.float64)
        h = self._fixed_grad * x
        for kx, ky, a, ph in zip(self._kx, self._ky, self._amp, self._phase, strict=True):
            h = h + a * np.cos(kx * x + ky * y + ph)
        if self.spec.bump_density > 0.0 and self.spec.bump_height_m > 0.0:
            h = h + self._bumps_m(x, y)
        return np.asarray(h, dtype=np.float64)

    def _bumps_m(self, x: F64Array, y: F64Array) -> F64Array:
        p = self._hash_params(np.floor(x / CELL_M), np.floor(y / CELL_M))
        dx = x - p["cx"]
        dy = y - p["cy"]
        # tussock: round hump, radius 0.12-0.25 m
        rho = np.hypot(dx, dy)
        radius = p["radius"]
        tussock = np.where(rho < radius, 0.5 * (1.0 + np.cos(np.pi * rho / radius)), 0.0)
        # root: ridge through the centre, half-width ROOT_HALF_WIDTH_M, tapered along its length
        along = dx * p["cos_a"] + dy * p["sin_a"]
        across = -dx * p["sin_a"] + dy * p["cos_a"]
        prof = np.where(
            np.abs(across) < ROOT_HALF_WIDTH_M,
            0.5 * (1.0 + np.cos(np.pi * across / ROOT_HALF_WIDTH_M)),
            0.0,
        )
        taper = np.where(
            np.abs(along) < ROOT_HALF_LENGTH_M,
            (0.5 * (1.0 + np.cos(np.pi * along / ROOT_HALF_LENGTH_M))) ** 0.3,
            0.0,
        )
        shape = np.where(p["is_root"], prof * taper, tussock)
        return np.asarray(np.where(p["present"], p["height"] * shape, 0.0), dtype=np.float64)


def _bump_shape(x: float, y: float, cell: tuple[float, ...]) -> float:
    """Scalar bump height of one cell's bump at (x, y), m (see ``Terrain._bumps_m``)."""
    is_root, cx, cy, height, radius, ca, sa = cell
    dx, dy = x - cx, y - cy
    if is_root:
        across = -dx * sa + dy * ca
        along = dx * ca + dy * sa
        if abs(across) >= ROOT_HALF_WIDTH_M or abs(along) >= ROOT_HALF_LENGTH_M:
            return 0.0
        prof = 0.5 * (1.0 + math.cos(math.pi * across / ROOT_HALF_WIDTH_M))
        taper: float = (0.5 * (1.0 + math.cos(math.pi * along / ROOT_HALF_LENGTH_M))) ** 0.3
        return height * prof * taper
    rho = math.hypot(dx, dy)
    if rho >= radius:
        return 0.0
    return height * 0.5 * (1.0 + math.cos(math.pi * rho / radius))


class GrassLoad:
    """Band-limited grass drag per wheel at the control rate, N.

    A second-order low-pass (two cascaded first-order poles at ``band_hz``) of white noise,
    scaled to ``sigma_n``; 70 % of the variance is common to both wheels (the lawn under the
    mower), 30 % independent. Filter state is kept between calls, so cutting the stream into
    chunks does not change the values.
    """

    def __init__(self, sigma_n: float, band_hz: float, rate_hz: float) -> None:
        self.sigma_n = sigma_n
        pole = math.exp(-2.0 * math.pi * band_hz / rate_hz)
        # two cascaded one-pole filters: H(z) = (1-p)^2 / (1 - p z^-1)^2
        self._b = np.array([(1.0 - pole) ** 2])
        self._a = np.array([1.0, -2.0 * pole, pole * pole])
        # unit-variance white noise -> output variance of the cascade
        p2 = pole * pole
        var = (1.0 - pole) ** 4 * (1.0 + p2) / ((1.0 - p2) ** 3)
        self._gain = 1.0 / math.sqrt(var)
        self._zi = np.zeros((3, 2))

    def draw(self, rng: np.random.Generator, n: int) -> tuple[F64Array, F64Array]:
        """Next ``n`` samples of (left, right) grass drag fluctuation, N (zero mean)."""
        white = rng.standard_normal((3, n))
        out = np.empty((3, n))
        for row in range(3):
            out[row], self._zi[row] = lfilter(self._b, self._a, white[row], zi=self._zi[row])
        out *= self._gain * self.sigma_n
        common = math.sqrt(0.7) * out[0]
        left = common + math.sqrt(0.3) * out[1]
        right = common + math.sqrt(0.3) * out[2]
        return left, right
