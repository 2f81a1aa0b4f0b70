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
