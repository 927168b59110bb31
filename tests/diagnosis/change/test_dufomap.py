"""DUFOMap as a change detector (diagnosis.change.dufomap): a hand-made two-session scene
with known added and removed boxes, known values of the rasterisation, the error paths."""

from __future__ import annotations

import numpy as np
import pytest

from diagnosis.change.dufomap import (
    DufomapConfig,
    ScanList,
    dufomap_changes,
    flag_share,
    integration_plan,
    spread,
    to_level_frame,
)
from toolkit.core.errors import ConfigError
from toolkit.datasets.scan import Scan
from toolkit.image.bev import BEVConfig

SENSOR_Z = 1.5
#: 38.4 m window, band 0.5-1.5 m above the ground (sensor 1.5 m up); truth grid 0.3 m = 128.
BEV = BEVConfig(size=64, resolution_m=0.6, height_offset_m=SENSOR_Z)
WALL = ((12.0, -8.0, 0.0), (12.5, 8.0, 3.0))
GONE = ((6.0, -3.0, 0.0), (7.0, -2.0, 1.2))  # in the map session only: removed
NEW = ((6.0, 2.0, 0.0), (7.0, 3.0, 1.2))  # in the live session only: added


def _scene_scan(boxes: list, x: float, y: float, session: str) -> Scan:
    """A 16-beam scan (0.5 deg azimuth) from ``(x, y, SENSOR_Z)`` heading +x of the ground
    plane and ``boxes``, ray cast with open3d, in the sensor frame."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    ground = o3d.geometry.TriangleMesh.create_box(60.0, 60.0, 0.1)
    ground.translate((-30.0, -30.0, -0.1))
    meshes = [ground]
    for lo, hi in boxes:
        box = o3d.geometry.TriangleMesh.create_box(*(np.subtract(hi, lo)))
        box.translate(lo)
        meshes.append(box)
    for mesh in meshes:
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    az = np.deg2rad(np.arange(0.0, 360.0, 0.5))
    el = np.deg2rad(np.linspace(-15.0, 8.0, 24))
    a, e = np.meshgrid(az, el)
    d = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1).reshape(-1, 3)
    origin = np.array([x, y, SENSOR_Z])
    rays = np.hstack([np.broadcast_to(origin, d.shape), d]).astype(np.float32)
    t = scene.cast_rays(o3d.core.Tensor.from_numpy(rays))["t_hit"].numpy()
    hit = np.isfinite(t) & (t < 40.0)
    pts = d[hit] * t[hit, None]  # sensor frame = world axes shifted to the origin
    pose = np.eye(4)
    pose[:3, 3] = origin
    cloud = np.hstack([pts, np.zeros((len(pts), 1))]).astype(np.float32)
    return Scan(points=cloud, pose=pose, stamp=0, session=session)


@pytest.fixture(scope="module")
def scene() -> tuple[ScanList, ScanList]:
    spots = [(-2.0, 0.0), (0.0, 0.0), (2.0, 0.5)]
    map_scans = ScanList([_scene_scan([WALL, GONE], x, y, "map") for x, y in spots])
    live_scans = ScanList([_scene_scan([WALL, NEW], x, y, "live") for x, y in spots])
    return map_scans, live_scans


def _cells(box: tuple, grid_size: int, cell_m: float) -> tuple[slice, slice]:
    """Rows and columns of the box's footprint on the grid of a sensor at the origin heading
    +x (row = floor(G/2 - x/cell), col = floor(G/2 - y/cell))."""
    (x0, y0, _), (x1, y1, _) = box
    h = grid_size / 2
    return (
        slice(int(np.floor(h - x1 / cell_m)), int(np.floor(h - x0 / cell_m)) + 1),
        slice(int(np.floor(h - y1 / cell_m)), int(np.floor(h - y0 / cell_m)) + 1),
    )


CONFIG = DufomapConfig(resolution_m=0.1, inflate_hits_m=0.2, map_every=1, live_every=1, threads=2)


def test_the_removed_box_is_flagged_removed_and_the_added_one_added(
    scene: tuple[ScanList, ScanList],
) -> None:
    map_scans, live_scans = scene
    found = dufomap_changes(map_scans, live_scans, [1], BEV, 0.3, CONFIG)
    g = found.grid.size
    assert found.maps.shape == (1, g, g) == (1, 128, 128)
    gone, new, wall = (_cells(b, g, 0.3) for b in (GONE, NEW, WALL))
    # The box only the map shows: live rays reach the wall through it, so its map points
    # are seen through -> removed; the live scan has no point there, so nothing is added.
    assert found.removed[0][gone].max() > 0.5
    assert found.added[0][gone].max() == 0.0
    # The box only the live scan shows: the map's rays crossed its space -> added.
    assert found.added[0][new].max() > 0.5
    assert found.removed[0][new].max() == 0.0
    # The wall both sessions see is static: no flag on it or next to it.
    assert found.maps[0][wall].max() == 0.0
    # Nothing is flagged away from the two boxes (spread: one cell around them).
    flagged = np.argwhere(found.maps[0] > 0)
    rows = np.r_[gone[0].start - 1 : gone[0].stop + 1]
    cols = np.r_[gone[1].start - 1 : gone[1].stop + 1, new[1].start - 1 : new[1].stop + 1]
    assert np.isin(flagged[:, 0], rows).all() and np.isin(flagged[:, 1], cols).all()
    # Per-point labels: the live scan's flagged points are the new box's.
    scan = live_scans[1]
    world = scan.points[:, :3] + scan.pose[:3, 3]
    on_new = (world[:, 0] > 5.9) & (world[:, 0] < 7.1) & (world[:, 1] > 1.9) & (world[:, 1] < 3.1)
    labels = found.live_labels[0]
    assert labels[~on_new].sum() == 0 and labels[on_new].mean() > 0.5
    assert set(found.seconds) == {"integrate", "segment", "rasterise"}


def test_nothing_is_flagged_when_nothing_changed(scene: tuple[ScanList, ScanList]) -> None:
    map_scans, _ = scene
    found = dufomap_changes(map_scans, map_scans, [0, 1, 2], BEV, 0.3, CONFIG)
    assert found.maps.max() == 0.0


def test_flag_share_and_spread_known_values() -> None:
    grid = BEVConfig(size=4, resolution_m=1.0)  # cells of 1 m; row = floor(2 - x)
    # Two points in cell (0, 0) (x in (1, 2], y in (1, 2]), one flagged; one in (3, 3).
    pts = np.array([[1.5, 1.5, 1.0], [1.2, 1.8, 1.0], [-1.5, -1.5, 1.0]], dtype=np.float32)
    share = flag_share(pts, np.array([True, False, True]), grid)
    expected = np.zeros((4, 4), dtype=np.float32)
    expected[0, 0], expected[3, 3] = 0.5, 1.0
    np.testing.assert_array_equal(share, expected)
    s = spread(expected, 1)
    assert s[0, 0] == 0.5 and s[3, 3] == 1.0  # flagged cells keep their share
    assert s[2, 2] == 0.5 and s[1, 1] == 0.25  # neighbours: half the neighbourhood's max
    assert s[0, 3] == 0.0


def test_flag_share_of_no_point_in_the_band_is_zero() -> None:
    """Regression: a live scan with no point in the height band crashed the demo's SU->AU
    (numpy's bincount of nothing is int64, even with float weights)."""
    grid = BEVConfig(size=4, resolution_m=1.0)
    high = np.array([[1.5, 1.5, 50.0]], dtype=np.float32)  # above every band
    for pts in (high, high[:0]):
        share = flag_share(pts, np.ones(len(pts), bool), grid)
        assert share.dtype == np.float32 and not share.any()


def test_level_frame_undoes_the_pose() -> None:
    yaw = 0.7
    pose = np.eye(4)
    pose[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    pose[:3, 3] = (10.0, -4.0, 2.0)
    local = np.array([[3.0, 1.0, 0.5]])
    world = local @ pose[:3, :3].T + pose[:3, 3]
    np.testing.assert_allclose(to_level_frame(world, pose), local, atol=1e-5)


def test_integration_plan_keeps_the_queries_and_stays_in_reach() -> None:
    poses = np.tile(np.eye(4), (10, 1, 1))
    poses[:, 0, 3] = np.arange(10) * 10.0  # 0, 10, ..., 90 m along x
    cfg = DufomapConfig(reach_m=15.0, map_every=2, live_every=3)
    map_idx, live_idx = integration_plan(poses, poses, np.array([5]), cfg)
    np.testing.assert_array_equal(map_idx, [4, 6])  # 40, 50, 60 m within 15 m, every 2nd
    np.testing.assert_array_equal(live_idx, [4, 5])  # every 3rd of 4, 5, 6, plus the query


def test_bad_input_is_refused_by_name(scene: tuple[ScanList, ScanList]) -> None:
    map_scans, live_scans = scene
    with pytest.raises(ConfigError, match="no live scan"):
        dufomap_changes(map_scans, live_scans, [], BEV)
    with pytest.raises(ConfigError, match="out of range"):
        dufomap_changes(map_scans, live_scans, [3], BEV)
    with pytest.raises(ConfigError, match="map session has no scans"):
        dufomap_changes(ScanList([]), live_scans, [0], BEV)
    with pytest.raises(ConfigError, match="min_range_m"):
        DufomapConfig(min_range_m=50.0, max_range_m=40.0)


def test_labelling_only_near_the_band_gives_the_same_maps(scene: tuple[ScanList, ScanList]) -> None:
    """``label_all=False`` asks DUFOMap only about points the raster reads: same maps, and
    labels are a subset of the full ones."""
    map_scans, live_scans = scene
    full = dufomap_changes(map_scans, live_scans, [1], BEV, 0.3, CONFIG)
    cfg = DufomapConfig(**{**CONFIG.__dict__, "label_all": False})
    band = dufomap_changes(map_scans, live_scans, [1], BEV, 0.3, cfg)
    np.testing.assert_array_equal(band.maps, full.maps)
    assert (band.live_labels[0] <= full.live_labels[0]).all()
