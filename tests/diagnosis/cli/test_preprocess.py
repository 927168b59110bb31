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
