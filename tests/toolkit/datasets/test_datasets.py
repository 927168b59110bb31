"""Registry conformance: every format in READERS opens a tiny 3-scan fixture the same way.

Each format needs a writer in ``tests/fixtures/datasets.py``; a format registered without one
fails ``test_every_format_has_a_fixture``, so new readers are tested automatically (timm style).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from tests.fixtures.datasets import (
    WRITERS,
    tiny_clouds,
    truncate,
    write_kitti,
    write_mulran,
    write_pcd,
)
from toolkit.core.errors import ConfigError, DatasetError, ScanError
from toolkit.datasets import READERS, detect_format, list_sessions, open_session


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


# --------------------------------------------------------------------------- hints
def _message(call: object) -> str:
    with pytest.raises(DatasetError) as err:
        call()  # type: ignore[operator]
    return str(err.value)


def _library_only(message: str) -> None:
    """Library argument names appear only inside "(library: ...)", after a CLI-usable step."""
    outside = re.sub(r"\(library: [^()]*(\([^()]*\)[^()]*)*\)", "", message)
    for name in ("pose_file=", "without_poses=", "index_from=", "tr='"):
        assert name not in outside, message
    assert "(library: " in message


def test_reader_hints_say_what_a_cli_user_can_do(tmp_path: Path) -> None:
    """Regression: hints named library arguments with no CLI flag (`pass pose_file=...`,
    `without_poses=True`) as if they were the remedy."""
    kitti = tmp_path / "kitti"
    name, _ = write_kitti(kitti, tiny_clouds())
    (kitti / "poses" / f"{name}.txt").unlink()
    msg = _message(lambda: open_session("kitti", kitti, name))
    _library_only(msg)
    assert f"put the sequence's poses at {kitti / 'poses' / f'{name}.txt'}" in msg

    seq = kitti / "sequences" / name
    (seq / "a_poses.txt").write_text("")
    (seq / "b_poses.txt").write_text("")
    msg = _message(lambda: open_session("kitti", kitti, name))
    _library_only(msg)
    assert "rename the right one poses.txt" in msg

    (seq / "a_poses.txt").unlink()
    (seq / "b_poses.txt").unlink()
    seq.rename(kitti / "sequences" / "13")  # no calib.txt, and no Tr preset for sequence 13
    np.savetxt(kitti / "poses" / "13.txt", np.tile(np.eye(4)[:3].ravel(), (3, 1)))
    msg = _message(lambda: open_session("kitti", kitti, "13"))
    _library_only(msg)
    assert "copy the sequence's calib.txt" in msg

    pcd = tmp_path / "pcd"
    name, _ = write_pcd(pcd, tiny_clouds())
    (pcd / "poses.txt").unlink()
    msg = _message(lambda: open_session("pcd", pcd, name))
    _library_only(msg)
    assert f"put the session's poses at {pcd / name / 'poses.txt'}" in msg
    (pcd / name / "full1.pcd").rename(pcd / name / "scan2.pcd")  # pairs with row 2 too
    (pcd / "poses.txt").write_text("1,0,0,0\n0,1,0,0\n0,0,1,0\n0,0,0,1\n" * 3)
    msg = _message(lambda: open_session("pcd", pcd, name))
    _library_only(msg)
    assert "rename one of them" in msg

    mulran = tmp_path / "mulran"
    name, _ = write_mulran(mulran, tiny_clouds())
    (mulran / name / "global_pose.csv").unlink()
    msg = _message(lambda: open_session("mulran", mulran, name))
    _library_only(msg)
    assert f"put the sequence's global_pose.csv in {mulran / name}" in msg
