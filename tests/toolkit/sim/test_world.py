"""The World: its seed, its raycast in the sensor frame, its pose checks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from toolkit.core.errors import ConfigError
from toolkit.sim import (
    MAP_SEASON,
    World,
    load_true_poses,
    sim_config,
)


class TestDeterminism:
    def test_different_seed_gives_a_different_world(self, tiny_loaded: World) -> None:
        other = World(sim_config("tiny"), 1)
        assert other.digest() != tiny_loaded.digest()
        assert not np.allclose(other.roads.nodes, tiny_loaded.roads.nodes)


class TestFrames:
    def test_ground_lies_body_height_below_the_sensor(
        self, exact: Path, exact_world: World
    ) -> None:
        world = exact_world
        _, poses = load_true_poses(exact, MAP_SEASON)
        points, labels = world.raycast(MAP_SEASON, poses[5])
        ground = points[labels == 0]
        # Level pose, flat ground at world z = 0, body origin 0.5 m up: sensor z = -0.5 m.
        np.testing.assert_allclose(ground[:, 2], -world.config.body_height_m, atol=1e-3)
        # Lowest beam: -30.67 deg from 0.5 + 0.957 m (+-0.8 deg mount roll) reaches the ground
        # at 1.457 / sin(30.67 deg) = 2.86 m (2.78-2.93 m).
        scan = world.cast(MAP_SEASON, poses[5])
        lowest = np.linalg.norm(scan.xyz_velodyne, axis=1)[(scan.laser == 0) & (scan.labels == 0)]
        assert 2.7 < float(lowest.min()) and float(lowest.max()) < 3.0

    def test_raycast_rejects_a_bad_pose(self, exact_world: World) -> None:
        with pytest.raises(ConfigError, match="T_world_sensor"):
            exact_world.raycast(MAP_SEASON, np.eye(3))
