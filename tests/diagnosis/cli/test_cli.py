"""End to end, one test per CLI step on the tiny synthetic world (shared, made once)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from diagnosis.change.detect import Detection
from diagnosis.cli import COMMANDS, main

ROOT = Path(__file__).resolve().parents[3]
LIVE = "2012-03-31"


@pytest.fixture(scope="module")
def stacks(tiny_world: Path) -> Path:
    return tiny_world / "stacks" / "cpu"


@pytest.fixture(scope="module")
def classifier(stacks: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("clf")
    rc = main(
        ["-q", "train-classifier", str(stacks), "--out", str(run), "--train-epochs", "2",
         "--width", "8", "--train-device", "cpu", "--no-progress"]
    )  # fmt: skip
    assert rc == 0
    return run / "best.safetensors"


@pytest.fixture(scope="module")
def detection(stacks: Path, classifier: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("det")
    rc = main(
        ["-q", "detect", str(stacks), "--live", LIVE, "--checkpoint", str(classifier),
         "--out", str(out), "--live-every", "10", "--wfm-windows", "8", "--device", "cpu",
         "--no-progress"]
    )  # fmt: skip
    assert rc == 0
    return out


def test_help_lists_every_command(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in COMMANDS)


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_command_has_help(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    """Regression: ``mapdiag demo|detect|score --help`` crashed on a ``%`` in a help string."""
    with pytest.raises(SystemExit) as done:
        main([command, "--help"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: mapdiag {command}")


def test_info(tiny_world: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", str(tiny_world)]) == 0
    out = capsys.readouterr().out
    assert "format nclt" in out and "2012-01-22" in out and "2012-11-17" in out
    # The map season is driven 3 times in the tiny world (one line per session).
    line = next(row for row in out.splitlines() if row.startswith("2012-01-22"))
    assert line.split()[2] == "3"


def test_preprocess_skips_up_to_date_stacks(
    tiny_world: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before = (tiny_world / "stacks" / "cpu" / LIVE / "images.npy").stat().st_mtime_ns
    assert main(["-q", "preprocess", str(tiny_world), "--no-progress"]) == 0
    assert (tiny_world / "stacks" / "cpu" / LIVE / "images.npy").stat().st_mtime_ns == before
    out = capsys.readouterr().out
    assert "128x128 px at 0.6 m" in out and "places" in out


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


def test_detect_writes_maps(detection: Path) -> None:
    det = Detection.load(detection)
    assert det.maps.ndim == 3 and det.maps.shape[1:] == (128, 128)
    assert det.windows.shape == (len(det.maps), 8, 4)
    assert det.meta["map_session"] == "2012-01-22" and det.meta["live_session"] == LIVE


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


def test_detect_dsl(stacks: Path, classifier: Path, tmp_path: Path) -> None:
    rc = main(
        ["-q", "detect", str(stacks), "--live", LIVE, "--checkpoint", str(classifier),
         "--out", str(tmp_path), "--live-every", "10", "--strategy", "RANK>1 CHAIN",
         "--budget", "0.2", "--device", "cpu", "--no-progress"]
    )  # fmt: skip
    assert rc == 0
    det = Detection.load(tmp_path)
    assert int(det.active.sum()) == round(0.2 * det.active.size)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["info", "/nonexistent/world"], "/nonexistent/world"),
        (["detect", "{stacks}", "--live", "1999-01-01", "--checkpoint", "x", "--out", "y"],
         "no live session '1999-01-01'"),
        (["score", "/nonexistent/det", "--stacks", "{stacks}"], "no detection here"),
    ],
)  # fmt: skip
def test_user_errors_are_one_line(
    argv: list[str], message: str, stacks: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([a.format(stacks=stacks) for a in argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and "Traceback" not in err


def test_detect_under_torchrun_matches_one_process(
    stacks: Path, classifier: Path, detection: Path, tmp_path: Path
) -> None:
    args = ["detect", str(stacks), "--live", LIVE, "--checkpoint", str(classifier), "--out",
            str(tmp_path), "--live-every", "10", "--wfm-windows", "8", "--device", "cpu",
            "--no-progress"]  # fmt: skip
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node",
           "2", "-m", "diagnosis.cli", "-q", *args]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    one, two = Detection.load(detection), Detection.load(tmp_path)
    assert np.array_equal(one.image_ids, two.image_ids)
    assert np.allclose(one.maps, two.maps, atol=1e-5)


@pytest.fixture(scope="module")
def descriptor(stacks: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("desc")
    rc = main(
        ["-q", "train-descriptor", str(stacks), "--out", str(run), "--preset", "cpu",
         "--train-epochs", "1", "--model-width", "8", "--model-dim", "32", "--model-disc-width",
         "8", "--split-train-every", "2", "--train-batch-size", "16", "--train-device", "cpu",
         "--no-progress"]
    )  # fmt: skip
    assert rc == 0
    return run / "best.safetensors"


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
