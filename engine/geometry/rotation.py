"""Rotations: ω-φ-κ angles, matrices, quaternions, rotation vectors, small-angle dR.

Convention (docs/conventions.md, seed lines 9-20 and 590-615)
------------------------------------------------------------
``R = Rx(ω) · Ry(φ) · Rz(κ)`` with the active elementary rotations

    Rx(ω) = [[1, 0, 0], [0, cos ω, -sin ω], [0, sin ω, cos ω]]
    Ry(φ) = [[cos φ, 0, sin φ], [0, 1, 0], [-sin φ, 0, cos φ]]
    Rz(κ) = [[cos κ, -sin κ, 0], [sin κ, cos κ, 0], [0, 0, 1]]

``R`` maps image-space (photo) vectors to object space (``world_from_photo``):
``X = X0 + m · R · (x' - x'0, y' - y'0, -f)``.  Its transpose maps object to image
space, which is what the collinearity equations use (seed lines 19-20).
This is the same matrix as ``M^T`` of Wolf/Dewitt's ``M = Mκ Mφ Mω``.

Angles are radians everywhere inside the engine; degrees only at file and UI edges.
Quaternions are scalar-first ``(w, x, y, z)``; rotation vectors are axis·angle.
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "rot_x", "rot_y", "rot_z", "matrix_from_opk", "opk_from_matrix",
    "quaternion_from_matrix", "matrix_from_quaternion",
    "rotvec_from_matrix", "matrix_from_rotvec", "small_angle_dR", "skew",
    "opk_derivatives", "orthonormalize",
]


def rot_x(a: float) -> np.ndarray:
    """Active rotation about the X axis by ``a`` radians."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    """Active rotation about the Y axis by ``a`` radians."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    """Active rotation about the Z axis by ``a`` radians."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def matrix_from_opk(omega: float, phi: float, kappa: float) -> np.ndarray:
    """``world_from_photo`` rotation ``R = Rx(ω) Ry(φ) Rz(κ)`` (angles in radians).

    Explicitly (seed notation r_ij)::

        r11 =  cos φ cos κ                     r12 = -cos φ sin κ                     r13 =  sin φ
        r21 =  cos ω sin κ + sin ω sin φ cos κ r22 =  cos ω cos κ - sin ω sin φ sin κ r23 = -sin ω cos φ
        r31 =  sin ω sin κ - cos ω sin φ cos κ r32 =  sin ω cos κ + cos ω sin φ sin κ r33 =  cos ω cos φ
    """
    so, co = np.sin(omega), np.cos(omega)
    sp, cp = np.sin(phi), np.cos(phi)
    sk, ck = np.sin(kappa), np.cos(kappa)
    return np.array([
        [cp * ck, -cp * sk, sp],
        [co * sk + so * sp * ck, co * ck - so * sp * sk, -so * cp],
        [so * sk - co * sp * ck, so * ck + co * sp * sk, co * cp],
    ])


def opk_from_matrix(R: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`matrix_from_opk`: ``(ω, φ, κ)`` in radians, φ in [-π/2, π/2].

    At gimbal lock (|φ| = 90°) ω is set to 0 and the whole rotation about the common axis is
    put into κ, so that ``matrix_from_opk(*opk_from_matrix(R))`` still reproduces R.
    """
    R = np.asarray(R, dtype=float)
    sp = float(np.clip(R[0, 2], -1.0, 1.0))
    phi = float(np.arcsin(sp))
    cp = np.hypot(R[0, 0], R[0, 1])
    if cp < 1e-12:
        omega = 0.0
        # with ω = 0: R[1,0] = sin κ, R[1,1] = cos κ
        kappa = float(np.arctan2(R[1, 0], R[1, 1]))
    else:
        omega = float(np.arctan2(-R[1, 2], R[2, 2]))
        kappa = float(np.arctan2(-R[0, 1], R[0, 0]))
    return omega, phi, kappa


def quaternion_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` with w ≥ 0 of a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    t = np.trace(R)
    cands = np.array([t, R[0, 0], R[1, 1], R[2, 2]])
    i = int(np.argmax(cands))
    if i == 0:
        w = 0.5 * np.sqrt(1.0 + t)
        q = np.array([w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w),
                      (R[1, 0] - R[0, 1]) / (4 * w)])
    elif i == 1:
        x = 0.5 * np.sqrt(1.0 + 2 * R[0, 0] - t)
        q = np.array([(R[2, 1] - R[1, 2]) / (4 * x), x, (R[0, 1] + R[1, 0]) / (4 * x),
                      (R[0, 2] + R[2, 0]) / (4 * x)])
    elif i == 2:
        y = 0.5 * np.sqrt(1.0 + 2 * R[1, 1] - t)
        q = np.array([(R[0, 2] - R[2, 0]) / (4 * y), (R[0, 1] + R[1, 0]) / (4 * y), y,
                      (R[1, 2] + R[2, 1]) / (4 * y)])
    else:
        z = 0.5 * np.sqrt(1.0 + 2 * R[2, 2] - t)
        q = np.array([(R[1, 0] - R[0, 1]) / (4 * z), (R[0, 2] + R[2, 0]) / (4 * z),
                      (R[1, 2] + R[2, 1]) / (4 * z), z])
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def matrix_from_quaternion(q) -> np.ndarray:
    """Rotation matrix of a scalar-first quaternion ``(w, x, y, z)`` (normalised first)."""
    q = np.asarray(q, dtype=float)
    n = np.linalg.norm(q)
    if not n > 0:
        raise ValueError("quaternion has zero norm")
    w, x, y, z = q / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def skew(v) -> np.ndarray:
    """Cross-product matrix ``[v]×`` so that ``skew(a) @ b == cross(a, b)``."""
    x, y, z = np.asarray(v, dtype=float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def matrix_from_rotvec(v) -> np.ndarray:
    """Rodrigues' formula: rotation by ``|v|`` radians about ``v/|v|``."""
    v = np.asarray(v, dtype=float)
    th = float(np.linalg.norm(v))
    K = skew(v)
    if th < 1e-8:  # second-order series, exact to float precision
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + np.sin(th) / th * K + (1 - np.cos(th)) / th ** 2 * K @ K


def rotvec_from_matrix(R: np.ndarray) -> np.ndarray:
    """Rotation vector (axis · angle, angle in [0, π]) of a rotation matrix."""
    q = quaternion_from_matrix(R)
    s = np.linalg.norm(q[1:])
    if s < 1e-15:
        return np.zeros(3)
    angle = 2.0 * np.arctan2(s, q[0])
    return q[1:] / s * angle


def small_angle_dR(d_omega: float, d_phi: float, d_kappa: float) -> np.ndarray:
    """Differential rotation of the seed (lines 600-604): ``I + [(dΩ, dΦ, dK)]×``.

    ``dR = [[1, -dK, dΦ], [dK, 1, -dΩ], [-dΦ, dΩ, 1]]`` — the first-order expansion of
    :func:`matrix_from_opk` about zero (not orthonormal; use :func:`orthonormalize` if needed).
    """
    return np.eye(3) + skew([d_omega, d_phi, d_kappa])


def orthonormalize(R: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix (polar decomposition by SVD, det = +1)."""
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=float))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def opk_derivatives(omega: float, phi: float, kappa: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Partial derivatives ``(∂R/∂ω, ∂R/∂φ, ∂R/∂κ)`` of ``R = Rx(ω) Ry(φ) Rz(κ)``.

    Used for the analytic Jacobians of the collinearity equations (seed lines 702-716).
    """
    Rx, Ry, Rz = rot_x(omega), rot_y(phi), rot_z(kappa)
    Ex, Ey, Ez = skew([1, 0, 0]), skew([0, 1, 0]), skew([0, 0, 1])
    dw = Ex @ Rx @ Ry @ Rz
    dp = Rx @ Ey @ Ry @ Rz
    dk = Rx @ Ry @ Rz @ Ez
    return dw, dp, dk
