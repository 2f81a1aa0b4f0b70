"""odometry_kf's filter in per-axis block form equals the 6x6 matrix form it replaced."""

from __future__ import annotations

import numpy as np

from mowerwatch.detectors import REGISTRY
from mowerwatch.detectors.odometry import OdometryKalmanDetector
from mowerwatch.signals import F64Array


def matrix_step(
    det: OdometryKalmanDetector, x: F64Array, p: F64Array, sums: F64Array, v_wheel: float
) -> tuple[F64Array, F64Array, F64Array, F64Array]:
    """One predict + update of the 6-state filter written with full matrices (the reference):
    returns (x, P, innovation, innovation sigma)."""
    sa, sw, t_s = sums[:3], sums[3:6], float(sums[6])
    x = x.copy()
    vx = x[0]
    x[:3] += sa - np.array([0.0, sw[2] * vx, -sw[1] * vx]) - x[3:] * t_s
    f = np.eye(6)
    f[:3, 3:] = -t_s * np.eye(3)
    qd = np.zeros((6, 6))
    i3 = np.eye(3)
    q_a, q_b = det._q_a, det._q_b
    qd[:3, :3] = (q_a * t_s + q_b * t_s**3 / 3.0) * i3
    qd[:3, 3:] = qd[3:, :3] = -q_b * t_s**2 / 2.0 * i3
    qd[3:, 3:] = q_b * t_s * i3
    p = f @ p @ f.T + qd
    z = np.array([v_wheel, 0.0, 0.0])
    if not (np.all(np.isfinite(z)) and t_s > 0):
        return x, p, np.full(3, np.nan), np.full(3, np.nan)
    s = p[:3, :3] + det._r
    innov = z - x[:3]
    k = np.linalg.solve(s, p[:3, :]).T
    x += k @ innov
    ikh = np.eye(6)
    ikh[:, :3] -= k
    p = ikh @ p @ ikh.T + k @ det._r @ k.T
    return x, p, innov, np.sqrt(np.diag(s))


def test_block_filter_matches_the_matrix_filter_over_many_steps() -> None:
    det = REGISTRY["odometry_kf"]()
    assert isinstance(det, OdometryKalmanDetector)
    rng = np.random.default_rng(7)
    m = 400
    sums = np.zeros((m, 8))
    sums[:, :3] = rng.normal(0.0, 0.01, (m, 3))
    sums[:, 3:6] = rng.normal(0.0, 0.005, (m, 3))
    sums[:, 6] = rng.choice([0.0555, 0.0556, 0.0, 0.111], m, p=[0.45, 0.45, 0.05, 0.05])
    v_wheel = 0.3 + rng.normal(0.0, 0.01, m)
    v_wheel[rng.random(m) < 0.05] = np.nan  # wheel samples without a speed
    x, p = det._x.copy(), det._p.copy()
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
    np.testing.assert_allclose(det._x, x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(det._p, p, rtol=1e-12, atol=1e-18)
