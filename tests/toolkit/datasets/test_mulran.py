"""MulRan reader on small synthetic folders (no real MulRan data is shipped)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from toolkit.core.errors import DatasetError, ScanError
from toolkit.core.geometry import planar_pose
from toolkit.datasets import open_session
from toolkit.datasets.mulran import OUSTER_IN_BASE, base_from_ouster, nearest, read_global_pose

T0_NS = 1_561_000_444_390_857_630  # a real-looking MulRan stamp (ns; beyond float64's 2**53)
MS = 1_000_000  # ns


def write_mulran(
    root: Path,
    scans: dict[int, np.ndarray],
    poses: dict[int, np.ndarray],
    name: str = "KAIST01",
    scan_dir: str = "sensor_data/Ouster",
) -> dict[int, Path]:
    """``scans``: ns stamp -> float32 [N, 4] Ouster-frame cloud; ``poses``: ns -> T_world_base."""
    folder = root / name / scan_dir
    folder.mkdir(parents=True)
    paths = {}
    for t, pts in scans.items():
        paths[t] = folder / f"{t}.bin"
        np.asarray(pts, dtype="<f4").tofile(paths[t])
    lines = [f"{t}," + ",".join(f"{v:.10f}" for v in p[:3].ravel()) for t, p in poses.items()]
    (root / name / "global_pose.csv").write_text("\n".join(lines) + "\n")
    return paths


def cloud(*xyz: tuple[float, float, float]) -> np.ndarray:
    return np.array([[*p, 0.5] for p in xyz], dtype=np.float32)


class TestConversion:
    def test_points_rotate_into_base_axes(self, tmp_path: Path) -> None:
        write_mulran(tmp_path, {T0_NS: cloud((10, 0, 0), (0, 0, 5))}, {T0_NS: np.eye(4)})
        pts = open_session("mulran", tmp_path, "KAIST01")[0].points
        # yaw 179.6654 deg: the Ouster's +x looks backwards. (10, 0, 0) -> 10 (cos y, sin y, 0)
        # = (-9.99983, 0.05840, 0); roll/pitch of 1e-4 / 3e-4 deg move it by < 6e-5 m.
        np.testing.assert_allclose(pts[0, :3], [-9.99983, 0.05840, 0.0], atol=1e-4)
        np.testing.assert_allclose(pts[1, :3], [0, 0, 5], atol=1e-4)  # up stays up
        assert pts[0, 3] == pytest.approx(0.5)

    def test_exact_half_turn_override(self, tmp_path: Path) -> None:
        # Rz(180 deg): (x, y, z) -> (-x, -y, z); translation never touches points.
        T = planar_pose(1.0, 2.0, np.pi, z=3.0)
        write_mulran(tmp_path, {T0_NS: cloud((1, 2, 3))}, {T0_NS: np.eye(4)})
        s = open_session("mulran", tmp_path, "KAIST01", T_base_ouster=T)
        np.testing.assert_allclose(s[0].points[0, :3], [-1, -2, 3], atol=1e-6)
        np.testing.assert_allclose(s.poses[0], planar_pose(1.0, 2.0, 0.0, z=3.0), atol=1e-12)

    def test_pose_is_base_pose_times_ouster_offset(self, tmp_path: Path) -> None:
        # Base at (100, 200, 10) facing +y (yaw 90 deg): Rz(90) (a, b, c) = (-b, a, c), so the
        # sensor sits at (100 + 0.021, 200 + 1.7042, 10 + 1.8047) with the base's rotation.
        T_wb = planar_pose(100.0, 200.0, np.pi / 2, z=10.0)
        write_mulran(tmp_path, {T0_NS: cloud((10, 0, 0))}, {T0_NS: T_wb})
        s = open_session("mulran", tmp_path, "KAIST01")
        np.testing.assert_allclose(s.poses[0][:3, 3], [100.021, 201.7042, 11.8047], atol=1e-9)
        np.testing.assert_allclose(s.poses[0][:3, :3], T_wb[:3, :3], atol=1e-9)

    def test_world_points_equal_reference_chain(self, tmp_path: Path) -> None:
        # Reference: world = T_world_base @ T_base_ouster @ p_ouster.
        rng = np.random.default_rng(5)
        raw = np.column_stack([rng.uniform(-40, 40, (30, 3)), rng.uniform(0, 1, 30)])
        T_wb = planar_pose(351_000.0, 4_026_000.0, 0.7, z=19.5)
        write_mulran(tmp_path, {T0_NS: raw}, {T0_NS: T_wb})
        scan = open_session("mulran", tmp_path, "KAIST01")[0]
        ref = T_wb @ base_from_ouster() @ np.column_stack([raw[:, :3], np.ones(30)]).T
        np.testing.assert_allclose(scan.world_xyz(), ref[:3].T, atol=1e-4)
        assert OUSTER_IN_BASE[:3] == (1.7042, -0.021, 1.8047)


class TestStampsAndMatching:
    def test_nearest_pose_and_gap(self, tmp_path: Path) -> None:
        poses = {T0_NS + k * 100 * MS: planar_pose(float(k), 0, 0) for k in range(3)}
        scans = {T0_NS + 140 * MS: cloud((1, 0, 0)), T0_NS + 160 * MS: cloud((1, 0, 0))}
        late = T0_NS + 1000 * MS  # 0.8 s after the last pose row
        paths = write_mulran(tmp_path, scans | {late: cloud((1, 0, 0))}, poses)
        s = open_session("mulran", tmp_path, "KAIST01")
        # 140 ms -> row 1 (40 ms away), 160 ms -> row 2 (40 ms away); base x = row index.
        np.testing.assert_allclose(s.poses[:, 0, 3] - 1.7042, [1.0, 2.0], atol=1e-9)
        assert [k.path for k in s.skipped] == [paths[late]]
        with pytest.raises(ScanError, match=r"\d+.bin: nearest pose .* 0.800 s away"):
            open_session("mulran", tmp_path, "KAIST01", strict=True)
        assert len(open_session("mulran", tmp_path, "KAIST01", max_pose_gap_s=1.0)) == 3

    def test_ns_stamps_floor_to_microseconds(self, tmp_path: Path) -> None:
        write_mulran(tmp_path, {T0_NS: cloud((1, 0, 0))}, {T0_NS: np.eye(4)})
        assert open_session("mulran", tmp_path, "KAIST01").stamps.tolist() == [T0_NS // 1000]
        stamps, _ = read_global_pose(tmp_path / "KAIST01" / "global_pose.csv")
        assert stamps.dtype == np.int64 and stamps.tolist() == [T0_NS]  # exact, not via float

    @given(
        st.lists(st.integers(0, 10**12), min_size=1, max_size=30, unique=True),
        st.lists(st.integers(-(10**11), 2 * 10**12), min_size=1, max_size=30),
    )
    def test_nearest_matches_brute_force(self, stamps: list[int], query: list[int]) -> None:
        ref = np.sort(np.asarray(stamps, dtype=np.int64))
        q = np.asarray(query, dtype=np.int64)
        idx, gap = nearest(ref, q)
        brute = np.abs(ref[None, :] - q[:, None])
        np.testing.assert_array_equal(gap, brute.min(axis=1))
        np.testing.assert_array_equal(gap, np.abs(ref[idx] - q))


class TestBadInput:
    def test_truncated_scan(self, tmp_path: Path) -> None:
        paths = write_mulran(tmp_path, {T0_NS: cloud((1, 0, 0))}, {T0_NS: np.eye(4)})
        paths[T0_NS].write_bytes(b"\0" * 20)
        with pytest.raises(
            ScanError, match=rf"{T0_NS}.bin: size 20 B is not a multiple of the 16-byte"
        ):
            open_session("mulran", tmp_path, "KAIST01")[0]

    def test_nan_points(self, tmp_path: Path) -> None:
        bad = cloud((1, 0, 0), (np.nan, 0, 0), (np.inf, 1, 1))
        write_mulran(tmp_path, {T0_NS: bad}, {T0_NS: np.eye(4)})
        with pytest.raises(ScanError, match=r"2 of 3 points have NaN or infinite values"):
            open_session("mulran", tmp_path, "KAIST01")[0]

    def test_pose_file_with_wrong_columns(self, tmp_path: Path) -> None:
        write_mulran(tmp_path, {T0_NS: cloud((1, 0, 0))}, {T0_NS: np.eye(4)})
        (tmp_path / "KAIST01" / "global_pose.csv").write_text(f"{T0_NS},1,0,0,0,1,0\n")
        with pytest.raises(DatasetError, match=r"global_pose.csv: expected rows of 13"):
            open_session("mulran", tmp_path, "KAIST01")

    def test_missing_pose_file_and_explicit_one(self, tmp_path: Path) -> None:
        write_mulran(tmp_path, {T0_NS: cloud((1, 0, 0))}, {T0_NS: np.eye(4)})
        pose_csv = tmp_path / "KAIST01" / "global_pose.csv"
        pose_csv.rename(tmp_path / "gt.csv")
        with pytest.raises(DatasetError, match="global_pose.csv: MulRan pose file not found"):
            open_session("mulran", tmp_path, "KAIST01")
        assert len(open_session("mulran", tmp_path, "KAIST01", pose_file=tmp_path / "gt.csv")) == 1

    def test_unknown_layout_and_bad_names(self, tmp_path: Path) -> None:
        (tmp_path / "KAIST02" / "lidar").mkdir(parents=True)
        with pytest.raises(DatasetError, match=r"no MulRan scans \(looked for sensor_data/Ouster"):
            open_session("mulran", tmp_path, "KAIST02")
        write_mulran(tmp_path, {T0_NS: cloud((1, 0, 0))}, {T0_NS: np.eye(4)})
        (tmp_path / "KAIST01" / "sensor_data" / "Ouster" / "first.bin").write_bytes(b"")
        with pytest.raises(DatasetError, match="first.bin: file name is not a nanosecond"):
            open_session("mulran", tmp_path, "KAIST01")

    def test_extracted_layout_without_sensor_data(self, tmp_path: Path) -> None:
        write_mulran(
            tmp_path, {T0_NS: cloud((1, 0, 0))}, {T0_NS: np.eye(4)}, name="DCC01", scan_dir="Ouster"
        )
        assert len(open_session("mulran", tmp_path, "DCC01")) == 1
