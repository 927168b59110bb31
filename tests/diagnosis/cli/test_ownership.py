"""The issue's BAD cases through the CLI: nothing of the user's is deleted or overwritten, an
output inside (or equal to) an input is refused before anything is written."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from diagnosis.cli import main
from toolkit.core.io import write_json
from toolkit.core.runfolder import MANIFEST

LIVE = "2012-03-31"


def listing(folder: Path) -> dict[str, int]:
    """Every entry under ``folder`` with its size (mtime-free: a refused command reads only)."""
    return {str(p.relative_to(folder)): p.stat().st_size for p in sorted(folder.rglob("*"))}


def one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


@pytest.mark.parametrize("overwrite", [(), ("--overwrite",)])
def test_demo_never_takes_a_users_folder_for_an_old_demo(
    tmp_path: Path, overwrite: tuple[str, ...], capsys: pytest.CaptureFixture[str]
) -> None:
    """Regression: `demo --out DIR` where DIR held data/ or a config.json was treated as an old
    demo folder: the user's scans deleted, their files overwritten."""
    out = tmp_path / "mine"
    (out / "data" / "2012-01-22" / "velodyne_sync").mkdir(parents=True)
    (out / "data" / "2012-01-22" / "velodyne_sync" / "1.bin").write_bytes(b"\0" * 32)
    write_json(out / "config.json", {"mine": True})
    before = listing(out)
    assert main(["-q", "demo", "--quick", "--out", str(out), *overwrite]) == 2
    assert "holds files mapdiag did not write (config.json, data" in one_line(capsys)
    assert listing(out) == before


@pytest.mark.parametrize("overwrite", [(), ("--overwrite",)])
def test_preprocess_into_its_own_dataset_is_refused(
    tiny_world: Path, overwrite: tuple[str, ...], capsys: pytest.CaptureFixture[str]
) -> None:
    """Regression: `preprocess DATA --out DATA --overwrite` mixed stacks into the session
    folders, and the next --overwrite deleted the whole dataset (1278 scans -> 0)."""
    before = listing(tiny_world)
    argv = ["-q", "preprocess", str(tiny_world), "--out", str(tiny_world), "--no-progress"]
    assert main([*argv, *overwrite]) == 2
    assert "the output holds the input" in one_line(capsys)
    assert listing(tiny_world) == before


@pytest.mark.parametrize("inside", ["", LIVE])
def test_detect_into_its_stacks_is_refused(
    tiny_stacks: Path,
    tiny_classifier_run: Path,
    inside: str,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """Regression: `detect STACKS --out STACKS --overwrite` erased the input stacks."""
    before = listing(tiny_stacks)
    out = tiny_stacks / inside if inside else tiny_stacks
    rc = main(
        ["-q", "detect", str(tiny_stacks), "--live", LIVE, "--checkpoint",
         str(tiny_classifier_run / "best.safetensors"), "--out", str(out), "--overwrite",
         "--live-every", "10", "--device", "cpu", "--no-progress"]
    )  # fmt: skip
    assert rc == 2
    assert re.search(r"the output (holds|is) the input", one_line(capsys))
    assert listing(tiny_stacks) == before


@pytest.mark.parametrize("overwrite", [(), ("--overwrite",)])
def test_train_classifier_leaves_a_users_folder_alone(
    tiny_stacks: Path,
    tmp_path: Path,
    overwrite: tuple[str, ...],
    capsys: pytest.CaptureFixture[str],
) -> None:
    """Regression: `train-classifier --out` a folder holding the user's own config.json and
    metrics.csv overwrote them."""
    out = tmp_path / "experiment"
    out.mkdir()
    write_json(out / "config.json", {"my": "notes"})
    (out / "metrics.csv").write_text("epoch,acc\n1,0.9\n")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    rc = main(
        ["-q", "train-classifier", str(tiny_stacks), "--out", str(out), "--train-epochs", "1",
         "--width", "8", "--train-device", "cpu", "--no-progress", *overwrite]
    )  # fmt: skip
    assert rc == 2
    assert "holds files mapdiag did not write (config.json, metrics.csv" in one_line(capsys)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert not (out / MANIFEST).exists()
