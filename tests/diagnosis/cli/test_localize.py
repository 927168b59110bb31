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


def test_refine_method_is_wired(stacks: Path, descriptor: Path, tmp_path: Path) -> None:
    """--refine --refine-method kiss-icp runs and reports every query set (the 1-epoch test
    descriptor retrieves the wrong places, so nothing here says the poses improve: see
    tests/diagnosis/localizer/test_localization.py for that)."""
    index = tmp_path / "index"
    assert main(["-q", "index", str(stacks), "--checkpoint", str(descriptor), "--out",
                 str(index), "--device", "cpu"]) == 0  # fmt: skip
    out_json = tmp_path / "loc.json"
    rc = main(
        ["-q", "localize", str(stacks), "--descriptor", str(descriptor), "--index", str(index),
         "--device", "cpu", "--no-baselines", "--refine", "--refine-queries", "2",
         "--refine-method", "kiss-icp", "--json", str(out_json), "--no-progress"]
    )  # fmt: skip
    assert rc == 0
    refined = json.loads(out_json.read_text())["refinement"]
    assert set(refined) == {"2012-01-22 held-out", LIVE, "2012-08-04", "2012-11-17"}
    assert all(r["n"] == 2 for r in refined.values())
    with pytest.raises(SystemExit) as usage:  # argparse's own refusal of a method it lacks
        main(["-q", "localize", str(stacks), "--descriptor", str(descriptor), "--index",
              str(index), "--refine-method", "gicp"])  # fmt: skip
    assert usage.value.code == 2
