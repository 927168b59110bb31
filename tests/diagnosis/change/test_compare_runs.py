"""``mapdiag compare``'s output folder and inputs: a run folder of its own, keyed by what made
it (it had no manifest: another comparison wrote over it), and a classifier of a map the
stacks lack named with what to pass (it was an internal error)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

LIVE = "2012-03-31"


@pytest.fixture(scope="module")
def descriptor(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An untrained descriptor (the comparison's numbers do not matter here)."""
    from retrieval.descriptor import DescriptorConfig, build_descriptor
    from toolkit.core.config import to_dict
    from toolkit.learn.checkpoint import save_checkpoint
    from toolkit.learn.splits import SplitConfig

    torch.manual_seed(0)
    arch = DescriptorConfig(width=8, dim=16, disc_width=8)
    header = {
        "kind": "descriptor",
        "architecture": to_dict(arch),
        "input_shape": [1, 128, 128],
        "config": {"split": to_dict(SplitConfig()), "database_spacing_m": 0.0},
    }
    path = tmp_path_factory.mktemp("desc") / "best.safetensors"
    return save_checkpoint(path, {"model": build_descriptor(arch, 1).state_dict()}, header)


def _compare(stacks: Path, classifier: Path, descriptor: Path, out: Path, *extra: str) -> int:
    from diagnosis.cli import main

    return main(
        ["-q", "compare", str(stacks), "--live", LIVE, "--classifier", str(classifier),
         "--descriptor", str(descriptor), "--out", str(out), "--live-every", "20",
         "--device", "cpu", "--no-progress", *extra]
    )  # fmt: skip


def test_compare_out_is_a_run_folder(
    tiny_stacks: Path,
    tiny_classifier_run: Path,
    descriptor: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    from toolkit.core.runfolder import read_manifest

    clf, out = tiny_classifier_run / "best.safetensors", tmp_path / "cmp"
    assert _compare(tiny_stacks, clf, descriptor, out, "--wfm-windows", "8") == 0
    written = (out / "comparison.json").read_bytes()
    # another configuration into the same folder: refused by name, the result kept
    assert _compare(tiny_stacks, clf, descriptor, out, "--wfm-windows", "4") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "different configuration" in err and "detect" in err
    assert (out / "comparison.json").read_bytes() == written
    from diagnosis.change.compare import COMPARISON_KIND

    manifest = read_manifest(out, COMPARISON_KIND)
    assert manifest["key"]["live_session"] == LIVE and "comparison.json" in manifest["files"]
    # the same one again: committed again, the same table
    assert _compare(tiny_stacks, clf, descriptor, out, "--wfm-windows", "8") == 0
    assert (out / "comparison.json").read_bytes() == written
    read_manifest(out, COMPARISON_KIND)


def test_a_classifier_of_a_map_the_stacks_lack_says_what_to_pass(
    tiny_stacks: Path,
    tiny_classifier_run: Path,
    descriptor: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    from toolkit.learn.checkpoint import load_checkpoint, save_checkpoint

    states, header = load_checkpoint(tiny_classifier_run / "best.safetensors")
    header["map_session"] = "2099-01-01"  # a map whose stack these stacks do not hold
    other = save_checkpoint(tmp_path / "other-map.safetensors", states, header)
    assert _compare(tiny_stacks, other, descriptor, tmp_path / "cmp") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "'2099-01-01'" in err and "--index" in err and "2012-01-22" in err
    assert not (tmp_path / "cmp").exists()
