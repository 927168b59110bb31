"""Placement of pasted objects: free observed ground, and rendering into scans or as truth."""

from __future__ import annotations

import numpy as np

from tests.fixtures.paste import PATTERN, SENSOR_HEIGHT_M, box_surface, cast
from toolkit.core.geometry import planar_pose
from toolkit.truth.placement import EditedScan, PasteConfig, free_ground, paste_into

CAR = (np.array([6.0, -1.0, -SENSOR_HEIGHT_M]), np.array([8.0, 1.0, -0.3]))


def _scan(boxes: list) -> EditedScan:
    pts = cast(boxes)
    pose = planar_pose(0.0, 0.0, 0.0, SENSOR_HEIGHT_M)  # ground at world z = 0
    return EditedScan(pts, pose, 0, np.zeros(len(pts), np.int32), pattern=PATTERN)


def test_free_ground_is_observed_empty_ground() -> None:
    config = PasteConfig()
    scan = _scan([CAR])
    z = free_ground(scan, np.array([5.0, 6.0]), 1.0, config)  # open road beside the car
    assert z is not None and abs(z) < 1e-4  # the ground's world height
    assert free_ground(scan, np.array([7.0, 0.0]), 1.0, config) is None  # on the car
    assert free_ground(scan, np.array([90.0, 0.0]), 1.0, config) is None  # never seen


def test_paste_into_edits_scans_or_keeps_truth_beside_them() -> None:
    config = PasteConfig(splat_m=0.05)
    box = box_surface(np.array([4.0, 3.0, 0.0]), np.array([5.0, 4.0, 1.2]))  # world frame
    world = np.c_[box, np.full(len(box), 0.7)].astype(np.float32)
    edited, kept = _scan([]), _scan([])
    before = edited.points.copy()
    shown, points = paste_into([edited], world, 7, config, as_truth=False)
    assert shown == 1 and points == int((edited.ids == 7).sum()) > 20
    assert len(edited.points) < len(before) + points  # the ground behind the box is carved
    paste_into([kept], world, 7, config, as_truth=True)
    np.testing.assert_array_equal(kept.points, before)  # the scan itself is unchanged
    assert len(kept.removed) == 1 and len(kept.removed[0]) == points
    far = PasteConfig(reach_m=1.0)
    assert paste_into([_scan([])], world, 7, far, as_truth=False) == (0, 0)
