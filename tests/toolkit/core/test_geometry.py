from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from toolkit.core.geometry import (
    interpolate_poses,
    invert,
    matrix_to_rpy,
    planar_pose,
    pose_error,
    pose_from_xyz_rpy,
    rpy_to_matrix,
    transform_points,
    wrap_angle,
    yaw_of,
)

angles = st.floats(-3.0, 3.0)


def test_yaw_rotates_x_to_y() -> None:
    # Rz(90 deg) maps the x axis onto the y axis.
    assert np.allclose(rpy_to_matrix(0, 0, np.pi / 2) @ [1, 0, 0], [0, 1, 0])


@given(angles, st.floats(-1.5, 1.5), angles)
def test_rpy_round_trip(roll: float, pitch: float, yaw: float) -> None:
    r = rpy_to_matrix(roll, pitch, yaw)
    assert np.allclose(rpy_to_matrix(*matrix_to_rpy(r)), r, atol=1e-9)


@given(angles, angles, angles, st.floats(-50, 50), st.floats(-50, 50))
def test_invert_is_inverse(roll: float, pitch: float, yaw: float, x: float, y: float) -> None:
    pose = pose_from_xyz_rpy(x, y, 1.0, roll, pitch, yaw)
    assert np.allclose(invert(pose) @ pose, np.eye(4), atol=1e-9)
    assert np.allclose(invert(np.stack([pose, pose]))[1], np.linalg.inv(pose), atol=1e-9)


def test_transform_points_and_yaw() -> None:
    pose = planar_pose(10.0, 0.0, np.pi / 2)
    # A point 1 m ahead of a sensor at (10, 0) facing +y is at (10, 1).
    assert np.allclose(transform_points(pose, np.array([[1.0, 0.0, 0.0]])), [[10.0, 1.0, 0.0]])
    assert np.isclose(yaw_of(pose), np.pi / 2)
    assert np.isclose(wrap_angle(3 * np.pi / 2), -np.pi / 2)


def test_pose_error() -> None:
    t, r = pose_error(planar_pose(1.0, 1.0, 0.1), planar_pose(1.0, 0.0, 0.0))
    assert np.isclose(t, 1.0, atol=1e-9) and np.isclose(r, 0.1)


def test_interpolation_halfway_and_outside() -> None:
    stamps = np.array([0.0, 10.0])
    poses = np.stack([planar_pose(0, 0, 0.0), planar_pose(2, 4, 1.0)])
    out, valid = interpolate_poses(stamps, poses, np.array([5.0, -1.0, 10.0]))
    assert valid.tolist() == [True, False, True]
    assert np.allclose(out[0, :3, 3], [1, 2, 0]) and np.isclose(yaw_of(out[0]), 0.5)
    assert np.isnan(out[1]).all()
    assert np.allclose(out[2], poses[1])


@pytest.mark.parametrize("n", [0, 1])
def test_interpolation_degenerate_tables(n: int) -> None:
    stamps = np.arange(n, dtype=float)
    poses = np.stack([np.eye(4)] * n) if n else np.zeros((0, 4, 4))
    out, valid = interpolate_poses(stamps, poses, np.array([0.0]))
    assert valid.tolist() == [n == 1]
    assert np.allclose(out[0], np.eye(4)) if n == 1 else np.isnan(out[0]).all()
