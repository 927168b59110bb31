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
