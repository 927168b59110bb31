"""The simulated HDL-32E's physics on hand-made scenes: porous volumes, glass, detection, terrain."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from toolkit.sim import sim_config
from toolkit.sim.lidar import (
    Hdl32e,
    SceneTables,
    detection_probability,
    pass_through,
    rotate,
    trace,
)
from toolkit.sim.objects import BOX, PART_DTYPE, part_columns, parts_mesh


def _scene(parts: list[tuple], passes: dict[int, float], depth: dict[int, float]) -> SceneTables:
    """An open3d scene of box parts ``(obj, x, y, length, width, yaw, z0, z1)``."""
    import open3d as o3d

    table = np.array([(o, BOX, x, y, a, b, yaw, z0, z1) for o, x, y, a, b, yaw, z0, z1 in parts],
                     dtype=PART_DTYPE)  # fmt: skip
    verts, tris, rows = parts_mesh(table)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor.from_numpy(verts), o3d.core.Tensor.from_numpy(tris))
    owner = table["obj"][rows]
    p = np.array([passes.get(int(o), 0.0) for o in owner], np.float32)
    d = np.array([depth.get(int(o), 0.0) for o in owner], np.float32)
    return SceneTables(scene, owner, rows, part_columns(table), p, d)


@pytest.fixture(scope="module")
def fan() -> Hdl32e:
    """One horizontal beam every 0.25 deg (1440 rays)."""
    return Hdl32e(sim_config("tiny", beams=1, beam_elevations_deg=(0.0,), azimuth_step_deg=0.25))


POSE = np.eye(4)


class TestPorousVolumes:
    def test_a_slab_stops_its_density_and_returns_from_inside(self, fan: Hdl32e) -> None:
        # Object 1: a porous slab x in [10, 12] (passes 0.4 -> density 0.6), object 2: a wall at
        # x = 20. Rays within +-40 deg of +x cross the slab.
        tables = _scene(
            [(1, 11.0, 0.0, 2.0, 60.0, 0.0, -5.0, 5.0), (2, 20.25, 0.0, 0.5, 60.0, 0.0, -5.0, 5.0)],
            passes={1: 0.4},
            depth={1: 0.5},
        )
        tr = trace(tables, fan, POSE, threads=1)
        origin = tr.origin
        x = origin[0] + tr.range_m * tr.dirs[tr.ray, 0]
        az = np.degrees(np.arctan2(tr.dirs[tr.ray, 1], tr.dirs[tr.ray, 0]))
        front = np.abs(az) < 40
        in_slab = tr.labels[front] == 1
        n = int(front.sum())
        assert n > 250
        # Binomial: 0.6 +- 4 sigma.
        sigma = np.sqrt(0.6 * 0.4 / n)
        assert abs(in_slab.mean() - 0.6) < 4 * sigma
        # Stopped rays return from inside the volume, never past its far face.
        xs = x[front][in_slab]
        assert xs.min() >= 10.0 - 1e-3 and xs.max() <= 12.0 + 1e-3
        assert 10.2 < float(np.mean(xs)) < 11.0  # exponential depth of mean 0.5 m, capped
        # Passing rays reach the wall behind.
        assert (tr.labels[front][~in_slab] == 2).all()

    def test_the_same_pose_traces_the_same_rays(self, fan: Hdl32e) -> None:
        tables = _scene([(1, 11.0, 0.0, 2.0, 60.0, 0.0, -5.0, 5.0)], {1: 0.5}, {1: 0.3})
        a, b = trace(tables, fan, POSE, threads=1), trace(tables, fan, POSE, threads=1)
        np.testing.assert_array_equal(a.ray, b.ray)
        np.testing.assert_array_equal(a.range_m, b.range_m)

    def test_a_solid_box_returns_from_its_surface(self, fan: Hdl32e) -> None:
        tables = _scene([(1, 11.0, 0.0, 2.0, 60.0, 0.0, -5.0, 5.0)], {}, {})
        tr = trace(tables, fan, POSE, threads=1)
        x = tr.origin[0] + tr.range_m * tr.dirs[tr.ray, 0]
        np.testing.assert_allclose(x, 10.0, atol=1e-3)


class TestHash:
    def test_uniform_and_decorrelated(self) -> None:
        ray = np.arange(200_000)
        u = pass_through(ray, np.full(len(ray), 7), 0)
        assert u.dtype == np.float32 and u.min() >= 0.0 and u.max() < 1.0
        assert abs(float(u.mean()) - 0.5) < 0.005
        assert abs(float(np.corrcoef(u[:-1], u[1:])[0, 1])) < 0.01
        v = pass_through(ray, np.full(len(ray), 7), 1)
        assert abs(float(np.corrcoef(u, v)[0, 1])) < 0.01


class TestDetection:
    def test_half_at_the_detection_range_for_a_ten_percent_target(self) -> None:
        p = detection_probability(
            np.array([25.5], np.float32), np.array([1.0], np.float32), np.array([100.0]), 100.0
        )
        assert p[0] == pytest.approx(0.5, abs=1e-6)

    @settings(max_examples=50, deadline=None)
    @given(
        refl=st.floats(1.0, 250.0),
        cos=st.floats(0.05, 1.0),
        r=st.floats(1.0, 79.0),
    )
    def test_monotone_in_power(self, refl: float, cos: float, r: float) -> None:
        f = np.float32
        base = detection_probability(np.array([refl], f), np.array([cos], f), np.array([r]), 60.0)
        brighter = detection_probability(
            np.array([refl * 1.5], f), np.array([cos], f), np.array([r]), 60.0
        )
        farther = detection_probability(
            np.array([refl], f), np.array([cos], f), np.array([r * 1.5]), 60.0
        )
        assert 0.0 <= base[0] <= 1.0
        assert brighter[0] >= base[0] >= farther[0]


def test_rotate_equals_the_matrix_product() -> None:
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(1000, 3)).astype(np.float32)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    np.testing.assert_allclose(rotate(pts, q), pts @ q.T.astype(np.float32), atol=1e-5)
