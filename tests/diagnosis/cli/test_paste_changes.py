"""``mapdiag paste-changes``: its scan lists, its refusals, and a real KITTI session pasted and
carried through preprocess, train-classifier, detect and score --truth exact unchanged."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from diagnosis.cli import main
from diagnosis.cli.paste_changes import scan_list
from toolkit.core.io import read_json

DATA = Path(__file__).resolve().parents[3].parent / "shared" / "data"
KITTI = "kitti09_seq09_f3_f10-14"


def test_scan_lists() -> None:
    assert scan_list("0,2,4") == [0, 2, 4]
    assert scan_list("0:6:2") == [0, 2, 4]
    assert scan_list("1:3, 7") == [1, 2, 7]
    for bad in ("x", "1:2:3:4", "", "-1"):
        with pytest.raises(argparse.ArgumentTypeError):
            scan_list(bad)


def test_refusals_name_what_is_wrong(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "in").mkdir()
    rc = main(["paste-changes", str(tmp_path / "in"), "--out", str(tmp_path / "o")])
    assert rc == 2 and "no known dataset layout" in capsys.readouterr().err
    rc = main(
        ["paste-changes", str(tmp_path / "in"), "--out", str(tmp_path / "o"), "--map-name", "paste"]
    )
    assert rc == 2 and "--map-name 'paste': not a usable session name" in capsys.readouterr().err


@pytest.mark.skipif(
    not (DATA / KITTI / "velodyne").is_dir(), reason=f"the real KITTI 09 frames are not in {DATA}"
)
def test_a_real_kitti_session_flows_through_score(tmp_path: Path) -> None:
    out, stacks, clf, det = (tmp_path / n for n in ("pasted", "stacks", "clf", "det"))
    steps = [
        ["paste-changes", str(DATA), "--session", KITTI, "--out", str(out), "--map-scans", "1,3,5",
         "--live-scans", "2,4", "--added", "2", "--removed", "2", "--seed", "3"],
        ["preprocess", str(out), "--out", str(stacks), "--map-session", "map",
         "--places-min-images", "1", "--no-progress"],
        ["train-classifier", str(stacks), "--out", str(clf), "--train-epochs", "1",
         "--train-batch-size", "2", "--split-test-traversals", "0", "--train-device", "cpu",
         "--no-progress"],
        ["detect", str(stacks), "--live", "live", "--checkpoint", str(clf / "best.safetensors"),
         "--out", str(det), "--live-every", "1", "--wfm-windows", "8",
         "--wfm-evidence-twins", "2", "--device", "cpu", "--no-progress"],
        ["score", str(det), "--stacks", str(stacks), "--truth", "exact", "--no-progress"],
    ]  # fmt: skip
    for argv in steps:
        assert main(["-q", *argv]) == 0, argv
    meta = read_json(out / "paste.json")
    assert meta["data_format"] == "kitti" and len(meta["objects"]) >= 2
    scores = read_json(det / "scores_exact.json")
    assert scores["images"] == 2 and scores["cell"]["images_scored"] == 2
    # the pasted objects are the truth: a few percent of the occupied cells, all found by
    # the map twins on consecutive frames (far above the positive rate, random's AP)
    assert 0 < scores["cell"]["positive_rate"] < 0.2
    assert scores["cell"]["map"] > 3 * scores["cell"]["positive_rate"]
    assert scores["point"]["changed_points"] > 0
