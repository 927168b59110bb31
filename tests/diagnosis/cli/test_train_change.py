"""``mapdiag train-change`` (diagnosis.cli.train_change), and ``detect`` with its network."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from diagnosis.change.detect import Detection
from diagnosis.cli import main
from toolkit.core.runfolder import file_digest, read_manifest

TINY = ["--steps", "2", "--batch", "2", "--channels", "4", "--dim", "4", "--donors", "5"]


def _detect_with(stacks: Path, classifier: Path, net: Path, det: Path) -> Path:
    """``mapdiag detect`` of the spring season with the learned evidence of ``net``."""
    rc = main(
        ["-q", "detect", str(stacks), "--live", "2012-03-31", "--checkpoint", str(classifier),
         "--out", str(det), "--live-every", "10", "--wfm-windows", "4", "--wfm-evidence-kind",
         "learned", "--wfm-evidence-model", str(net / "change.safetensors"), "--device", "cpu",
         "--no-progress"]
    )  # fmt: skip
    assert rc == 0
    return det


def test_train_change_then_detect_with_it(
    stacks: Path, classifier: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    net = tmp_path / "net"
    assert main(["-q", "train-change", str(stacks), "--out", str(net), *TINY]) == 0
    assert "2012-01-22" in capsys.readouterr().out and (net / "change.safetensors").is_file()
    det = _detect_with(stacks, classifier, net, tmp_path / "det")
    d = Detection.load(det)
    assert d.maps.shape[1:] == (128, 128) and np.isfinite(d.maps).all() and d.maps.max() > 0
    # the detection is keyed by the network's content, not only its path (retrained in place)
    assert read_manifest(det, "detection")["key"]["change_net"] == file_digest(
        net / "change.safetensors"
    )


def test_a_joint_network_detects_through_the_twins_free_space(
    stacks: Path, classifier: Path, tmp_path: Path
) -> None:
    # --preset joint, shrunk: detect ray casts the twins' own free space the network reads
    net = tmp_path / "joint"
    small = [*TINY, "--views", "2", "--steps", "3"]
    assert (
        main(["-q", "train-change", str(stacks), "--out", str(net), "--preset", "joint", *small])
        == 0
    )
    header = json.loads((net / "change.json").read_text())
    assert header["config"]["compare"] == "joint" and header["config"]["views"] == 2
    assert header["config"]["paste"]["added"] == 6  # the preset's, under the flags
    maps = Detection.load(_detect_with(stacks, classifier, net, tmp_path / "det")).maps
    assert np.isfinite(maps).all() and maps.min() >= 0 and maps.max() > 0


def test_unknown_session_is_one_line(
    stacks: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main(["train-change", str(stacks), "--out", str(tmp_path / "n"), "--map-session", "x"])
    err = capsys.readouterr().err
    assert rc == 2 and "no session 'x'" in err and "Traceback" not in err
