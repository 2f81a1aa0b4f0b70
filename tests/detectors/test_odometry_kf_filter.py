"""odometry_kf's filter in per-axis block form equals the matrix form it replaced: 6 states
(velocity, accelerometer bias) without the vertical tilt terms, 8 with them."""

from __future__ import annotations

import numpy as np
import pytest

from mowerwatch.detectors import REGISTRY
from mowerwatch.detectors.odometry import OdometryKalmanDetector
from mowerwatch.signals import F64Array


def matrix_step(
    det: OdometryKalmanDetector, x: F64Array, p: F64Array, sums: F64Array, v_wheel: float
) -> tuple[F64Array, F64Array, F64Array, F64Array]:
    """One predict + update of the 8-state filter ``[v (3), b (3), c (2)]`` written with full
    matrices (the reference): the vertical acceleration carries ``c . up_xy`` besides its
    bias. Returns (x, P, innovation, innovation sigma)."""
    sa, sw, t_s, up = sums[:3], sums[3:6], float(sums[6]), sums[8:10]
    x = x.copy()
    vx = x[0]
    x[:3] += sa - np.array([0.0, sw[2] * vx, -sw[1] * vx]) - x[3:6] * t_s
    x[2] -= float(x[6:] @ up)
    f = np.eye(8)
    f[:3, 3:6] = -t_s * np.eye(3)
    f[2, 6:] = -up
    qd = np.zeros((8, 8))
    i3 = np.eye(3)
    q_a, q_b = det._q_a, det._q_b
    qd[:3, :3] = (q_a * t_s + q_b * t_s**3 / 3.0) * i3
    qd[:3, 3:6] = qd[3:6, :3] = -q_b * t_s**2 / 2.0 * i3
    qd[3:6, 3:6] = q_b * t_s * i3
    qd[6:, 6:] = det._q_c * t_s * np.eye(2)
    p = f @ p @ f.T + qd
    z = np.array([v_wheel, 0.0, 0.0])
    if not (np.all(np.isfinite(z)) and t_s > 0):
        return x, p, np.full(3, np.nan), np.full(3, np.nan)
    s = p[:3, :3] + det._r
    innov = z - x[:3]
    k = np.linalg.solve(s, p[:3, :]).T
    if innov[2] ** 2 > det.config.tilt_gate_sigma**2 * s[2, 2]:
        k[6:, :] = 0.0  # an outlier: the tilt terms learn nothing (Schmidt update)
    x += k @ innov
    ikh = np.eye(8)
    ikh[:, :3] -= k
    p = ikh @ p @ ikh.T + k @ det._r @ k.T
    return x, p, innov, np.sqrt(np.diag(s))


@pytest.mark.parametrize("tilt", [True, False])
def test_block_filter_matches_the_matrix_filter_over_many_steps(tilt: bool) -> None:
    settings = {"tilt_sigma0_m_s2": 0.03, "tilt_walk_m_s2_sqrt_s": 0.0003} if tilt else {}
    det = REGISTRY["odometry_kf"](**settings)
    assert isinstance(det, OdometryKalmanDetector)
    rng = np.random.default_rng(7)
    m = 400
    sums = np.zeros((m, 10))
    sums[:, :3] = rng.normal(0.0, 0.01, (m, 3))
    sums[rng.random(m) < 0.1, 2] += 0.1  # vertical outliers (bumps) beyond the tilt gate
    sums[:, 3:6] = rng.normal(0.0, 0.005, (m, 3))
    sums[:, 6] = rng.choice([0.0555, 0.0556, 0.0, 0.111], m, p=[0.45, 0.45, 0.05, 0.05])
    # world up along body x and y times dt: slopes of up to ~20 deg, changing every 50 steps
    slope = np.repeat(rng.uniform(-0.35, 0.35, (m // 50, 2)), 50, axis=0)
    sums[:, 8:10] = slope * sums[:, 6:7]
    v_wheel = 0.3 + rng.normal(0.0, 0.01, m)
    v_wheel[rng.random(m) < 0.05] = np.nan  # wheel samples without a speed
    x = np.concatenate((det._x, det._c))
    p = np.zeros((8, 8))
    p[:6, :6] = det._p
    z = [2, 5, 6, 7]  # the vertical block: vz, bz, cx, cy
    p[np.ix_(z, z)] = det._pz
    ref_innov = np.empty((m, 3))
    ref_sig = np.empty((m, 3))
    for k in range(m):
        x, p, ref_innov[k], ref_sig[k] = matrix_step(det, x, p, sums[k], float(v_wheel[k]))
    # the block form, fed in two pieces (the state carries across calls)
    a_innov, a_sig = det._filter(sums[:150], v_wheel[:150])
    b_innov, b_sig = det._filter(sums[150:], v_wheel[150:])
    innov = np.concatenate((a_innov, b_innov))
    sig = np.concatenate((a_sig, b_sig))
    assert np.array_equal(np.isnan(innov), np.isnan(ref_innov))
    np.testing.assert_allclose(innov, ref_innov, rtol=0, atol=1e-12, equal_nan=True)
    np.testing.assert_allclose(sig, ref_sig, rtol=0, atol=1e-12, equal_nan=True)
    np.testing.assert_allclose(det._x, x[:6], rtol=0, atol=1e-12)
    np.testing.assert_allclose(det._c, x[6:], rtol=0, atol=1e-12)
    np.testing.assert_allclose(det._p, p[:6, :6], rtol=1e-12, atol=1e-18)
    if tilt:
        np.testing.assert_allclose(det._pz, p[np.ix_(z, z)], rtol=1e-10, atol=1e-16)
        assert np.any(det._c != 0.0)
        gated = np.abs(innov[:, 2]) > det.config.tilt_gate_sigma * sig[:, 2]
        assert 0 < gated.sum() < m // 2  # both kinds of update were taken
    else:
        assert np.all(det._c == 0.0)  # no tilt terms (the default): the 6-state filter exactly
