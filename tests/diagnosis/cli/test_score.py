"""``mapdiag score`` (diagnosis.cli.score)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from diagnosis.cli import main


def test_score_beats_random(
    detection: Path, stacks: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main(["-q", "score", str(detection), "--stacks", str(stacks), "--truth", "exact",
               "--no-progress"])  # fmt: skip
    assert rc == 0
    out = capsys.readouterr().out
    assert "positive rate" in out and "oracle" in out
    scores = json.loads((detection / "scores_exact.json").read_text())
    # Even a 2-epoch classifier's change maps rank changed cells above random.
    assert scores["cell"]["map"] > scores["cell"]["positive_rate"]
    assert 0 < scores["cell"]["positive_rate"] < 1
