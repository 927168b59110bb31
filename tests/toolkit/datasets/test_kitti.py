"""KITTI odometry reader: bins, pose files, Tr conventions, layouts, real sequence 09."""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from toolkit.core.errors import ConfigError, DatasetError, ScanError
from toolkit.core.geometry import invert, rpy_to_matrix, transform_points, yaw_of
from toolkit.datasets import open_session
from toolkit.datasets.kitti import (
    FRAME_PERIOD_US,
    TR_SEQ_00_02,
    TR_SEQ_04_12,
    lidar_poses,
    read_bin,
    read_calib_tr,
    read_pose_table,
    tr_matrix,
)
from toolkit.datasets.scan import Scan

# The nominal KITTI axes: cam = R velo with velo x fwd -> cam z, velo y left -> cam -x,
# velo z up -> cam -y (devkit readme), no offset.
AXES_TR = (0, -1, 0, 0, 0, 0, -1, 0, 1, 0, 0, 0)


def write_sequence(
    root: Path,
    name: str = "04",
    frames: tuple[int, ...] = (0, 1, 2),
    *,
    layout: str = "standard",
    cam_poses: np.ndarray | None = None,
    times_col: bool = False,
    calib: tuple[float, ...] | None = AXES_TR,
    times_txt: list[float] | None = None,
    pose_path: Path | None = None,
) -> list[Path]:
    """A small KITTI sequence; ``cam_poses`` default: cam0 moving 1 m per frame along z."""
    seq = root / "sequences" / name if layout == "standard" else root / name
    (seq / "velodyne").mkdir(parents=True)
    paths = []
    rng = np.random.default_rng(1)
    for f in frames:
        path = seq / "velodyne" / f"{f:06d}.bin"
        rng.uniform(-10, 10, (20, 4)).astype("<f4").tofile(path)
        paths.append(path)
    if cam_poses is None:
        cam_poses = np.tile(np.eye(4), (max(frames) + 1, 1, 1))
        cam_poses[:, 2, 3] = np.arange(len(cam_poses))
    rows = cam_poses[:, :3, :].reshape(len(cam_poses), 12)
    if times_col:
        rows = np.column_stack([np.arange(len(rows)) * 0.1037, rows])
    if pose_path is None:
        pose_path = root / "poses" / f"{name}.txt" if layout == "standard" else seq / "poses.txt"
    pose_path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(pose_path, rows)
    if calib is not None:
        (seq / "calib.txt").write_text(
            "P0: 1 0 0 0 0 1 0 0 0 0 1 0\nTr: " + " ".join(map(str, calib))
        )
    if times_txt is not None:
        (seq / "times.txt").write_text("".join(f"{t:e}\n" for t in times_txt))
    return paths


class TestReadBin:
    def test_values_and_shape(self, tmp_path: Path) -> None:
        pts = np.array([[1.5, -2.0, 0.25, 0.5], [80.0, 0.0, -1.73, 0.0]], dtype="<f4")
        pts.tofile(tmp_path / "000000.bin")
        out = read_bin(tmp_path / "000000.bin")
        assert out.dtype == np.float32 and out.shape == (2, 4)
        np.testing.assert_array_equal(out, pts)

    def test_odd_size_names_file(self, tmp_path: Path) -> None:
        path = tmp_path / "000007.bin"
        path.write_bytes(b"\0" * 36)  # 2 records + 4 bytes
        with pytest.raises(ScanError, match=r"000007.bin: size 36 B is not a multiple of the 16"):
            read_bin(path)


class TestPoseFiles:
    def test_12_and_13_columns_commas_and_trailing_commas(self, tmp_path: Path) -> None:
        row = "1 0 0 5 0 1 0 6 0 0 1 7"
        (tmp_path / "a.txt").write_text(f"{row}\n\n{row}\n")
        (tmp_path / "b.txt").write_text("0.5," + row.replace(" ", ",") + ",\n")
        poses, times = read_pose_table(tmp_path / "a.txt")
        assert poses.shape == (2, 4, 4) and times is None
        np.testing.assert_array_equal(poses[1, :3, 3], [5, 6, 7])
        np.testing.assert_array_equal(poses[1, 3], [0, 0, 0, 1])
        poses, times = read_pose_table(tmp_path / "b.txt")
        assert times is not None and times.tolist() == [0.5]
        np.testing.assert_array_equal(poses[0, :3, 3], [5, 6, 7])

    @pytest.mark.parametrize(
        ("text", "match"),
        [
            ("1 2 3\n", r"12 \(3x4 pose\) or 13 .* got \[3\]"),
            ("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0\n", r"got \[3, 12\]"),
            ("1 0 0 x 0 1 0 0 0 0 1 0\n", "line 1 is not a row of numbers"),
            ("\n", "no rows"),
        ],
    )
    def test_bad_pose_files(self, tmp_path: Path, text: str, match: str) -> None:
        (tmp_path / "p.txt").write_text(text)
        with pytest.raises(DatasetError, match=match):
            read_pose_table(tmp_path / "p.txt")

    def test_non_finite_line_is_a_frame_without_pose(self, tmp_path: Path) -> None:
        # One NaN row used to reject the whole file; now only its frame has no pose.
        (tmp_path / "p.txt").write_text("1 0 0 nan 0 1 0 0 0 0 1 0\n1 0 0 2 0 1 0 0 0 0 1 0\n")
        poses, _ = read_pose_table(tmp_path / "p.txt")
        assert np.isnan(poses[0]).all() and poses[1, 0, 3] == 2.0

    def test_missing_tr_line(self, tmp_path: Path) -> None:
        (tmp_path / "calib.txt").write_text("P0: 1 2 3\n")
        with pytest.raises(DatasetError, match="calib.txt: no 'Tr:' line"):
            read_calib_tr(tmp_path / "calib.txt")


class TestLidarPoses:
    def test_camera_forward_is_lidar_x(self) -> None:
        # inv(Tr) P Tr p = R^T (R p + (0, 0, 1)) = p + R^T e_z = p + (1, 0, 0): forward.
        cam = np.eye(4)
        cam[2, 3] = 1.0
        out = lidar_poses(cam[None], tr_matrix(AXES_TR))[0]
        np.testing.assert_allclose(out, np.eye(4) + np.outer([1, 0, 0, 0], [0, 0, 0, 1]))

    def test_camera_turn_right_is_negative_lidar_yaw(self) -> None:
        # A rotation by +0.3 rad about the camera y axis (pointing down) turns z (forward)
        # towards +x (right): a right turn, i.e. yaw -0.3 about the LiDAR z (up) axis.
        cam = np.eye(4)
        cam[:3, :3] = rpy_to_matrix(0.0, 0.3, 0.0)  # Ry(0.3)
        out = lidar_poses(cam[None], tr_matrix(AXES_TR))[0]
        np.testing.assert_allclose(out[:3, :3], rpy_to_matrix(0, 0, -0.3), atol=1e-12)

    def test_equals_reference_definition(self) -> None:
        rng = np.random.default_rng(3)
        cams = np.tile(np.eye(4), (4, 1, 1))
        for c in cams:
            c[:3, :3] = rpy_to_matrix(*rng.uniform(-1, 1, 3))
            c[:3, 3] = rng.uniform(-50, 50, 3)
        tr = tr_matrix(TR_SEQ_04_12)
        expected = [np.linalg.inv(tr) @ c @ tr for c in cams]
        np.testing.assert_allclose(lidar_poses(cams, tr), expected, atol=1e-9)


class TestLayouts:
    def test_standard_layout_calib_and_frame_stamps(self, tmp_path: Path) -> None:
        paths = write_sequence(tmp_path)
        s = open_session("kitti", tmp_path, "04")
        assert s.paths == paths
        np.testing.assert_allclose(s.positions, [[0, 0, 0], [1, 0, 0], [2, 0, 0]], atol=1e-12)
        assert s.stamps.tolist() == [0, FRAME_PERIOD_US, 2 * FRAME_PERIOD_US]

    def test_points_are_unchanged(self, tmp_path: Path) -> None:
        paths = write_sequence(tmp_path)
        scan = open_session("kitti", tmp_path, "04")[1]
        np.testing.assert_array_equal(scan.points, np.fromfile(paths[1], "<f4").reshape(-1, 4))

    def test_flat_layout_sparse_frames_and_time_column(self, tmp_path: Path) -> None:
        write_sequence(tmp_path, "seq", (3, 10), layout="flat", times_col=True)
        s = open_session("kitti", tmp_path, "seq")
        np.testing.assert_allclose(s.positions[:, 0], [3, 10])  # row = frame from the name
        assert s.stamps.tolist() == [311100, 1037000]  # 3 * 0.1037 s, 10 * 0.1037 s

    def test_flat_layout_pose_file_in_root(self, tmp_path: Path) -> None:
        write_sequence(tmp_path, "run1", layout="flat", pose_path=tmp_path / "run1.txt")
        assert len(open_session("kitti", tmp_path, "run1")) == 3

    def test_times_txt_wins_over_time_column(self, tmp_path: Path) -> None:
        write_sequence(tmp_path, times_col=True, times_txt=[0.0, 0.25, 0.5000006])
        assert open_session("kitti", tmp_path, "04").stamps.tolist() == [0, 250000, 500001]

    def test_explicit_pose_file(self, tmp_path: Path) -> None:
        write_sequence(tmp_path, "s", layout="flat", pose_path=tmp_path / "gt" / "mine.txt")
        with pytest.raises(DatasetError, match="no KITTI pose file"):
            open_session("kitti", tmp_path, "s")
        assert len(open_session("kitti", tmp_path, "s", pose_file="gt/mine.txt")) == 3
        with pytest.raises(DatasetError, match="nope.txt: pose_file not found"):
            open_session("kitti", tmp_path, "s", pose_file="nope.txt")

    def test_missing_pose_row_is_skipped_or_raises(self, tmp_path: Path) -> None:
        cams = np.tile(np.eye(4), (2, 1, 1))
        paths = write_sequence(tmp_path, cam_poses=cams)  # 3 scans, 2 pose rows
        s = open_session("kitti", tmp_path, "04")
        assert len(s) == 2 and [k.path for k in s.skipped] == [paths[2]]
        with pytest.raises(ScanError, match=r"000002.bin: no pose row 2 in 04.txt \(2 rows\)"):
            open_session("kitti", tmp_path, "04", strict=True)

    def test_no_pose_file_unless_without_poses(self, tmp_path: Path) -> None:
        write_sequence(tmp_path, "x", layout="flat")
        (tmp_path / "x" / "poses.txt").unlink()
        with pytest.raises(DatasetError, match=r"no KITTI pose file \(looked for .*without_poses"):
            open_session("kitti", tmp_path, "x")
        s = open_session("kitti", tmp_path, "x", without_poses=True)
        np.testing.assert_array_equal(s.poses, np.tile(np.eye(4), (3, 1, 1)))

    def test_several_candidate_pose_files(self, tmp_path: Path) -> None:
        write_sequence(tmp_path, "x", layout="flat", pose_path=tmp_path / "x" / "a_poses.txt")
        (tmp_path / "x" / "b_poses.txt").write_text("")
        with pytest.raises(DatasetError, match=r"several pose files .*a_poses.txt.*pose_file="):
            open_session("kitti", tmp_path, "x")

    def test_unknown_layout(self, tmp_path: Path) -> None:
        (tmp_path / "09" / "lidar").mkdir(parents=True)
        with pytest.raises(DatasetError, match=r"no KITTI sequence '09' \(looked for sequences/09"):
            open_session("kitti", tmp_path, "09")

    def test_bad_frame_name(self, tmp_path: Path) -> None:
        write_sequence(tmp_path)
        (tmp_path / "sequences" / "04" / "velodyne" / "scan_a.bin").write_bytes(b"")
        with pytest.raises(DatasetError, match="scan_a.bin: file name is not a KITTI frame"):
            open_session("kitti", tmp_path, "04")


class TestTrChoice:
    @pytest.mark.parametrize(("name", "preset"), [("00", TR_SEQ_00_02), ("07", TR_SEQ_04_12)])
    def test_preset_by_sequence_without_calib(
        self, tmp_path: Path, name: str, preset: tuple[float, ...]
    ) -> None:
        cams = np.tile(np.eye(4), (3, 1, 1))
        cams[1, 2, 3] = 1.0
        write_sequence(tmp_path, name, calib=None, cam_poses=cams)
        got = open_session("kitti", tmp_path, name).poses[1]
        np.testing.assert_allclose(got, lidar_poses(cams[1:2], tr_matrix(preset))[0])

    def test_sequence_03_needs_an_explicit_choice(self, tmp_path: Path) -> None:
        write_sequence(tmp_path, "03", calib=None)
        with pytest.raises(DatasetError, match=r"calib.txt: not found .*library: tr='00-02'"):
            open_session("kitti", tmp_path, "03")
        assert len(open_session("kitti", tmp_path, "03", tr="00-02")) == 3
        with pytest.raises(DatasetError, match="calib.txt: not found"):
            open_session("kitti", tmp_path, "03", tr="calib")

    def test_explicit_preset_overrides_calib_and_identity_keeps_poses(self, tmp_path: Path) -> None:
        write_sequence(tmp_path)  # calib.txt holds AXES_TR: poses move along lidar x
        s = open_session("kitti", tmp_path, "04", tr="identity")
        np.testing.assert_allclose(s.positions[2], [0, 0, 2])  # the camera-frame numbers
        s = open_session("kitti", tmp_path, "04", tr="04-12")
        np.testing.assert_allclose(s.positions[2], [2, 0, 0], atol=0.02)  # ~ the nominal axes

    def test_bad_tr_value(self, tmp_path: Path) -> None:
        write_sequence(tmp_path)
        with pytest.raises(ConfigError, match=r"tr='05-12' is not a Tr choice; valid: \['auto'"):
            open_session("kitti", tmp_path, "04", tr="05-12")


SEQ09 = "kitti09_seq09_f3_f10-14"


def nonground_overlap(target: Scan, source: Scan, T_target_source: np.ndarray) -> float:
    """Fraction of source non-ground points (z > -1.4 m; the sensor is ~1.73 m above the road)
    within 0.1 m of a target non-ground point after moving them by ``T_target_source``."""
    tgt = target.xyz[target.xyz[:, 2] > -1.4]
    src = source.xyz[source.xyz[:, 2] > -1.4][::5]
    dist, _ = cKDTree(tgt).query(transform_points(T_target_source, src.astype(np.float64)))
    return float((dist < 0.1).mean())


class TestRealKitti:
    def test_reference_tr_constants(self, shared_path: Callable[[str], Path]) -> None:
        np.testing.assert_array_equal(
            read_calib_tr(shared_path(SEQ09) / "calib.txt"), tr_matrix(TR_SEQ_04_12)
        )
        text = shared_path("kitti00_gt_poses/SOURCE.md").read_text()
        quoted = re.search(r'"Tr: ([-\d.e\s]+)"', text)
        assert quoted is not None
        assert tuple(float(v) for v in quoted.group(1).split()) == TR_SEQ_00_02

    def test_seq09_opens_and_moves_forward(self, shared_path: Callable[[str], Path]) -> None:
        root = shared_path(SEQ09).parent
        s = open_session("kitti", root, SEQ09)  # finds poses_09_timestamped.txt (*poses*.txt)
        explicit = open_session("kitti", root, SEQ09, pose_file="poses_09_timestamped.txt")
        np.testing.assert_array_equal(s.poses, explicit.poses)
        assert [p.name for p in s.paths] == [f"{f:06d}.bin" for f in (3, 10, 11, 12, 13, 14)]
        # SOURCE.md: t[0..2] = 0, 0.103755, 0.207355 s; frame 10 is ~1.036 s
        assert s.stamps[1] == 1036104 and np.all(np.diff(s.stamps) > 0)
        counts = {"000003": 126700, "000010": 126720, "000011": 126694, "000012": 126736}
        counts |= {"000013": 126763, "000014": 126809}  # SOURCE.md "n=" per file
        for scan in s:
            assert scan.path is not None and len(scan.points) == counts[scan.path.stem]
            assert 0.0 <= scan.points[:, 3].min() and scan.points[:, 3].max() <= 1.0
        rel = invert(s.poses[1:5]) @ s.poses[2:6]  # frames 10->11 ... 13->14
        step = np.linalg.norm(rel[:, :3, 3], axis=1)
        assert np.all((step > 0.38) & (step < 0.42)), step  # SOURCE.md: 0.385 ... 0.417 m
        assert np.all(rel[:, 0, 3] > 0.95 * step)  # mostly along +x (forward)
        assert np.all(np.abs(rel[:, 2, 3]) < 0.01)  # z nearly constant
        assert np.all(np.abs(np.degrees(yaw_of(rel))) < 1.5)  # SOURCE.md: 0.9 ... 1.2 deg

    def test_seq09_poses_align_scans(self, shared_path: Callable[[str], Path]) -> None:
        root = shared_path(SEQ09).parent
        s = open_session("kitti", root, SEQ09)
        s3, s10, s11 = s[0], s[1], s[2]
        posed = nonground_overlap(s10, s11, invert(s.poses[1]) @ s.poses[2])
        ident = nonground_overlap(s10, s11, np.eye(4))
        assert posed > 0.6 and posed > ident + 0.2, (posed, ident)  # SOURCE.md: 0.77
        posed = nonground_overlap(s10, s3, invert(s.poses[1]) @ s.poses[0])
        assert posed > nonground_overlap(s10, s3, np.eye(4)) + 0.2  # SOURCE.md 0.68 vs 0.24

    def test_unposed_folder(self, shared_path: Callable[[str], Path]) -> None:
        folder = shared_path("kitti_hdl64_f0-5_f15")
        with pytest.raises(DatasetError, match=r"no KITTI pose file \(looked for .*poses.txt"):
            open_session("kitti", folder.parent, folder.name)
        s = open_session("kitti", folder.parent, folder.name, without_poses=True)
        assert s.stamps.tolist() == [0, 100000, 200000, 300000, 400000, 500000, 1500000]
        counts = [124668, 124605, 124478, 124167, 123969, 123924, 121023]  # SOURCE.md
        assert [len(scan.points) for scan in s] == counts

    def test_kitti00_ground_truth_file(self, shared_path: Callable[[str], Path]) -> None:
        cams, times = read_pose_table(shared_path("kitti00_gt_poses/00.csv"))
        assert cams.shape == (4541, 4, 4) and times is None
        np.testing.assert_allclose(cams[-1, :3, 3], [-5.58, -3.56, 96.96], atol=0.005)
        # In the LiDAR frame (Tr of 00-02) the drive is z-up: heights vary ~20 m over a
        # ~560 m wide area, while in camera coordinates "up" is -y and "forward" z.
        pos = lidar_poses(cams, tr_matrix(TR_SEQ_00_02))[:, :3, 3]
        assert np.ptp(pos[:, 2]) < 0.05 * min(np.ptp(pos[:, 0]), np.ptp(pos[:, 1]))
        np.testing.assert_allclose(pos[-1], cams[-1, [2, 0, 1], 3] * [1, -1, -1], atol=1.0)
