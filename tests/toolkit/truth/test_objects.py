"""The object library: clusters above the ground cut from hand-made scans."""

from __future__ import annotations

import numpy as np

from tests.fixtures.paste import box_surface
from toolkit.truth.objects import LibraryConfig, build_library, cut_objects, ground_height, place


def _scene() -> np.ndarray:
    g = np.arange(-15.0, 15.0, 0.2)
    X, Y = np.meshgrid(g, g)
    ground = np.c_[X.ravel(), Y.ravel(), np.full(X.size, -1.7)]
    car = box_surface(np.array([4.0, -1.0, -1.7]), np.array([5.0, 1.0, -0.2]), step=0.05)
    wall = box_surface(np.array([-9.0, -8.0, -1.7]), np.array([-8.5, 8.0, 3.3]), step=0.1)
    pts = np.concatenate([ground, car, wall])
    return np.c_[pts, np.full(len(pts), 0.3)].astype(np.float32)


def test_ground_height_is_the_lowest_point_nearby() -> None:
    pts = _scene()[:, :3].astype(np.float64)
    np.testing.assert_allclose(ground_height(pts, 2.0), -1.7, atol=1e-6)


def test_one_object_is_cut_the_wall_and_the_ground_are_not() -> None:
    objs = cut_objects(_scene(), LibraryConfig(), "scene")
    assert len(objs) == 1
    (car,) = objs
    length, width, height = car.size_m
    # the car's points from 0.25 m above the ground (min_height_m) to its top at 1.5 m
    assert abs(length - 1.0) < 0.06 and abs(width - 2.0) < 0.06 and abs(height - 1.5) < 1e-5
    assert car.points[:, 2].min() >= 0.25 - 1e-6
    np.testing.assert_allclose(
        car.points[:, :2].min(axis=0), -car.points[:, :2].max(axis=0), atol=1e-5
    )
    assert car.source == "scene#" + car.source.split("#")[1]
    assert car.radius_m == np.hypot(car.points[:, 0], car.points[:, 1]).max()


def test_small_or_far_clusters_are_not_objects() -> None:
    assert cut_objects(_scene(), LibraryConfig(min_points=10**6)) == []
    assert cut_objects(_scene(), LibraryConfig(max_range_m=3.0)) == []
    assert build_library([("a", _scene()), ("b", _scene())])[1].source.startswith("b#")


def test_place_turns_and_sets_down() -> None:
    (car,) = cut_objects(_scene(), LibraryConfig())
    placed = place(car, 10.0, 20.0, 3.0, np.pi / 2)
    # a quarter turn maps (x, y) to (-y, x); heights sit on ground z = 3
    np.testing.assert_allclose(placed[:, 0], 10.0 - car.points[:, 1], atol=1e-4)
    np.testing.assert_allclose(placed[:, 1], 20.0 + car.points[:, 0], atol=1e-4)
    np.testing.assert_allclose(placed[:, 2], 3.0 + car.points[:, 2], atol=1e-5)
