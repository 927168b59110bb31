"""Rigid transforms in numpy: building poses, applying them, interpolating them in time.

Conventions: ``T_a_b`` is a float64 ``[4, 4]`` matrix mapping points of frame b into frame a.
Euler angles are radians, composed as ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (the aerospace
convention NCLT's ground truth uses).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation, Slerp


def rpy_to_matrix(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike) -> np.ndarray:
    """Rotation ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (radians): ``[3, 3]``, or ``[..., 3, 3]``
    for arrays of angles."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    cr, sr, cp, sp, cy, sy = np.broadcast_arrays(cr, sr, cp, sp, cy, sy)
    out = np.empty((*cr.shape, 3, 3))
    out[..., 0, 0] = cy * cp
    out[..., 0, 1] = cy * sp * sr - sy * cr
    out[..., 0, 2] = cy * sp * cr + sy * sr
    out[..., 1, 0] = sy * cp
    out[..., 1, 1] = sy * sp * sr + cy * cr
    out[..., 1, 2] = sy * sp * cr - cy * sr
    out[..., 2, 0] = -sp
    out[..., 2, 1] = cp * sr
    out[..., 2, 2] = cp * cr
    return out


def matrix_to_rpy(rotation: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`rpy_to_matrix` (pitch in ``[-pi/2, pi/2]``)."""
    r = np.asarray(rotation, dtype=np.float64)
    pitch = float(np.arcsin(np.clip(-r[2, 0], -1.0, 1.0)))
    roll = float(np.arctan2(r[2, 1], r[2, 2]))
    yaw = float(np.arctan2(r[1, 0], r[0, 0]))
    return roll, pitch, yaw


def make_pose(
    rotation: np.ndarray | None = None, translation: np.ndarray | None = None
) -> np.ndarray:
    """``[4, 4]`` homogeneous transform from a ``[3, 3]`` rotation and a ``[3]`` translation."""
    pose = np.eye(4)
    if rotation is not None:
        pose[:3, :3] = rotation
    if translation is not None:
        pose[:3, 3] = translation
    return pose


def pose_from_xyz_rpy(
    x: ArrayLike, y: ArrayLike, z: ArrayLike, roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike
) -> np.ndarray:
    """``[4, 4]`` pose (or ``[..., 4, 4]`` for arrays) from a position and Euler angles."""
    rot = rpy_to_matrix(roll, pitch, yaw)
    pose = np.zeros((*rot.shape[:-2], 4, 4))
    pose[..., :3, :3] = rot
    pose[..., 0, 3], pose[..., 1, 3], pose[..., 2, 3] = x, y, z
    pose[..., 3, 3] = 1.0
    return pose


def planar_pose(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    """A z-up pose with only heading: the sensor at ``(x, y, z)`` looking along ``yaw``."""
    return pose_from_xyz_rpy(x, y, z, 0.0, 0.0, yaw)


def invert(pose: np.ndarray) -> np.ndarray:
    """Inverse of one ``[4, 4]`` or a stack ``[..., 4, 4]`` of rigid transforms."""
    pose = np.asarray(pose, dtype=np.float64)
    rot_t = np.swapaxes(pose[..., :3, :3], -1, -2)
    out = np.zeros_like(pose)
    out[..., :3, :3] = rot_t
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rot_t, pose[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def transform_points(pose: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """Apply ``[4, 4]`` ``pose`` to ``[N, 3]`` points (float64 arithmetic, float dtype kept).

    Written as nine multiply-adds over columns rather than a BLAS matmul: for a 3 x 3
    rotation, threaded BLAS costs more in start-up than the arithmetic (4x on 2 busy cores).
    """
    xyz = np.asarray(xyz)
    cols = [xyz[:, k].astype(np.float64) for k in range(3)]
    out = np.empty((len(xyz), 3), dtype=xyz.dtype if xyz.dtype.kind == "f" else np.float64)
    for i in range(3):
        r = pose[i]
        out[:, i] = r[0] * cols[0] + r[1] * cols[1] + r[2] * cols[2] + r[3]
    return out


def yaw_of(pose: np.ndarray) -> np.ndarray:
    """Heading (radians) of the x axis of ``[..., 4, 4]`` poses, projected on the xy plane."""
    pose = np.asarray(pose)
    return np.arctan2(pose[..., 1, 0], pose[..., 0, 0])


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Wrap radians into ``[-pi, pi)``."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def rotation_angle(rotation: np.ndarray) -> np.ndarray:
    """Angle (radians) of ``[..., 3, 3]`` rotations."""
    trace = np.trace(np.asarray(rotation), axis1=-2, axis2=-1)
    return np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0))


def pose_error(estimate: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Translation (m) and rotation (rad) error of ``[..., 4, 4]`` estimates against truth."""
    delta = invert(truth) @ estimate
    return np.linalg.norm(delta[..., :3, 3], axis=-1), rotation_angle(delta[..., :3, :3])


def interpolate_poses(
    stamps: np.ndarray, poses: np.ndarray, query: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Poses at ``query`` times: linear in translation, slerp in rotation.

    Args:
        stamps: ``[K]`` increasing times of the known poses.
        poses: ``[K, 4, 4]`` known poses.
        query: ``[Q]`` times to interpolate at.
    Returns:
        ``([Q, 4, 4] poses, [Q] bool valid)``; a query outside ``[stamps[0], stamps[-1]]`` is
        invalid and its pose is NaN (no extrapolation).
    """
    stamps = np.asarray(stamps, dtype=np.float64)
    query = np.asarray(query, dtype=np.float64)
    out = np.full((len(query), 4, 4), np.nan)
    valid = (
        (query >= stamps[0]) & (query <= stamps[-1]) if len(stamps) else np.zeros(len(query), bool)
    )
    if not valid.any():
        return out, valid
    q = query[valid]
    if len(stamps) == 1:
        out[valid] = poses[0]
        return out, valid
    slerp = Slerp(stamps, Rotation.from_matrix(poses[:, :3, :3]))
    rot = slerp(q).as_matrix()
    trans = np.stack([np.interp(q, stamps, poses[:, i, 3]) for i in range(3)], axis=1)
    block = np.zeros((len(q), 4, 4))
    block[:, :3, :3] = rot
    block[:, :3, 3] = trans
    block[:, 3, 3] = 1.0
    out[valid] = block
    return out, valid
