"""``mapdiag compare`` (diagnosis.cli.compare)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from diagnosis.change.detect import Detection
from diagnosis.cli import main

LIVE = "2012-03-31"


def test_compare_classifier_and_retrieval_on_the_same_images(
    stacks: Path,
    classifier: Path,
    descriptor: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """``mapdiag compare`` (asked for, missing): both localizers' change maps of one live
    session, scored side by side, with the per-image rank correlation of their maps."""
    from diagnosis.change.compare import map_rank_correlation

    rc = main(
        ["-q", "compare", str(stacks), "--live", LIVE, "--classifier", str(classifier),
         "--descriptor", str(descriptor), "--out", str(tmp_path), "--live-every", "10",
         "--wfm-windows", "8", "--device", "cpu", "--no-progress"]
    )  # fmt: skip
    assert rc == 0
    assert "rank correlation of the two change maps" in capsys.readouterr().out
    table = json.loads((tmp_path / "comparison.json").read_text())
    clf = Detection.load(tmp_path / "classifier" / "wfm")
    ret = Detection.load(tmp_path / "retrieval" / "wfm")
    assert np.array_equal(clf.image_ids, ret.image_ids)  # the same live images
    # The trained classifier's maps rank changed cells above random.
    assert table["classifier"]["cell_map"] > table["classifier"]["cell_positive_rate"]
    assert table["retrieval"]["cell_positive_rate"] == table["classifier"]["cell_positive_rate"]
    expected = np.nanmean(map_rank_correlation(clf.maps, ret.maps))
    assert table["map_rank_correlation"] == pytest.approx(expected)
    assert -1.0 <= table["map_rank_correlation"] <= 1.0


def test_compare_with_the_dufomap_peer(
    stacks: Path,
    classifier: Path,
    descriptor: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """``--peer dufomap``: DUFOMap's change maps of the same live images scored beside both
    localizers (no top-1: it asks no localizer)."""
    rc = main(
        ["-q", "compare", str(stacks), "--live", LIVE, "--classifier", str(classifier),
         "--descriptor", str(descriptor), "--out", str(tmp_path), "--live-every", "20",
         "--wfm-windows", "8", "--device", "cpu", "--no-progress", "--peer", "dufomap"]
    )  # fmt: skip
    assert rc == 0
    assert "\ndufomap           -" in capsys.readouterr().out
    table = json.loads((tmp_path / "comparison.json").read_text())
    peer = Detection.load(tmp_path / "dufomap")
    clf = Detection.load(tmp_path / "classifier" / "wfm")
    assert np.array_equal(peer.image_ids, clf.image_ids)
    assert table["dufomap"]["top1"] is None
    assert table["dufomap"]["cell_positive_rate"] == table["classifier"]["cell_positive_rate"]
    assert table["dufomap"]["cell_map"] > 1.5 * table["dufomap"]["cell_positive_rate"]
