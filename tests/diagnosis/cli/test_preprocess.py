"""``mapdiag preprocess`` (diagnosis.cli.preprocess)."""

from __future__ import annotations

from pathlib import Path

import pytest

from diagnosis.cli import main

LIVE = "2012-03-31"


def test_preprocess_skips_up_to_date_stacks(
    tiny_world: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before = (tiny_world / "stacks" / "cpu" / LIVE / "images.npy").stat().st_mtime_ns
    assert main(["-q", "preprocess", str(tiny_world), "--no-progress"]) == 0
    assert (tiny_world / "stacks" / "cpu" / LIVE / "images.npy").stat().st_mtime_ns == before
    out = capsys.readouterr().out
    assert "128x128 px at 0.6 m" in out and "places" in out


def test_preprocess_above_each_scans_terrain(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """--terrain-cell-m: the stacks record the terrain band (no height offset), and on the
    hand-made world's flat ground the images are the sensor band's at its height."""
    from tests.fixtures.paste import SENSOR_HEIGHT_M, paste_world
    from toolkit.image.stacks import ImageStack

    data = paste_world(tmp_path / "world")
    args = ["-q", "preprocess", str(data), "--no-progress", "--map-session", "map",
            "--places-min-images", "1"]  # fmt: skip
    assert main([*args, "--out", str(tmp_path / "terrain"), "--terrain-cell-m", "2"]) == 0
    assert "heights above each scan's terrain on 2 m cells" in capsys.readouterr().out
    sensor_height = ["--height-offset-m", str(SENSOR_HEIGHT_M)]
    assert main([*args, "--out", str(tmp_path / "sensor"), *sensor_height]) == 0
    terrain, sensor = (
        ImageStack(tmp_path / "terrain" / "live"),
        ImageStack(tmp_path / "sensor" / "live"),
    )
    assert terrain.bev is not None and terrain.bev.terrain_cell_m == 2.0
    assert terrain.bev.height_offset_m == 0.0
    same = (terrain.images[:] > 0) == (sensor.images[:] > 0)
    assert terrain.images[:].any() and same.mean() > 0.99
    assert main([*args, "--terrain-cell-m", "2", *sensor_height]) == 2  # refused: both
