"""Rotations: ω-φ-κ ↔ matrix ↔ quaternion ↔ rotation vector, dR, Blender camera frame."""
import numpy as np
import pytest

from engine.geometry.rotation import (matrix_from_opk, opk_from_matrix, quaternion_from_matrix, matrix_from_quaternion,
                             rotvec_from_matrix, matrix_from_rotvec, small_angle_dR, rot_x, rot_y, rot_z,
                             opk_derivatives, orthonormalize)
from engine.geometry.blender_frame import blender_matrix_world, orientation_from_blender_matrix, choose_origin

RNG = np.random.default_rng(42)
ANGLES = np.column_stack([RNG.uniform(-np.pi, np.pi, 200), RNG.uniform(-1.5, 1.5, 200), RNG.uniform(-np.pi, np.pi, 200)])


def test_matrix_is_product_of_elementary_rotations():
    for w, p, k in ANGLES[:20]:
        assert np.allclose(matrix_from_opk(w, p, k), rot_x(w) @ rot_y(p) @ rot_z(k), atol=1e-15)


def test_elementary_rotation_direction():
    # active rotation: +90° about Z turns the X axis into Y
    assert np.allclose(rot_z(np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    assert np.allclose(rot_x(np.pi / 2) @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    assert np.allclose(rot_y(np.pi / 2) @ [0, 0, 1], [1, 0, 0], atol=1e-15)


def test_opk_roundtrip():
    for a in ANGLES:
        R = matrix_from_opk(*a)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-14) and np.isclose(np.linalg.det(R), 1.0)
        b = opk_from_matrix(R)
        assert np.allclose(b, a, atol=1e-12)


def test_opk_gimbal_lock_reproduces_matrix():
    R = matrix_from_opk(0.3, np.pi / 2, -0.4)
    assert np.allclose(matrix_from_opk(*opk_from_matrix(R)), R, atol=1e-12)


def test_quaternion_and_rotvec_roundtrip():
    for a in ANGLES:
        R = matrix_from_opk(*a)
        q = quaternion_from_matrix(R)
        assert q[0] >= 0 and np.isclose(np.linalg.norm(q), 1.0)
        assert np.allclose(matrix_from_quaternion(q), R, atol=1e-13)
        v = rotvec_from_matrix(R)
        assert np.allclose(matrix_from_rotvec(v), R, atol=1e-12)


def test_quaternion_known_value():
    # 90° about Z: q = (cos45°, 0, 0, sin45°)
    q = quaternion_from_matrix(rot_z(np.pi / 2))
    assert np.allclose(q, [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-15)
    assert np.allclose(rotvec_from_matrix(rot_z(np.pi / 2)), [0, 0, np.pi / 2], atol=1e-14)


def test_small_angle_dR_matches_seed_and_first_order():
    dw, dp, dk = 1e-4, -2e-4, 3e-4
    dR = small_angle_dR(dw, dp, dk)
    # seed lines 600-604
    assert np.allclose(dR, [[1, -dk, dp], [dk, 1, -dw], [-dp, dw, 1]])
    assert np.abs(matrix_from_opk(dw, dp, dk) - dR).max() < 1e-7  # second order ~ 1e-7


def test_derivatives_against_finite_differences():
    a = np.array([0.2, -0.3, 1.1])
    D = opk_derivatives(*a)
    h = 1e-7
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        num = (matrix_from_opk(*(a + e)) - matrix_from_opk(*(a - e))) / (2 * h)
        assert np.allclose(D[k], num, atol=1e-8)


def test_orthonormalize():
    R = matrix_from_opk(0.1, 0.2, 0.3) + 1e-3 * RNG.normal(size=(3, 3))
    Q = orthonormalize(R)
    assert np.allclose(Q @ Q.T, np.eye(3), atol=1e-14) and np.linalg.det(Q) > 0


def test_blender_matrix_world_and_origin_offset():
    R = matrix_from_opk(0.05, -0.02, 1.3)
    X0 = np.array([4213013.1234, 3182528.5678, 2277.559])
    origin = choose_origin([X0, X0 + [800, -300, -2000]])
    assert np.all(np.mod(origin, 1000.0) == 0)
    M = blender_matrix_world(R, X0, origin)
    assert np.allclose(M[:3, :3], R) and np.allclose(M[:3, 3], X0 - origin)
    # float32 storage keeps 0.1 mm once the offset is removed
    M32 = M.astype(np.float32).astype(np.float64)
    R2, X2 = orientation_from_blender_matrix(M32, origin)
    assert np.max(np.abs(X2 - X0)) < 1e-4
    # without the offset float32 would lose it
    assert np.max(np.abs(np.float32(X0).astype(float) - X0)) > 1e-3
    # the Blender camera looks along its local −Z: the photo axis (0, 0, −f) direction
    assert np.allclose(M[:3, :3] @ [0, 0, -1], R @ [0, 0, -1])
