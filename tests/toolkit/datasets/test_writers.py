"""Sessions written in the readers' formats read back unchanged."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from toolkit.core.errors import ConfigError
from toolkit.core.geometry import planar_pose
from toolkit.datasets import open_session
from toolkit.datasets.writers import WRITERS, write_session


@pytest.mark.parametrize("fmt", sorted(WRITERS))
def test_round_trip(fmt: str, tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    clouds = [rng.normal(size=(200 + k, 4)).astype(np.float32) for k in range(3)]
    poses = np.stack([planar_pose(k * 1.5, -k, 0.3 * k, 1.2) for k in range(3)])
    stamps = [1_000_000, 1_100_000, 1_200_000]
    write_session(fmt, tmp_path, "s", clouds, poses, stamps)
    back = open_session(fmt, tmp_path, "s")
    assert len(back) == 3
    np.testing.assert_allclose(back.poses, poses, atol=1e-8)
    assert back.stamps.tolist() == stamps
    for k in range(3):
        np.testing.assert_array_equal(back[k].points, clouds[k])


def test_unknown_format_and_counts() -> None:
    with pytest.raises(ConfigError, match="cannot write format 'nclt'"):
        write_session("nclt", Path("x"), "s", [], np.zeros((0, 4, 4)), [])
    with pytest.raises(ConfigError, match="1 clouds, 0 poses"):
        write_session("kitti", Path("x"), "s", [np.zeros((1, 4))], np.zeros((0, 4, 4)), [])
