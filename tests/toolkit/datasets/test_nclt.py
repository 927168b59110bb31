"""NCLT reader/writer: encoding, frames, pose conversion and interpolation, bad input."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from toolkit.core.errors import ScanError
from toolkit.core.geometry import pose_from_xyz_rpy, yaw_of
from toolkit.datasets import open_session
from toolkit.datasets.nclt import (
    RECORD,
    VELODYNE_IN_BODY,
    read_velodyne_hits,
    read_velodyne_sync,
    write_groundtruth,
    write_velodyne_sync,
)

DATE = "2012-01-22"


def write_scan(root: Path, utime: int, xyz_velodyne: np.ndarray) -> Path:
    path = root / DATE / "velodyne_sync" / f"{utime}.bin"
    xyz = np.asarray(xyz_velodyne, dtype=np.float64)
    write_velodyne_sync(path, xyz, np.full(len(xyz), 7), np.arange(len(xyz)) % 32)
    return path


def write_gt(root: Path, rows: list[tuple[int, float, float, float, float, float, float]]) -> None:
    """Ground truth rows (utime, x, y, z, roll, pitch, yaw) in NED, as NCLT stores them."""
    utime = np.array([r[0] for r in rows])
    poses = np.stack([pose_from_xyz_rpy(*r[1:]) for r in rows])
    write_groundtruth(root / "ground_truth" / f"groundtruth_{DATE}.csv", utime, poses)


class TestEncoding:
    # Grid values (multiples of 0.005 m above -100 m): raw = (v + 100) / 0.005 exactly.
    # 63.84 -> 32768 (the first raw value a signed int16 read gets wrong), 70 -> 34000,
    # 150 -> 50000, 227.675 -> 65535 (the largest encodable coordinate), -100 -> 0.
    XYZ = np.array([[70.0, 150.0, 227.675], [63.84, -100.0, 0.0], [-12.345, 5.0, 63.835]])
    RAW = np.array([[34000, 50000, 65535], [32768, 0, 20000], [17531, 21000, 32767]])

    def test_far_coordinates_round_trip_exactly(self, tmp_path: Path) -> None:
        path = tmp_path / "1000.bin"
        write_velodyne_sync(path, self.XYZ, np.array([0, 128, 255]), np.array([0, 5, 31]))
        raw = np.fromfile(path, dtype=RECORD)
        np.testing.assert_array_equal(np.stack([raw["x"], raw["y"], raw["z"]], 1), self.RAW)
        assert (raw["x"] > 32767).any()
        out = read_velodyne_sync(path)
        assert out.dtype == np.float32 and out.shape == (3, 5)
        np.testing.assert_array_equal(out[:, :3], self.XYZ.astype(np.float32))
        np.testing.assert_array_equal(out[:, 3], [0, 128, 255])
        np.testing.assert_array_equal(out[:, 4], [0, 5, 31])

    def test_regression_signed_int16_read_corrupts_coordinates_above_63_84m(
        self, tmp_path: Path
    ) -> None:
        """Bug of a popular NCLT loader: ``np.int16`` fields. 70 m = raw 34000 reads as
        34000 - 65536 = -31536 -> -31536 * 0.005 - 100 = -257.68 m. Our reader is unsigned."""
        path = tmp_path / "1000.bin"
        write_velodyne_sync(path, self.XYZ[:1], np.zeros(1), np.zeros(1))
        signed = np.fromfile(path, dtype="<i2")[:3] * 0.005 - 100.0
        np.testing.assert_allclose(signed, [-257.68, -177.68, -100.005])
        np.testing.assert_array_equal(
            read_velodyne_sync(path)[0, :3], self.XYZ[0].astype(np.float32)
        )

    def test_out_of_range_coordinate_is_refused(self, tmp_path: Path) -> None:
        with pytest.raises(ValueError, match=r"outside the NCLT range \[-100.0, 227.675\]"):
            write_velodyne_sync(
                tmp_path / "1.bin", np.array([[0, 0, 230.0]]), np.zeros(1), np.zeros(1)
            )

    def test_truncated_file_names_it(self, tmp_path: Path) -> None:
        path = tmp_path / "1000.bin"
        write_velodyne_sync(path, self.XYZ, np.zeros(3), np.zeros(3))
        path.write_bytes(path.read_bytes()[:-3])  # 21 bytes: not a multiple of 8
        with pytest.raises(ScanError, match=r"1000.bin: size 21 B is not a multiple of the 8"):
            read_velodyne_sync(path)


class TestFrames:
    def test_velodyne_point_maps_to_z_up_body_frame(self, tmp_path: Path) -> None:
        write_gt(tmp_path, [(900_000, 0, 0, 0, 0, 0, 0), (1_100_000, 0, 0, 0, 0, 0, 0)])
        velo = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -5.0], [10.0, 0.0, 0.0]])
        write_scan(tmp_path, 1_000_000, velo)
        pts = open_session("nclt", tmp_path, DATE)[0].points

        # Velodyne origin: T_body_velodyne's translation (0.002, -0.004, -0.957) in NED, flipped
        # by F = diag(1, -1, -1): (0.002, 0.004, 0.957); the sensor is 0.957 m above the body.
        np.testing.assert_allclose(pts[0, :3], [0.002, 0.004, 0.957], atol=1e-6)
        # Velodyne z points down, so (0, 0, -5) is 5 m above the sensor. Body = t - 5 R[:, 2]
        # with R[:, 2] = (cy sp cr + sy sr, sy sp cr - cy sr, cp cr), (r, p, y) the calibration;
        # z-up = F body = (0.002 - 5 R02, 0.004 + 5 R12, 0.957 + 5 R22).
        r, p, y = np.radians(VELODYNE_IN_BODY[3:])
        cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
        r02, r12, r22 = cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr
        expected = [0.002 - 5 * r02, 0.004 + 5 * r12, 0.957 + 5 * r22]
        np.testing.assert_allclose(pts[1, :3], expected, atol=1e-5)
        assert pts[1, 2] > 5.9  # above the robot: z > 0 in our frame (5.957 m)
        # Velodyne x (yaw -90.703 deg): R[:, 0] = (cy cp, sy cp, -sp) ~ (-0.0123, -0.9999, -0.0029)
        # in NED -> F: (-0.0123, +0.9999, +0.0029): 10 m along it lands ~10 m to the left.
        expected_x = [0.002 + 10 * cy * cp, 0.004 - 10 * sy * cp, 0.957 + 10 * sp]
        np.testing.assert_allclose(pts[2, :3], expected_x, atol=1e-5)
        np.testing.assert_allclose(pts[2, :3], [-0.121, 10.003, 0.986], atol=2e-3)
        np.testing.assert_array_equal(pts[:, 3], 7.0)

    def test_ned_yaw_90_faces_east_which_is_minus_y(self, tmp_path: Path) -> None:
        # NED yaw +90 deg turns body x from north to east. Our world is x north, y west, z up
        # (F = diag(1, -1, -1)), so east is -y: the sensor x axis must be (0, -1, 0).
        # Position: 10 m north, 20 m east, 3 m up (z = -3 in NED) -> (10, -20, 3).
        yaw = np.pi / 2
        write_gt(tmp_path, [(900_000, 10, 20, -3, 0, 0, yaw), (1_100_000, 10, 20, -3, 0, 0, yaw)])
        write_scan(tmp_path, 1_000_000, np.zeros((1, 3)))
        pose = open_session("nclt", tmp_path, DATE).poses[0]
        np.testing.assert_allclose(pose[:3, 0], [0, -1, 0], atol=1e-9)
        np.testing.assert_allclose(pose[:3, 2], [0, 0, 1], atol=1e-9)
        np.testing.assert_allclose(pose[:3, 3], [10, -20, 3], atol=1e-6)
        np.testing.assert_allclose(yaw_of(pose), -np.pi / 2, atol=1e-9)

    def test_pose_interpolated_halfway(self, tmp_path: Path) -> None:
        # Rows at 1.0 s (origin, yaw 0) and 1.2 s (2 m north, 4 m east, yaw 0.2); the scan at
        # 1.1 s is halfway: NED (1, 2, 0), yaw 0.1 -> z-up (1, -2, 0), yaw -0.1 (F negates yaw).
        write_gt(tmp_path, [(1_000_000, 0, 0, 0, 0, 0, 0), (1_200_000, 2, 4, 0, 0, 0, 0.2)])
        write_scan(tmp_path, 1_100_000, np.zeros((1, 3)))
        pose = open_session("nclt", tmp_path, DATE).poses[0]
        np.testing.assert_allclose(pose[:3, 3], [1, -2, 0], atol=1e-6)
        np.testing.assert_allclose(yaw_of(pose), -0.1, atol=1e-6)


class TestSessionBadInput:
    def test_scan_outside_ground_truth_is_skipped(self, tmp_path: Path) -> None:
        write_gt(tmp_path, [(1_000_000, 0, 0, 0, 0, 0, 0), (1_200_000, 1, 0, 0, 0, 0, 0)])
        write_scan(tmp_path, 1_100_000, np.zeros((1, 3)))
        late = write_scan(tmp_path, 5_000_000, np.zeros((1, 3)))
        session = open_session("nclt", tmp_path, DATE)
        assert len(session) == 1 and session.stamps.tolist() == [1_100_000]
        assert [s.path for s in session.skipped] == [late]
        assert "no ground-truth pose" in session.skipped[0].reason
        with pytest.raises(ScanError, match=r"5000000.bin: no ground-truth pose within 0.5 s"):
            open_session("nclt", tmp_path, DATE, strict=True)

    def test_truncated_scan_is_skipped_in_iteration(self, tmp_path: Path) -> None:
        write_gt(tmp_path, [(900_000, 0, 0, 0, 0, 0, 0), (1_300_000, 0, 0, 0, 0, 0, 0)])
        write_scan(tmp_path, 1_000_000, np.zeros((2, 3)))
        bad = write_scan(tmp_path, 1_100_000, np.zeros((2, 3)))
        bad.write_bytes(bad.read_bytes()[:13])
        session = open_session("nclt", tmp_path, DATE)
        assert len(list(session)) == 1 and session.skipped[0].path == bad
        with pytest.raises(ScanError, match="1100000.bin: size 13 B"):
            list(open_session("nclt", tmp_path, DATE, strict=True))


def hits_packet(utime: int, raw: list[tuple[int, int, int, int, int]], magic: int = 44444) -> bytes:
    """A velodyne_hits.bin packet by hand: 4 x uint16 magic, uint32 count, uint64 utime,
    4 padding bytes (24 B), then 8-byte records (uint16 x, y, z, uint8 intensity, laser)."""
    head = struct.pack("<4HIQ4x", magic, magic, magic, magic, len(raw), utime)
    return head + b"".join(struct.pack("<3H2B", *r) for r in raw)


class TestVelodyneHits:
    def test_two_packets(self, tmp_path: Path) -> None:
        path = tmp_path / "velodyne_hits.bin"
        # raw 20000 -> 0 m, 34000 -> 70 m, 0 -> -100 m, 65535 -> 227.675 m
        p1 = hits_packet(1000, [(20000, 34000, 0, 9, 3), (65535, 20000, 20000, 200, 31)])
        p2 = hits_packet(2000, [(20200, 19800, 20000, 1, 0)])
        path.write_bytes(p1 + p2)
        packets = list(read_velodyne_hits(path))
        assert [t for t, _ in packets] == [1000, 2000]
        np.testing.assert_allclose(
            packets[0][1], np.array([[0, 70, -100, 9, 3], [227.675, 0, 0, 200, 31]]), atol=1e-4
        )
        np.testing.assert_allclose(packets[1][1], [[1.0, -1.0, 0, 1, 0]], atol=1e-4)

    def test_bad_magic_names_file_and_byte(self, tmp_path: Path) -> None:
        path = tmp_path / "velodyne_hits.bin"
        path.write_bytes(hits_packet(1000, [(1, 2, 3, 4, 5)]) + hits_packet(2000, [], magic=4444))
        with pytest.raises(ScanError, match=r"velodyne_hits.bin: bad packet magic at byte 32"):
            list(read_velodyne_hits(path))

    def test_count_past_end_of_file(self, tmp_path: Path) -> None:
        path = tmp_path / "velodyne_hits.bin"
        path.write_bytes(hits_packet(1000, [(1, 2, 3, 4, 5)] * 3)[:-8])
        with pytest.raises(ScanError, match="claims 3 hits past the end of file"):
            list(read_velodyne_hits(path))

    def test_truncated_header(self, tmp_path: Path) -> None:
        path = tmp_path / "velodyne_hits.bin"
        path.write_bytes(hits_packet(1000, [(1, 2, 3, 4, 5)]) + b"\x9c\xad" * 5)
        with pytest.raises(ScanError, match="truncated packet header at byte 32"):
            list(read_velodyne_hits(path))

    def test_regression_empty_hits_file_names_it(self, tmp_path: Path) -> None:
        """np.memmap raised a bare ValueError ("cannot mmap an empty file") naming no file."""
        path = tmp_path / "velodyne_hits.bin"
        path.write_bytes(b"")
        with pytest.raises(ScanError, match=r"velodyne_hits.bin: empty file"):
            list(read_velodyne_hits(path))
