"""Registry conformance: every format in READERS opens a tiny 3-scan fixture the same way.

Each format needs a writer below; a format registered without one fails
``test_every_format_has_a_fixture``, so new readers are tested automatically (timm style).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

from toolkit.core.errors import ConfigError, DatasetError, ScanError
from toolkit.core.geometry import planar_pose
from toolkit.datasets import READERS, detect_format, list_sessions, open_session
from toolkit.datasets.nclt import write_groundtruth, write_velodyne_sync

STAMPS_US = np.array([1_000_000, 1_100_000, 1_200_000], dtype=np.int64)


def tiny_clouds(n: int = 50, count: int = 3, seed: int = 0) -> list[np.ndarray]:
    """``count`` float32 [n, 4] clouds inside every format's range (NCLT: [-100, 227] m)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        xyz = rng.uniform([-20, -20, -2], [20, 20, 5], size=(n, 3))
        out.append(np.column_stack([xyz, rng.integers(0, 255, n)]).astype(np.float32))
    return out


def write_nclt(
    root: Path, clouds: list[np.ndarray], stamps: np.ndarray = STAMPS_US
) -> tuple[str, list[Path]]:
    name = "2012-01-22"
    paths = []
    for stamp, c in zip(stamps, clouds):
        path = root / name / "velodyne_sync" / f"{stamp}.bin"
        write_velodyne_sync(path, c[:, :3], c[:, 3], np.zeros(len(c)))
        paths.append(path)
    gt_t = np.arange(stamps[0] - 100_000, stamps[-1] + 100_001, 100_000)  # 10 Hz, around
    gt_path = root / "ground_truth" / f"groundtruth_{name}.csv"
    write_groundtruth(gt_path, gt_t, np.stack([np.eye(4)] * len(gt_t)))
    return name, paths


def write_kitti(
    root: Path, clouds: list[np.ndarray], stamps: np.ndarray = STAMPS_US
) -> tuple[str, list[Path]]:
    name = "05"
    paths = []
    for k, c in enumerate(clouds):
        path = root / "sequences" / name / "velodyne" / f"{k:06d}.bin"
        path.parent.mkdir(parents=True, exist_ok=True)
        c.astype("<f4").tofile(path)
        paths.append(path)
    rows = [np.concatenate([[t / 1e6], np.eye(4)[:3].ravel()]) for t in stamps]
    (root / "poses").mkdir()
    np.savetxt(root / "poses" / f"{name}.txt", np.asarray(rows))
    return name, paths


def write_mulran(
    root: Path, clouds: list[np.ndarray], stamps: np.ndarray = STAMPS_US
) -> tuple[str, list[Path]]:
    name = "KAIST01"
    paths = []
    ns = stamps * 1000 + 1_561_000_000_000_000_000
    for t, c in zip(ns, clouds):
        path = root / name / "sensor_data" / "Ouster" / f"{t}.bin"
        path.parent.mkdir(parents=True, exist_ok=True)
        c.astype("<f4").tofile(path)
        paths.append(path)
    lines = [f"{t}," + ",".join(map(str, np.eye(4)[:3].ravel())) for t in ns]
    (root / name / "global_pose.csv").write_text("\n".join(lines) + "\n")
    return name, paths


def write_pcd(
    root: Path, clouds: list[np.ndarray], stamps: np.ndarray = STAMPS_US
) -> tuple[str, list[Path]]:
    name = "scans"
    paths = []
    (root / name).mkdir(parents=True)
    for k, c in enumerate(clouds):
        cloud = o3d.t.geometry.PointCloud(
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(c[:, :3]))
        )
        cloud.point.intensity = o3d.core.Tensor.from_numpy(np.ascontiguousarray(c[:, 3:4]))
        path = root / name / f"full{k}.pcd"
        o3d.t.io.write_point_cloud(path, cloud)
        paths.append(path)
    blocks = []
    for k, t in enumerate(stamps):
        pose = planar_pose(float(k), 0.0, 0.0)
        pose[3, 3] = t / 1e6  # BALM's row 3 = [0, 0, 0, timestamp_s]
        blocks.append(pose)
    np.savetxt(root / "poses.txt", np.concatenate(blocks), delimiter=",")
    return name, paths


#: format -> writer(root, clouds, stamps=STAMPS_US) -> (session name, scan paths).
WRITERS: dict[str, Callable[..., tuple[str, list[Path]]]] = {
    "nclt": write_nclt,
    "kitti": write_kitti,
    "mulran": write_mulran,
    "pcd": write_pcd,
}


def truncate(path: Path) -> None:
    """Cut a file mid-record: every format must notice (odd size, or a short binary body)."""
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2 + 3])


def test_every_format_has_a_fixture() -> None:
    assert set(WRITERS) == set(READERS)


@pytest.fixture(params=sorted(READERS))
def fmt(request: pytest.FixtureRequest) -> str:
    return str(request.param)


def test_opens_tiny_fixture(fmt: str, tmp_path: Path) -> None:
    clouds = tiny_clouds()
    name, paths = WRITERS[fmt](tmp_path, clouds)
    session = open_session(fmt, tmp_path, name)
    assert len(session) == 3
    assert session.format == fmt and session.name == name
    assert session.paths == paths
    assert session.poses.dtype == np.float64 and session.poses.shape == (3, 4, 4)
    assert session.stamps.dtype == np.int64 and np.all(np.diff(session.stamps) > 0)
    np.testing.assert_allclose(session.poses[:, 3], np.tile([0, 0, 0, 1.0], (3, 1)))
    for i, scan in enumerate(session):
        assert scan.points.dtype == np.float32 and scan.points.shape == (50, 4)
        assert np.isfinite(scan.points).all()
        np.testing.assert_array_equal(scan.pose, session.poses[i])
        assert scan.stamp == session.stamps[i] and scan.path == paths[i]
    assert session.skipped == []
    assert name in list_sessions(fmt, tmp_path)


def test_detect_format_finds_the_writer_layout(fmt: str, tmp_path: Path) -> None:
    WRITERS[fmt](tmp_path, tiny_clouds())
    assert detect_format(tmp_path) == fmt


def test_corrupt_scan_is_skipped_and_strict_raises(fmt: str, tmp_path: Path) -> None:
    name, paths = WRITERS[fmt](tmp_path, tiny_clouds())
    truncate(paths[1])
    session = open_session(fmt, tmp_path, name)
    scans = list(session)
    assert [s.path for s in scans] == [paths[0], paths[2]]
    assert len(session.skipped) == 1 and session.skipped[0].path == paths[1]
    strict = open_session(fmt, tmp_path, name, strict=True)
    with pytest.raises(ScanError, match=paths[1].name):
        list(strict)


def test_empty_scan_raises_naming_it(fmt: str, tmp_path: Path) -> None:
    name, paths = WRITERS[fmt](tmp_path, tiny_clouds())
    paths[2].write_bytes(b"")
    session = open_session(fmt, tmp_path, name)
    with pytest.raises(ScanError, match=paths[2].name) as err:
        session[2]
    assert err.value.path == paths[2]


def test_unknown_option_lists_valid_ones(fmt: str, tmp_path: Path) -> None:
    name, _ = WRITERS[fmt](tmp_path, tiny_clouds())
    with pytest.raises(ConfigError, match=r"no option\(s\) \['strickt'\]; valid options: .*strict"):
        open_session(fmt, tmp_path, name, strickt=True)


def test_unknown_session_is_a_dataset_error(fmt: str, tmp_path: Path) -> None:
    WRITERS[fmt](tmp_path, tiny_clouds())
    with pytest.raises(DatasetError, match="no-such-session"):
        open_session(fmt, tmp_path, "no-such-session")


def test_unknown_format() -> None:
    with pytest.raises(ConfigError, match="unknown dataset format 'lasfile'"):
        open_session("lasfile", ".", "x")
