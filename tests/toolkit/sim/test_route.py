"""Route generation and the platform's poses on the terrain."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.core.errors import ConfigError
from toolkit.sim import (
    World,
    sim_config,
)
from toolkit.sim.route import on_terrain, rpy_stack
from toolkit.sim.terrain import Terrain


class TestConfig:
    def test_route_that_does_not_fit_raises(self) -> None:
        with pytest.raises(ConfigError, match="route_length_m"):
            World(sim_config("tiny", route_length_m=5000.0), 0)


class TestTerrain:
    def test_a_platform_on_a_slope_pitches_its_nose_up(self) -> None:
        t = Terrain(np.zeros(0), np.zeros((0, 2)), np.zeros(0), np.array([0.05, 0.0]), np.zeros(2))
        xyz, rpy = on_terrain(t, np.array([[10.0, 0.0]]), np.array([0.0]), 0.5)
        assert xyz[0, 2] == pytest.approx(1.0)
        pose = rpy_stack(xyz, rpy)[0]
        # Heading +x uphill: the forward axis rises by the slope.
        assert pose[2, 0] == pytest.approx(0.05 / np.hypot(1, 0.05))
        _, rpy_left = on_terrain(t, np.array([[10.0, 0.0]]), np.array([np.pi / 2]), 0.5)
        assert rpy_left[0, 0] < 0 and rpy_left[0, 1] == pytest.approx(0.0)  # right side up
