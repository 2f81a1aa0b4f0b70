"""Shared orientation helpers: Euler <-> quaternion round trip, up vector, gravity load."""

from __future__ import annotations

import numpy as np
import pytest

from mowerwatch.geometry import (
    gravity_free_accel,
    gravity_load_n,
    pitch_roll_rad,
    quat_from_rpy,
    up_in_body,
)
from mowerwatch.signals import G_M_S2


def test_pitch_and_roll_come_back_from_the_quaternion_they_built_whatever_the_yaw() -> None:
    rng = np.random.default_rng(5)
    roll = rng.uniform(-1.2, 1.2, 500)
    pitch = rng.uniform(-1.2, 1.2, 500)
    yaw = rng.uniform(-np.pi, np.pi, 500)
    q = quat_from_rpy(roll, pitch, yaw)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    p_back, r_back = pitch_roll_rad(q * 3.0)  # scale-free
    np.testing.assert_allclose(p_back, pitch, atol=1e-9)
    np.testing.assert_allclose(r_back, roll, atol=1e-9)


def test_world_up_leans_back_in_body_axes_when_the_nose_is_down() -> None:
    pitch = np.deg2rad(20.0)  # nose down
    roll = np.deg2rad(-10.0)  # right side up
    up = up_in_body(quat_from_rpy(np.array([roll]), np.array([pitch]), np.array([0.7])))[0]
    np.testing.assert_allclose(
        up,
        [-np.sin(pitch), np.sin(roll) * np.cos(pitch), np.cos(roll) * np.cos(pitch)],
        atol=1e-12,
    )
    at_rest = G_M_S2 * up[None, :]  # a resting IMU measures +g along world up
    q = quat_from_rpy(np.array([roll]), np.array([pitch]), np.array([0.7]))
    np.testing.assert_allclose(gravity_free_accel(at_rest, q), 0.0, atol=1e-12)


def test_uphill_is_negative_pitch_and_a_positive_gravity_load() -> None:
    assert gravity_load_n(np.array([-0.1]), 11.0)[0] == pytest.approx(11.0 * G_M_S2 * np.sin(0.1))
    assert gravity_load_n(np.array([0.1]), 11.0)[0] < 0


def test_lever_arm_removes_the_centripetal_and_tangential_terms_of_an_imu_ahead_of_the_axle() -> (
    None
):
    from mowerwatch.geometry import LeverArm

    lever = LeverArm((0.1, 0.0, 0.0))
    gyro = np.zeros((4, 3))
    gyro[:, 2] = [0.0, 0.5, 1.0, 1.0]  # yaw rate, rad/s, rising by 0.5 per 0.1 s
    dt = np.array([0.0, 0.1, 0.1, 0.1])
    axle = lever.to_axle(np.zeros((4, 3)), gyro, dt)
    # the IMU reads -x wz^2 along x and x dwz/dt along y; removing them leaves the opposite
    np.testing.assert_allclose(axle[:, 0], [0.0, 0.025, 0.1, 0.1])
    np.testing.assert_allclose(axle[:, 1], [0.0, -0.5, -0.5, 0.0])
    np.testing.assert_allclose(axle[:, 2], 0.0)


def test_lever_arm_is_the_same_however_the_stream_is_cut_and_a_no_op_at_zero_offset() -> None:
    from mowerwatch.geometry import LeverArm

    rng = np.random.default_rng(2)
    gyro = rng.normal(0.0, 0.5, (200, 3))
    gyro[50:55] = np.nan  # a gap: the last finite row is carried
    acc = rng.normal(0.0, 1.0, (200, 3))
    dt = np.full(200, 0.01)
    whole = LeverArm((0.1, -0.05, 0.02), filter_tau_s=0.7).to_axle(acc, gyro, dt)
    cut = LeverArm((0.1, -0.05, 0.02), filter_tau_s=0.7)
    parts = [cut.to_axle(acc[a:b], gyro[a:b], dt[a:b]) for a, b in ((0, 37), (37, 52), (52, 200))]
    np.testing.assert_array_equal(np.concatenate(parts), whole)
    assert LeverArm((0.0, 0.0, 0.0)).to_axle(acc, gyro, dt) is acc
    assert not np.array_equal(whole, acc)


def test_a_zero_quaternion_gives_nan_up_without_a_warning() -> None:
    import warnings

    from mowerwatch.geometry import up_in_body

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        up = up_in_body(np.array([[0.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]]))
    assert np.isnan(up[0]).all()
    assert np.allclose(up[1], [0.0, 0.0, 1.0])
