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
from toolkit.sim.objects import BOX, PART_DTYPE, exit_distance, part_columns, parts_mesh
from toolkit.sim.pipeline import band_cells
from toolkit.sim.route import on_terrain, rpy_stack
from toolkit.sim.terrain import Terrain, build_terrain, drape, ground_mesh
from toolkit.sim.world import ScanReturns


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

    def test_a_platform_on_a_slope_pitches_its_nose_up(self) -> None:
        t = Terrain(np.zeros(0), np.zeros((0, 2)), np.zeros(0), np.array([0.05, 0.0]), np.zeros(2))
        xyz, rpy = on_terrain(t, np.array([[10.0, 0.0]]), np.array([0.0]), 0.5)
        assert xyz[0, 2] == pytest.approx(1.0)
        pose = rpy_stack(xyz, rpy)[0]
        # Heading +x uphill: the forward axis rises by the slope.
        assert pose[2, 0] == pytest.approx(0.05 / np.hypot(1, 0.05))
        _, rpy_left = on_terrain(t, np.array([[10.0, 0.0]]), np.array([np.pi / 2]), 0.5)
        assert rpy_left[0, 0] < 0 and rpy_left[0, 1] == pytest.approx(0.0)  # right side up


def test_rotate_equals_the_matrix_product() -> None:
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(1000, 3)).astype(np.float32)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    np.testing.assert_allclose(rotate(pts, q), pts @ q.T.astype(np.float32), atol=1e-5)


def test_band_cells_keep_a_point_at_the_window_edge_inside() -> None:
    """Regression: `--azimuth-step-deg 0.16` died with IndexError (index 65608 of 65536): a
    band point just inside +38.4 m rounded onto cell 256."""
    edge = np.nextafter(np.float32(38.4), np.float32(0.0))
    xyz = np.array([[edge, edge, 0.5], [-38.4, 0.0, 0.5], [38.4, 0.0, 0.5], [0.0, 0.0, 3.0]],
                   np.float32)  # fmt: skip
    n = len(xyz)
    scan = ScanReturns(xyz, np.zeros(n, np.uint8), np.zeros(n, np.int64), np.zeros(n, np.uint8),
                       np.arange(n), np.eye(4))  # fmt: skip
    band, cells = band_cells(scan, 0.5)
    # The edge point's float32 cell coordinate rounds to 256: outside the window, not a crash.
    assert (np.float32(edge) + np.float32(38.4)) / np.float32(0.3) >= 256
    assert band.tolist() == [False, True, False, False]
    assert cells.max() < 256 * 256 and cells.min() >= 0


def test_exit_distance_known_answers() -> None:
    parts = np.array([(1, BOX, 0.0, 0.0, 4.0, 2.0, 0.0, 0.0, 2.0),
                      (2, 1, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 2.0)], dtype=PART_DTYPE)  # fmt: skip
    cols = part_columns(parts)
    h = np.sqrt(0.5)
    origin = np.array(
        [[0, 0, 1], [0, 0, 1], [0, 0, 1], [0, 0, 1], [0, 0, 1.5], [3, 0, 1]], np.float32
    )
    dirs = np.array([[1, 0, 0], [h, h, 0], [0, 0, 1], [0, -1, 0], [h, 0, h], [1, 0, 0]], np.float32)
    which = [0, 0, 0, 1, 1, 0]
    got = exit_distance(cols[which], origin, dirs)
    # Box 4 x 2 x 2 from its centre: +x leaves at 2; diagonal leaves the 1 m half-width at
    # 1 / cos 45 = 1.414; up leaves the top at 1. Cylinder r = 1: sideways 1; up at 45 deg
    # from z 1.5 the top (0.5 up) comes first: 0.5 / sin 45 = 0.707. Outside, moving away: 0.
    np.testing.assert_allclose(got, [2.0, np.sqrt(2.0), 1.0, 1.0, 0.5 / h, 0.0], atol=1e-5)


def test_band_cells_agree_with_the_sensor_frame_points() -> None:
    from toolkit.sim import World

    world = World(sim_config("tiny", route_length_m=60.0), 2)
    scan = world.scan("2012-08-04", 0, 5)
    band, cells = band_cells(scan, 0.5)
    xyz = scan.xyz
    h = xyz[:, 2] + 0.5
    ij = np.floor((xyz[:, :2] + 38.4) / 0.3)
    ref = (h >= 0.5) & (h <= 1.5) & (ij >= 0).all(axis=1) & (ij < 256).all(axis=1)
    assert ref.sum() > 100
    # The one-row height and the band-only xy may differ from the full transform by an ulp.
    assert (band != ref).sum() <= 2
    same = band & ref
    ij_band = ij[band]
    np.testing.assert_array_equal(
        cells[same[band]], (ij_band[:, 0] * 256 + ij_band[:, 1])[same[band]].astype(np.int64)
    )
