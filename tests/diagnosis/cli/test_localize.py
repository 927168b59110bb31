"""``mapdiag localize`` (diagnosis.cli.localize)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from diagnosis.cli import main

LIVE = "2012-03-31"


def test_localize_tables(
    stacks: Path, classifier: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out_json = tmp_path / "loc.json"
    rc = main(
        ["-q", "localize", str(stacks), "--classifier", str(classifier), "--device", "cpu",
         "--json", str(out_json)]
    )  # fmt: skip
    assert rc == 0
    assert "classifier place accuracy" in capsys.readouterr().out
    report = json.loads(out_json.read_text())
    assert set(report["classifier"]) == {"2012-01-22 held-out", LIVE, "2012-08-04", "2012-11-17"}
    assert all(0.0 <= r["top1"] <= r["top5"] <= 1.0 for r in report["classifier"].values())
