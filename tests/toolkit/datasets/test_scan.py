"""Session: the poses it is given are checked, naming the scan."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.fixtures.datasets import (
    STAMPS_US,
)
from toolkit.core.errors import DatasetError
from toolkit.datasets.scan import Session


def test_a_session_refuses_non_finite_and_far_poses_naming_the_scan(tmp_path: Path) -> None:
    paths = [tmp_path / "a.bin", tmp_path / "b.bin"]
    poses = np.stack([np.eye(4)] * 2)
    poses[1, 0, 3] = 2e7
    with pytest.raises(DatasetError, match=r"session s: scan .*b.bin: pose position x, y, z = 2e"):
        Session("s", "test", paths, STAMPS_US[:2], poses, np.load)
    poses[1, 0, 3] = np.nan
    with pytest.raises(DatasetError, match=r"session s: the pose of scan .*b.bin has NaN"):
        Session("s", "test", paths, STAMPS_US[:2], poses, np.load)


def test_read_without_labels_leaves_the_object_ids_file_unread(tmp_path: Path) -> None:
    points = np.arange(12, dtype=np.float32).reshape(3, 4)
    path = tmp_path / "a.npy"
    np.save(path, points)
    opened: list[Path] = []

    def ids(p: Path) -> np.ndarray:
        opened.append(p)
        return np.array([0, 7, 7], dtype=np.int64)

    session = Session("s", "test", [path], STAMPS_US[:1], np.eye(4)[None], np.load, load_labels=ids)
    bare = session.read(0, labels=False)
    assert bare.labels is None and opened == []
    np.testing.assert_array_equal(bare.points, points)
    full = session[0]
    assert full.labels is not None and full.labels.tolist() == [0, 7, 7] and opened == [path]
    np.testing.assert_array_equal(full.points, bare.points)
    assert [i for i, s in session.iter_indexed(labels=False) if s.labels is None] == [0]
