"""Beam pattern and range-image z-buffer on hand-made scans (an exact 16-ring LiDAR)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.fixtures.paste import PATTERN, RINGS_RAD, box_hit, box_surface, cast, rays
from toolkit.core.errors import ConfigError
from toolkit.truth.beams import BeamPattern, beam_pattern, render_object

WALL = (np.array([10.0, -30.0, -5.0]), np.array([11.0, 30.0, 5.0]))  # x = 10 m, in front
BOX = (np.array([4.5, -0.5, -0.5]), np.array([5.5, 0.5, 0.5]))  # 1 m cube 4.5 m ahead


def test_beam_pattern_finds_the_rings_and_the_step() -> None:
    # a full turn against a cylinder-like scene: every ring fires 720 times
    scan = cast([WALL, (np.array([-11.0, -30, -5]), np.array([-10.0, 30, 5]))], ground_z=-1.7)
    scan = np.concatenate([scan, cast([(np.array([-30, 10, -5]), np.array([30, 11, 5]))])])
    found = beam_pattern(scan)
    assert len(found.elevations_rad) == len(RINGS_RAD)
    np.testing.assert_allclose(found.elevations_rad, RINGS_RAD, atol=np.radians(0.03))
    # the busiest ring holds 720 returns of the wall pair + 360 of the side wall, at most 2x
    assert np.radians(0.2) < found.azimuth_step_rad < np.radians(0.6)


def test_beam_pattern_errors() -> None:
    with pytest.raises(ConfigError, match="at least 100 points"):
        beam_pattern(np.zeros((10, 4)))
    with pytest.raises(ConfigError, match="elevations increasing"):
        BeamPattern(np.array([0.1, 0.0]), 0.01)


def test_a_box_in_front_of_a_wall_removes_exactly_the_wall_points_it_hides() -> None:
    wall = cast([WALL], ground_z=None)
    out = render_object(wall, box_surface(*BOX), PATTERN, splat_m=0.03, margin_m=0.1)
    # one return per beam: a hidden wall point's pixel is exactly a pixel the box now returns
    wall_pix = set(zip(*PATTERN.pixels(wall[out.hidden])[:2]))
    box_pix = set(zip(*PATTERN.pixels(out.points)[:2]))
    assert wall_pix == box_pix and len(wall_pix) == out.hidden.sum() > 50
    # geometry: every ray through the box shrunk by the splat and half a pixel (0.02 m at
    # 4.5 m) is hidden; no ray missing the box grown by as much is
    d = wall[:, :3] / np.linalg.norm(wall[:, :3], axis=1, keepdims=True)
    grow = 0.03 + 0.5 * PATTERN.azimuth_step_rad * 5.5 + 0.01
    inside = np.isfinite(box_hit(np.zeros(3), d, BOX[0] + grow, BOX[1] - grow))
    near = np.isfinite(box_hit(np.zeros(3), d, BOX[0] - grow, BOX[1] + grow))
    assert out.hidden[inside].all() and inside.sum() > 20
    assert not out.hidden[~near].any()


def test_rendered_points_lie_on_the_rings_at_the_box_front() -> None:
    wall = cast([WALL], ground_z=None)
    out = render_object(wall, box_surface(*BOX), PATTERN, splat_m=0.03)
    el = np.arctan2(out.points[:, 2], np.hypot(out.points[:, 0], out.points[:, 1]))
    ring_gap = np.abs(el[:, None] - RINGS_RAD[None, :]).min(axis=1)
    assert ring_gap.max() < 1e-5
    az = np.arctan2(out.points[:, 1], out.points[:, 0])
    col = PATTERN.column_of(az)
    np.testing.assert_allclose(PATTERN.column_azimuth(col), az, atol=1e-5)
    # the range is the nearest box point's: the front face x = 4.5 m, within the splat
    d = out.points / np.linalg.norm(out.points, axis=1, keepdims=True)
    exact = box_hit(np.zeros(3), d.astype(np.float64), *BOX)
    front = np.isfinite(exact)
    assert front.mean() > 0.8
    np.testing.assert_allclose(np.linalg.norm(out.points, axis=1)[front], exact[front], atol=0.05)


def test_a_scan_return_in_front_of_the_object_hides_the_object() -> None:
    pole = (np.array([2.9, -0.1, -2.0]), np.array([3.1, 0.1, 2.0]))  # 0.2 m pole at 3 m
    scan = cast([WALL, pole], ground_z=None)
    out = render_object(scan, box_surface(*BOX), PATTERN, splat_m=0.03)
    pole_pts = scan[:, 0] < 4.0
    assert pole_pts.sum() > 5 and not out.hidden[pole_pts].any()  # the pole stays
    pole_pix = set(zip(*PATTERN.pixels(scan[pole_pts])[:2]))
    assert not pole_pix & set(zip(*PATTERN.pixels(out.points)[:2]))  # nothing behind it


def test_objects_outside_the_rings_render_nothing() -> None:
    wall = cast([WALL], ground_z=None)
    high = box_surface(np.array([4.5, -0.5, 3.0]), np.array([5.5, 0.5, 4.0]))  # +33..+41 deg
    out = render_object(wall, high, PATTERN)
    assert len(out.points) == 0 and not out.hidden.any()
    assert len(rays()) == 16 * 720
