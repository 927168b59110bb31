"""``mapdiag info`` (diagnosis.cli.info)."""

from __future__ import annotations

from pathlib import Path

import pytest

from diagnosis.cli import main


def test_info(tiny_world: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", str(tiny_world)]) == 0
    out = capsys.readouterr().out
    assert "format nclt" in out and "2012-01-22" in out and "2012-11-17" in out
    # The map season is driven 3 times in the tiny world (one line per session).
    line = next(row for row in out.splitlines() if row.startswith("2012-01-22"))
    assert line.split()[2] == "3"
