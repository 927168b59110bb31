"""The terrain height field, its mesh and draping parts on it."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.sim.objects import BOX, PART_DTYPE
from toolkit.sim.terrain import Terrain, build_terrain, drape, ground_mesh


class TestTerrain:
    terrain = build_terrain(0.4, 0.01, np.array([300.0, 300.0]), np.random.default_rng(3))

    def test_gradient_is_the_derivative_of_the_height(self) -> None:
        xy = np.random.default_rng(0).uniform(0, 600, (500, 2))
        e = 1e-4
        dx, dy = np.array([e, 0.0]), np.array([0.0, e])
        gx = (self.terrain.height(xy + dx) - self.terrain.height(xy - dx)) / (2 * e)
        gy = (self.terrain.height(xy + dy) - self.terrain.height(xy - dy)) / (2 * e)
        np.testing.assert_allclose(self.terrain.gradient(xy), np.c_[gx, gy], atol=1e-6)

    def test_mesh_vertices_lie_on_the_height_field(self) -> None:
        verts, tris = ground_mesh(self.terrain, np.array([0.0, 0.0]), np.array([100.0, 60.0]))
        np.testing.assert_allclose(verts[:, 2], self.terrain.height(verts[:, :2]), atol=1e-4)
        # 4 m squares: 26 x 16 vertices, two triangles per square.
        assert len(verts) == 26 * 16 and len(tris) == 2 * 25 * 15
        flat_v, flat_t = ground_mesh(Terrain.flat(), np.array([0.0, 0.0]), np.array([9.0, 9.0]))
        assert len(flat_t) == 2 and (flat_v[:, 2] == 0).all()

    def test_drape_roots_grounded_parts_and_lifts_raised_ones(self) -> None:
        t = Terrain(np.zeros(0), np.zeros((0, 2)), np.zeros(0), np.array([0.1, 0.0]), np.zeros(2))
        # A 4 m box centred at x = 10 on a 10 % slope along x: ground 0.8 .. 1.2 m under it.
        parts = np.array([(1, BOX, 10.0, 0.0, 4.0, 1.0, 0.0, 0.0, 2.0),
                          (2, BOX, 10.0, 0.0, 4.0, 1.0, 0.0, 0.5, 1.5)], dtype=PART_DTYPE)  # fmt: skip
        out = drape(parts, t)
        assert out["z0"][0] == pytest.approx(0.8 - 0.05) and out["z1"][0] == pytest.approx(3.0)
        assert out["z0"][1] == pytest.approx(1.5) and out["z1"][1] == pytest.approx(2.5)
