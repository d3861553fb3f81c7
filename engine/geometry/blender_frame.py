"""The one conversion from engine orientation to a Blender camera (docs/conventions.md).

A Blender camera object looks along its local −Z axis with +Y up and +X right.  That is
exactly the engine's photo frame (x right, y up, looking along −z; seed lines 9-20), so the
camera's rotation is ``R = world_from_photo`` unchanged and its location is the projection
centre ``X0`` — minus the scene origin offset.

Blender stores object transforms in float32 (~7 significant digits).  Survey coordinates
such as X = 4 213 013.123 m would lose millimetres, so every Blender location is taken
relative to a float64 scene origin offset kept on the scene (``scene.pglab.origin``):
``blender = world − origin``.  Choose the origin near the centre of the project
(:func:`choose_origin`) and coordinates within a few km of it survive to 0.1 mm.
"""
from __future__ import annotations

import numpy as np

__all__ = ["blender_matrix_world", "orientation_from_blender_matrix", "choose_origin",
           "world_to_blender", "blender_to_world"]


def blender_matrix_world(R_world_from_photo, X0, origin=(0.0, 0.0, 0.0)) -> np.ndarray:
    """4×4 ``matrix_world`` (float64) of a Blender camera for an image's exterior orientation.

    Parameters
    ----------
    R_world_from_photo : (3, 3) array
        ``R = Rx(ω) Ry(φ) Rz(κ)`` (:func:`engine.geometry.rotation.matrix_from_opk`).
    X0 : (3,) array
        Projection centre in world (object) coordinates.
    origin : (3,) array
        Scene origin offset in world coordinates.
    """
    M = np.eye(4)
    M[:3, :3] = np.asarray(R_world_from_photo, dtype=float)
    M[:3, 3] = np.asarray(X0, dtype=float) - np.asarray(origin, dtype=float)
    return M


def orientation_from_blender_matrix(matrix_world, origin=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`blender_matrix_world`: ``(R_world_from_photo (3,3), X0 (3,))``.

    Any scale in the matrix is removed (camera objects should not be scaled).
    """
    M = np.asarray(matrix_world, dtype=float)
    A = M[:3, :3]
    R = A / np.linalg.norm(A, axis=0)
    return R, M[:3, 3] + np.asarray(origin, dtype=float)


def choose_origin(points, round_to: float = 1000.0) -> np.ndarray:
    """A round scene origin near the centre of the given world points ``(N, 3)``."""
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    P = P[np.all(np.isfinite(P), axis=1)]
    if len(P) == 0:
        return np.zeros(3)
    c = 0.5 * (P.min(axis=0) + P.max(axis=0))
    return np.round(c / round_to) * round_to


def world_to_blender(points, origin) -> np.ndarray:
    """World ``(N, 3)`` → Blender scene coordinates ``(N, 3)`` (still float64)."""
    return np.asarray(points, dtype=float) - np.asarray(origin, dtype=float)


def blender_to_world(points, origin) -> np.ndarray:
    """Blender scene coordinates ``(N, 3)`` → world ``(N, 3)``."""
    return np.asarray(points, dtype=float) + np.asarray(origin, dtype=float)
