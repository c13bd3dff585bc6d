"""Small pose helpers: homogeneous transforms, elementary rotations, eq. 12 error.

Transforms are named ``A_in_B`` (pose of frame A expressed in frame B, a 4x4
homogeneous matrix that maps A coordinates to B coordinates), as in
pytransform3d's ``A2B``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from telesurg.errors import ConfigError

__all__ = [
    "check_rotation",
    "invert_pose",
    "orientation_error",
    "pose_from_position_rotation",
    "position_rotation_from_pose",
    "rotation_angle",
    "rotation_x",
    "rotation_y",
    "rotation_z",
]


def rotation_x(angle_rad: float) -> NDArray:
    """Rotation matrix (3, 3) about x by ``angle_rad``."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rotation_y(angle_rad: float) -> NDArray:
    """Rotation matrix (3, 3) about y by ``angle_rad``."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotation_z(angle_rad: float) -> NDArray:
    """Rotation matrix (3, 3) about z by ``angle_rad``."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def check_rotation(rotation: ArrayLike, what: str = "rotation", tol: float = 1e-6) -> NDArray:
    """Validated copy of a rotation matrix (3, 3): finite, orthonormal, det +1.

    Raises
    ------
    ConfigError
        If ``rotation`` is not a proper rotation within ``tol``.
    """
    arr = np.array(rotation, dtype=float)
    if arr.shape != (3, 3):
        raise ConfigError(f"{what} must be a 3x3 rotation matrix; found shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{what} must be finite")
    ortho = float(np.abs(arr.T @ arr - np.eye(3)).max())
    if ortho > tol or np.linalg.det(arr) < 0.0:
        raise ConfigError(
            f"{what} must be orthonormal with det +1; found |R^T R - I|max = {ortho:.2e}, "
            f"det = {np.linalg.det(arr):.6f}"
        )
    return arr


def pose_from_position_rotation(position_m: ArrayLike, rotation: ArrayLike) -> NDArray:
    """Homogeneous transform (4, 4) from a position (3,) in metres and a rotation (3, 3)."""
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = position_m
    return pose


def position_rotation_from_pose(pose: ArrayLike) -> tuple[NDArray, NDArray]:
    """Position (3,) and rotation (3, 3) of a homogeneous transform (4, 4) (copies)."""
    arr = np.asarray(pose, dtype=float)
    return arr[:3, 3].copy(), arr[:3, :3].copy()


def invert_pose(a_in_b: ArrayLike) -> NDArray:
    """``b_in_a`` from ``a_in_b`` (rigid transform inverse, no general matrix inverse)."""
    arr = np.asarray(a_in_b, dtype=float)
    out = np.eye(4)
    rt = arr[:3, :3].T
    out[:3, :3] = rt
    out[:3, 3] = -rt @ arr[:3, 3]
    return out


def orientation_error(rotation: ArrayLike, rotation_desired: ArrayLike) -> NDArray:
    """Orientation part of the paper's eq. 12, ``1/2 (n x n_d + s x s_d + a x a_d)``.

    Parameters
    ----------
    rotation : array_like, shape (3, 3)
        Actual orientation ``R = (n s a)`` (columns).
    rotation_desired : array_like, shape (3, 3)
        Desired orientation ``R_d = (n_d s_d a_d)``.

    Returns
    -------
    ndarray, shape (3,)
        ``sin(theta) * u`` in base coordinates, where ``R_d = Rot(u, theta) R``;
        it equals the rotation vector to first order, so it drives an angular
        velocity ``omega`` (the Jacobian's rows 3:6).
    """
    r = np.asarray(rotation, dtype=float)
    rd = np.asarray(rotation_desired, dtype=float)
    return 0.5 * np.cross(r.T, rd.T).sum(axis=0)


def rotation_angle(rotation_a: ArrayLike, rotation_b: ArrayLike) -> float:
    """Angle in radians of the rotation taking ``rotation_a`` to ``rotation_b``, in [0, pi]."""
    ra = np.asarray(rotation_a, dtype=float)
    rb = np.asarray(rotation_b, dtype=float)
    rel = rb @ ra.T
    sin_vec = 0.5 * np.array([rel[2, 1] - rel[1, 2], rel[0, 2] - rel[2, 0], rel[1, 0] - rel[0, 1]])
    cos_angle = 0.5 * (float(np.trace(rel)) - 1.0)
    return float(math.atan2(float(np.linalg.norm(sin_vec)), cos_angle))
