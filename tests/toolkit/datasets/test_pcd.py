"""PCD / PLY folder reader: read_cloud, pose-file layouts, pairing by name, real BALM/Argoverse."""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from scipy.spatial import cKDTree

from toolkit.core.errors import DatasetError, ScanError
from toolkit.core.geometry import invert, planar_pose, transform_points, yaw_of
from toolkit.datasets import open_session
from toolkit.datasets.pcd import cloud_index, read_cloud, read_pose_file


def write_cloud(
    path: Path, xyz: np.ndarray, intensity: np.ndarray | None = None, *, ascii: bool = False
) -> Path:
    cloud = o3d.t.geometry.PointCloud(o3d.core.Tensor.from_numpy(np.asarray(xyz, dtype=np.float32)))
    if intensity is not None:
        cloud.point.intensity = o3d.core.Tensor.from_numpy(
            np.asarray(intensity, np.float32).reshape(-1, 1)
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    assert o3d.t.io.write_point_cloud(path, cloud, write_ascii=ascii)
    return path


def balm_pose_text(poses: list[np.ndarray], times_s: list[float]) -> str:
    """BALM alidarPose.csv: 4 lines per scan, rows 0-2 [R | t], row 3 [0, 0, 0, t_s],
    comma separated with a trailing comma."""
    lines = []
    for pose, t in zip(poses, times_s):
        block = pose.copy()
        block[3, 3] = t
        lines += [",".join(f"{v:.6f}" for v in row) + "," for row in block]
    return "\n".join(lines) + "\n"


XYZ = np.array([[1.0, 2.0, 3.0], [-4.5, 0.25, -1.5], [30.0, -20.0, 0.0]])


class TestReadCloud:
    @pytest.mark.parametrize(
        ("suffix", "ascii"), [(".pcd", False), (".pcd", True), (".ply", False)]
    )
    def test_keeps_xyz_and_intensity(self, tmp_path: Path, suffix: str, ascii: bool) -> None:
        path = write_cloud(tmp_path / f"a{suffix}", XYZ, np.array([10.0, 2000.0, 0.5]), ascii=ascii)
        out = read_cloud(path)
        assert out.dtype == np.float32 and out.shape == (3, 4)
        np.testing.assert_allclose(out[:, :3], XYZ, atol=1e-6)
        np.testing.assert_allclose(out[:, 3], [10.0, 2000.0, 0.5], atol=1e-5)

    def test_no_intensity_gives_zeros(self, tmp_path: Path) -> None:
        out = read_cloud(write_cloud(tmp_path / "a.ply", XYZ))
        np.testing.assert_array_equal(out[:, 3], 0.0)

    def test_nan_point(self, tmp_path: Path) -> None:
        path = write_cloud(tmp_path / "a.pcd", np.vstack([XYZ, [np.nan, 0, 0]]), np.ones(4))
        with pytest.raises(ScanError, match=r"a.pcd: 1 of 4 points have NaN or infinite"):
            read_cloud(path)

    def test_truncated_and_garbage(self, tmp_path: Path) -> None:
        path = write_cloud(tmp_path / "t.pcd", np.random.default_rng(0).normal(size=(500, 3)))
        path.write_bytes(path.read_bytes()[:-100])
        with pytest.raises(ScanError, match="t.pcd: open3d read no points"):
            read_cloud(path)
        (tmp_path / "g.ply").write_bytes(b"not a ply file")
        with pytest.raises(ScanError, match="g.ply: open3d read no points"):
            read_cloud(tmp_path / "g.ply")

    def test_missing_and_wrong_suffix(self, tmp_path: Path) -> None:
        with pytest.raises(ScanError, match="nope.pcd: file not found"):
            read_cloud(tmp_path / "nope.pcd")
        with pytest.raises(ScanError, match=r"a.las: not a point cloud file"):
            read_cloud(tmp_path / "a.las")


class TestPoseFile:
    def test_balm_blocks_with_timestamps(self, tmp_path: Path) -> None:
        poses = [planar_pose(1.0, 2.0, 0.5, z=3.0), planar_pose(-1.0, 0.0, -0.25)]
        (tmp_path / "p.csv").write_text(balm_pose_text(poses, [1630577758.56949, 1630577759.0]))
        got, times = read_pose_file(tmp_path / "p.csv")
        np.testing.assert_allclose(got, poses, atol=1e-6)  # row 3 restored to [0, 0, 0, 1]
        assert times is not None
        np.testing.assert_allclose(times, [1630577758.56949, 1630577759.0], rtol=0, atol=1e-6)

    def test_homogeneous_blocks_have_no_times(self, tmp_path: Path) -> None:
        np.savetxt(tmp_path / "p.txt", np.concatenate([np.eye(4), planar_pose(5, 0, 0)]))
        got, times = read_pose_file(tmp_path / "p.txt")
        assert times is None and got.shape == (2, 4, 4)
        assert got[1, 0, 3] == 5.0

    def test_16_12_and_13_per_line(self, tmp_path: Path) -> None:
        pose = planar_pose(7.0, -3.0, 1.0)
        np.savetxt(tmp_path / "a.txt", pose.reshape(1, 16))
        np.savetxt(tmp_path / "b.txt", pose[:3].reshape(1, 12), delimiter=",")
        np.savetxt(tmp_path / "c.txt", np.concatenate([[2.5], pose[:3].ravel()])[None])
        for name in ("a.txt", "b.txt", "c.txt"):
            np.testing.assert_allclose(read_pose_file(tmp_path / name)[0][0], pose, atol=1e-12)
        assert read_pose_file(tmp_path / "c.txt")[1] == pytest.approx([2.5])

    @pytest.mark.parametrize(
        ("text", "match"),
        [
            ("1,0,0,0,\n0,1,0,0,\n0,0,1,0,\n", "3 lines is not a multiple of 4"),
            ("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 1 0 1\n", r"pose 0 has last row \[0.0, 1.0, 0.0, 1.0\]"),
            ("1 2 3 4 5\n", r"got \[5\]"),
            ("", "got no rows"),
        ],
    )
    def test_bad_pose_files(self, tmp_path: Path, text: str, match: str) -> None:
        (tmp_path / "p.txt").write_text(text)
        with pytest.raises(DatasetError, match=match):
            read_pose_file(tmp_path / "p.txt")

    def test_non_finite_pose_is_all_nan(self, tmp_path: Path) -> None:
        (tmp_path / "p.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1 inf\n0 0 0 1\n" * 2)
        (tmp_path / "q.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1 3\n0 0 0 1\n")
        poses, times = read_pose_file(tmp_path / "p.txt")
        assert np.isnan(poses).all() and times is None
        assert read_pose_file(tmp_path / "q.txt")[0][0, 2, 3] == 3.0

    def test_cloud_index(self) -> None:
        assert cloud_index(Path("full112.pcd")) == 112
        assert cloud_index(Path("scan_000112.ply")) == 112
        assert cloud_index(Path("run2_0007.pcd")) == 7  # the last number counts
        with pytest.raises(DatasetError, match=r"abc.pcd: no number in the file name"):
            cloud_index(Path("abc.pcd"))


POSES = [planar_pose(float(k), 0.0, 0.1 * k) for k in range(6)]


class TestOpenPcd:
    def write(self, root: Path, indices: tuple[int, ...], pose_dir: Path | None = None) -> None:
        for k in indices:
            write_cloud(root / "scans" / f"full{k}.pcd", XYZ + k, np.full(3, k))
        text = balm_pose_text(POSES, [100.0 + 0.5 * k for k in range(6)])
        ((pose_dir or root) / "alidarPose.csv").write_text(text)

    def test_sparse_subset_pairs_by_name(self, tmp_path: Path) -> None:
        self.write(tmp_path, (1, 4, 10))  # no row 10 in a 6-pose file
        s = open_session("pcd", tmp_path, "scans")
        assert [p.name for p in s.paths] == ["full1.pcd", "full4.pcd"]
        np.testing.assert_allclose(s.poses, [POSES[1], POSES[4]], atol=1e-6)
        assert s.stamps.tolist() == [100_500_000, 102_000_000]  # 100.5 s, 102.0 s
        assert [k.path.name for k in s.skipped] == ["full10.pcd"]
        with pytest.raises(ScanError, match=r"full10.pcd: no pose row 10 in alidarPose.csv"):
            open_session("pcd", tmp_path, "scans", strict=True)

    def test_points_unchanged_and_world_is_R_p_plus_t(self, tmp_path: Path) -> None:
        self.write(tmp_path, (4,))
        session = open_session("pcd", tmp_path, "scans")
        scan = session[0]
        np.testing.assert_allclose(scan.xyz, XYZ + 4, atol=1e-6)
        R, t = session.poses[0][:3, :3], session.poses[0][:3, 3]
        np.testing.assert_allclose(scan.world_xyz(), (XYZ + 4) @ R.T + t, atol=1e-5)

    def test_pose_file_in_session_folder_and_explicit(self, tmp_path: Path) -> None:
        self.write(tmp_path, (0, 1), pose_dir=tmp_path / "scans")
        assert len(open_session("pcd", tmp_path, "scans")) == 2
        (tmp_path / "scans" / "alidarPose.csv").rename(tmp_path / "traj.dat")
        with pytest.raises(DatasetError, match=r"no pose file \(looked for .*without_poses=True"):
            open_session("pcd", tmp_path, "scans")
        s = open_session("pcd", tmp_path, "scans", pose_file="traj.dat")  # relative to root
        np.testing.assert_allclose(s.positions[:, 0], [0, 1], atol=1e-6)

    def test_ambiguous_pose_files(self, tmp_path: Path) -> None:
        self.write(tmp_path, (0,))
        (tmp_path / "alidarPose.csv").rename(tmp_path / "gps_pose.txt")
        (tmp_path / "odom_pose.csv").write_text("")
        with pytest.raises(DatasetError, match=r"several pose files .*library: pose_file="):
            open_session("pcd", tmp_path, "scans")

    def test_index_from_order_and_duplicates(self, tmp_path: Path) -> None:
        self.write(tmp_path, (3, 5))
        write_cloud(tmp_path / "scans" / "scan5.pcd", XYZ)
        with pytest.raises(DatasetError, match=r"pair with the same pose row 5"):
            open_session("pcd", tmp_path, "scans")
        s = open_session("pcd", tmp_path, "scans", index_from="order")
        assert [p.name for p in s.paths] == ["full3.pcd", "full5.pcd", "scan5.pcd"]
        np.testing.assert_allclose(s.positions[:, 0], [0, 1, 2], atol=1e-6)

    def test_without_poses_orders_by_name_number(self, tmp_path: Path) -> None:
        for k in (20, 3):
            write_cloud(tmp_path / "run" / f"c_{k}.ply", XYZ)
        s = open_session("pcd", tmp_path, "run", without_poses=True, scan_period_s=0.5)
        assert [p.name for p in s.paths] == ["c_3.ply", "c_20.ply"]
        assert s.stamps.tolist() == [0, 500_000]
        np.testing.assert_array_equal(s.poses, np.tile(np.eye(4), (2, 1, 1)))

    def test_no_clouds_in_folder(self, tmp_path: Path) -> None:
        (tmp_path / "scans").mkdir()
        (tmp_path / "scans" / "readme.txt").write_text("x")
        with pytest.raises(DatasetError, match=r"scans: no .pcd or .ply files"):
            open_session("pcd", tmp_path, "scans")


def overlap(target: np.ndarray, source: np.ndarray, T_target_source: np.ndarray) -> float:
    """Fraction of (every 5th) source point within 0.1 m of a target point after the move."""
    moved = transform_points(T_target_source, source[::5].astype(np.float64))
    return float((cKDTree(target).query(moved)[0] < 0.1).mean())


class TestRealData:
    def test_balm_subset(self, shared_path: Callable[[str], Path]) -> None:
        root = shared_path("balm_realworld_subset")
        s = open_session("pcd", root, "scans")  # alidarPose.csv beside scans/
        explicit = open_session("pcd", root, "scans", pose_file=root / "alidarPose.csv")
        np.testing.assert_array_equal(s.poses, explicit.poses)
        # SOURCE.md lists n= per file; every file must read with exactly that many points.
        expected = {
            m.group(1): int(m.group(2))
            for m in re.finditer(
                r"scans/(full\d+)\.pcd \(.*?\): n=(\d+)", (root / "SOURCE.md").read_text()
            )
        }
        assert len(expected) == 27 and len(s) == 27
        assert {p.stem for p in s.paths} == set(expected)
        for scan in s:
            assert scan.path is not None and len(scan.points) == expected[scan.path.stem]
            assert scan.points[:, 3].max() > 255  # float intensity (~0..2000) kept
        assert s.stamps[0] == 1630577758569490 and s.stamps[-1] == 1630577846568556
        assert np.all(np.diff(s.stamps) > 0) and not s.skipped

    def test_balm_poses_align_40_41(self, shared_path: Callable[[str], Path]) -> None:
        root = shared_path("balm_realworld_subset")
        s = open_session("pcd", root, "scans")
        i = [p.name for p in s.paths].index("full40.pcd")
        a, b = s[i].xyz, s[i + 1].xyz
        rel = invert(s.poses[i]) @ s.poses[i + 1]
        # SOURCE.md: |t_rel| = 0.51 m, yaw_rel = -6.0 deg, overlap 0.81 vs identity 0.19
        assert np.linalg.norm(rel[:3, 3]) == pytest.approx(0.51, abs=0.01)
        assert np.degrees(yaw_of(rel)) == pytest.approx(-6.0, abs=0.1)
        posed, ident = overlap(a, b, rel), overlap(a, b, np.eye(4))
        assert posed > 0.7 and posed > ident + 0.4, (posed, ident)

    def test_argoverse_ply(self, shared_path: Callable[[str], Path]) -> None:
        folder = shared_path("argoverse1_single_sweep")
        (path,) = folder.glob("*.ply")
        pts = read_cloud(path)
        # SOURCE.md: n=91083 x[-215.6,218.1] y[-170.5,78.4] z[-3.36,90.37], uchar intensity
        assert pts.shape == (91083, 4) and pts.dtype == np.float32
        np.testing.assert_allclose(pts[:, :3].min(0), [-215.6, -170.5, -3.36], atol=0.05)
        np.testing.assert_allclose(pts[:, :3].max(0), [218.1, 78.4, 90.37], atol=0.05)
        assert pts[:, 3].max() > 0 and pts[:, 3].max() <= 255
        assert np.array_equal(pts[:, 3], np.round(pts[:, 3]))  # uint8 values kept as stored
        with pytest.raises(DatasetError, match="no pose file"):
            open_session("pcd", folder.parent, folder.name)
        s = open_session("pcd", folder.parent, folder.name, without_poses=True)
        assert len(s) == 1 and s.stamps.tolist() == [0]
