"""tasks.rotations against explicit rotation matrices (R = Rx(a) Ry(b) Rz(c))."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tasks.rotations import quat_to_euler_xyz, rotate_by_quat
from tests.tasks.geometry import euler_xyz_matrix, matrix_to_quat, quat_to_matrix

HALF_PI = math.pi / 2


@pytest.mark.parametrize(
    ("quat", "expected"),
    [
        ((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
        # 90 degrees about one axis: q = (cos 45, sin 45 * axis).
        ((math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0), (HALF_PI, 0.0, 0.0)),
        ((math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)), (0.0, 0.0, HALF_PI)),
        ((math.sqrt(0.5), 0.0, 0.0, -math.sqrt(0.5)), (0.0, 0.0, -HALF_PI)),
        # 60 degrees about y: q = (cos 30, 0, sin 30, 0).
        ((math.sqrt(3) / 2, 0.0, 0.5, 0.0), (0.0, math.pi / 3, 0.0)),
        # 120 degrees about x: a = atan2(-r12, r22) past 90 degrees.
        ((0.5, math.sqrt(3) / 2, 0.0, 0.0), (2 * math.pi / 3, 0.0, 0.0)),
    ],
)
def test_euler_of_hand_computed_quaternions(quat, expected) -> None:
    np.testing.assert_allclose(quat_to_euler_xyz(*quat), expected, atol=1e-12)


@pytest.mark.parametrize(
    "angles",
    [(0.3, -0.5, 1.2), (-2.0, 1.1, -0.4), (3.0, -1.4, 2.9), (0.0, 0.7, 0.0), (-0.9, 0.0, -3.1)],
)
def test_euler_recovers_the_angles_of_rx_ry_rz(angles) -> None:
    quat = matrix_to_quat(euler_xyz_matrix(*angles))
    np.testing.assert_allclose(quat_to_euler_xyz(*quat), angles, atol=1e-9)
    # q and -q are the same rotation.
    np.testing.assert_allclose(quat_to_euler_xyz(*(-quat)), angles, atol=1e-9)


def test_euler_rebuilds_the_matrix_of_random_rotations() -> None:
    rng = np.random.default_rng(0)
    for _ in range(300):
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        a, b, c = quat_to_euler_xyz(*quat)
        assert -math.pi <= a <= math.pi and -HALF_PI <= b <= HALF_PI and -math.pi <= c <= math.pi
        np.testing.assert_allclose(euler_xyz_matrix(a, b, c), quat_to_matrix(quat), atol=1e-9)


@pytest.mark.parametrize(("sign", "a", "c"), [(1.0, 0.4, 0.7), (-1.0, 0.4, 0.7), (1.0, -1.0, 2.0)])
def test_euler_in_gimbal_lock_puts_the_roll_into_c(sign, a, c) -> None:
    # With b = +90 deg, Rx(a) Ry(b) Rz(c) = Ry(b) Rz(c + a); with b = -90 deg,
    # Ry(b) Rz(c - a) (expand the products: only a + c or c - a survives).
    matrix = euler_xyz_matrix(a, sign * HALF_PI, c)
    got = quat_to_euler_xyz(*matrix_to_quat(matrix))
    expected_c = math.remainder(c + sign * a, 2 * math.pi)
    np.testing.assert_allclose(got, (0.0, sign * HALF_PI, expected_c), atol=1e-7)
    np.testing.assert_allclose(euler_xyz_matrix(*got), matrix, atol=1e-7)


def test_euler_matches_gymnasium_robotics() -> None:
    rotations = pytest.importorskip("gymnasium_robotics.utils.rotations")
    rng = np.random.default_rng(1)
    quats = rng.normal(size=(100, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    gimbal = np.stack([matrix_to_quat(euler_xyz_matrix(0.3, s * HALF_PI, -0.8)) for s in (1, -1)])
    quats = np.concatenate([quats, gimbal])
    ours = np.array([quat_to_euler_xyz(*q) for q in quats])
    np.testing.assert_allclose(ours, rotations.quat2euler(quats), atol=1e-7)


@pytest.mark.parametrize(
    ("quat", "vector", "expected"),
    [
        ((math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
        ((math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)), (0.0, 2.0, 3.0), (-2.0, 0.0, 3.0)),
        ((0.0, 1.0, 0.0, 0.0), (0.0, 1.0, 1.0), (0.0, -1.0, -1.0)),
        ((1.0, 0.0, 0.0, 0.0), (0.1, -0.2, 0.3), (0.1, -0.2, 0.3)),
    ],
)
def test_rotate_by_quat_hand_computed(quat, vector, expected) -> None:
    np.testing.assert_allclose(rotate_by_quat(*quat, *vector), expected, atol=1e-12)


def test_rotate_by_quat_equals_matrix_product() -> None:
    rng = np.random.default_rng(2)
    for _ in range(100):
        angles = rng.uniform(-math.pi, math.pi, size=3)
        matrix = euler_xyz_matrix(*angles)
        vector = rng.normal(size=3)
        got = rotate_by_quat(*matrix_to_quat(matrix), *vector)
        np.testing.assert_allclose(got, matrix @ vector, atol=1e-12)
