"""``mapdiag multimap`` (diagnosis.cli.multimap)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from diagnosis.cli import main

LIVE = "2012-03-31"


def test_multimap_flags_follow_the_table(
    stacks: Path, classifier: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``mapdiag multimap`` (a command for multi-map mutual diagnosis did not exist): one
    classifier per session, the same held-out queries to all, the place x map table."""
    rc = main(
        ["-q", "multimap", str(stacks), "--classifier", str(classifier), "--out", str(tmp_path),
         "--finetune-epochs", "1", "--device", "cpu", "--no-progress"]
    )  # fmt: skip
    assert rc == 0
    assert "flagged for re-survey" in capsys.readouterr().out
    result = json.loads((tmp_path / "multimap.json").read_text())
    assert result["maps"] == ["2012-01-22", LIVE, "2012-08-04", "2012-11-17"]
    assert result["query_set"] == "2012-01-22 held-out"
    table, counts = np.array(result["inconsistency"]), np.array(result["counts"])
    assert table.shape == (len(result["places"]), 4) and ((table >= 0) & (table <= 1)).all()
    flagged = {(p, m) for p, m in result["flagged"]}
    rule = {
        (result["places"][k], result["maps"][j])
        for k, j in zip(*np.nonzero(table > 0.5))
        if counts[k] >= 3
    }
    assert flagged == rule  # MultiMapConfig defaults: threshold 0.5, 3 queries
