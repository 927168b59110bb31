"""Realism statistics (toolkit.sim.realism): known answers on hand-made scans, real files."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from toolkit.core.errors import ScanError
from toolkit.sim.realism import (
    RANGE_EDGES_M,
    Cloud,
    file_cloud,
    ground_offset,
    occupancy,
    read_ply_vertices,
    realism_stats,
    render_table,
    session_clouds,
)


def _cloud(xy: list[tuple[float, float]], z: float) -> np.ndarray:
    pts = np.zeros((len(xy), 4), np.float32)
    pts[:, :2] = xy
    pts[:, 2] = z
    return pts


class TestOccupancy:
    def test_counts_band_pixels_only(self) -> None:
        # cpu preset: 128 x 128 pixels of 0.6 m. Three points 1 m above ground in three
        # different pixels, two in one pixel, one below the band: 4 pixels of 16384.
        pts = _cloud([(1.0, 1.0), (5.0, 5.0), (-9.0, 3.0), (5.1, 5.1)], 0.5)
        pts = np.vstack([pts, _cloud([(10.0, 0.0), (12.0, 0.0)], -0.3)])
        pts[-1, 2] = 0.5  # the last one back into the band: 4 distinct pixels in all
        assert occupancy(pts, 0.5, "cpu") == pytest.approx(4 / 128**2)
        # wide preset: 0.3 m pixels, 256 x 256: (5.0, 5.0) and (5.1, 5.1) share a pixel too.
        assert occupancy(pts, 0.5, "wide") == pytest.approx(4 / 256**2)

    def test_stats_of_hand_made_scans(self) -> None:
        a = Cloud(_cloud([(3.0, 0.0), (7.0, 0.0), (15.0, 0.0)], 0.5), 0.5, np.array([1, 1, 0]))
        b = Cloud(_cloud([(50.0, 0.0)], 0.5), 0.5, np.array([1]))
        stats = realism_stats([a, b], "hand", "test", firings=2, lasers=2)
        assert stats.scans == 2 and stats.points_per_scan == 2.0
        # Ranges 3, 7, 15, 50 m: one in each of the bins 0-5, 5-10, 10-20 and 40-80.
        expected = np.histogram([3, 7, 15, 50], bins=RANGE_EDGES_M)[0] / 4
        np.testing.assert_allclose(stats.range_fraction, expected)
        # Lasers are ordered by the median elevation of their returns: laser 0 (15 m) below
        # laser 1 (3, 7, 50 m: median at 7 m). Laser 0 fired twice (2 scans) and returned
        # once; laser 1 three times of 4.
        assert stats.laser_rate == pytest.approx((0.25, 0.75))
        assert "hand" in render_table([stats])

    def test_no_scans_raise(self) -> None:
        with pytest.raises(ValueError, match="no scans"):
            realism_stats([], "empty", "none")

    def test_ground_offset_is_the_low_percentile(self) -> None:
        rng = np.random.default_rng(0)
        xy = rng.uniform(-20, 20, (5000, 2))
        pts = np.c_[xy, np.full(5000, -1.8), np.zeros(5000)].astype(np.float32)
        pts[::3, 2] = 2.0  # walls above
        assert ground_offset(pts) == pytest.approx(1.8, abs=1e-6)


class TestFiles:
    def test_ply_with_laser_numbers(self, tmp_path: Path) -> None:
        header = (
            "ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
            "property float y\nproperty float z\nproperty uchar intensity\n"
            "property ushort laser_number\nend_header\n"
        )
        rec = np.array(
            [(1.0, 2.0, 0.5, 10, 3), (4.0, 5.0, 1.0, 20, 7), (-3.0, 1.0, 0.2, 30, 31)],
            dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("i", "u1"), ("l", "<u2")],
        )
        path = tmp_path / "scan.ply"
        path.write_bytes(header.encode() + rec.tobytes())
        table = read_ply_vertices(path)
        assert table.dtype.names == ("x", "y", "z", "intensity", "laser_number")
        cloud = file_cloud(path, height_offset_m=1.0)
        np.testing.assert_array_equal(cloud.laser, [3, 7, 31])
        np.testing.assert_allclose(cloud.points[:, :3], [[1, 2, 0.5], [4, 5, 1], [-3, 1, 0.2]])

    def test_truncated_or_ascii_ply_is_refused_by_name(self, tmp_path: Path) -> None:
        path = tmp_path / "bad.ply"
        path.write_bytes(
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n"
        )
        with pytest.raises(ScanError, match="bad.ply.*binary little-endian"):
            read_ply_vertices(path)
        path.write_bytes(
            b"ply\nformat binary_little_endian 1.0\nelement vertex 9\nproperty float x\nend_header\n"
        )
        with pytest.raises(ScanError, match="truncated"):
            read_ply_vertices(path)

    def test_real_32_beam_sweep(self, shared_path: Callable[[str], Path]) -> None:
        path = next(shared_path("argoverse1_single_sweep").glob("*.ply"))
        cloud = file_cloud(path)
        assert len(cloud.points) == 91083 and cloud.laser is not None
        assert cloud.laser.min() == 0 and cloud.laser.max() == 31
        stats = realism_stats([cloud], "argoverse", "2x VLP-32C", firings=3600)
        # Measured once (issue 9): 4.9% of the cpu image is occupied in the band.
        assert 0.045 < stats.occupancy["cpu"] < 0.052


def test_session_clouds_of_the_tiny_world(tiny_world: Path) -> None:
    clouds = list(session_clouds(tiny_world, "2012-08-04", every=20))
    assert len(clouds) >= 5
    assert all(c.height_offset_m == 0.5 and c.laser is not None for c in clouds)
    stats = realism_stats(clouds, "tiny SU", "sim", firings=360)
    assert stats.points_per_scan > 3000 and 0.005 < stats.occupancy["cpu"] < 0.1
    assert stats.laser_rate is not None and max(stats.laser_rate) <= 1.0
