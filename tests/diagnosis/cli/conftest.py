"""Fixtures of the CLI tests: the tiny world's stacks, and the classifier, detection and
descriptor the CLI steps make on them (made once per test session; the tests only read them,
``score`` adds its scores file to the detection folder)."""

from __future__ import annotations

from pathlib import Path

import pytest

from diagnosis.cli import main

LIVE = "2012-03-31"


@pytest.fixture(scope="session")
def stacks(tiny_stacks: Path) -> Path:
    return tiny_stacks


@pytest.fixture(scope="session")
def classifier(tiny_classifier_run: Path) -> Path:
    """The session's small classifier (tests/diagnosis/conftest.py), not a second training."""
    return tiny_classifier_run / "best.safetensors"


@pytest.fixture(scope="session")
def detection(stacks: Path, classifier: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("det")
    rc = main(
        ["-q", "detect", str(stacks), "--live", LIVE, "--checkpoint", str(classifier),
         "--out", str(out), "--live-every", "10", "--wfm-windows", "8", "--device", "cpu",
         "--no-progress"]
    )  # fmt: skip
    assert rc == 0
    return out


@pytest.fixture(scope="session")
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
