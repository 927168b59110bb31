"""Fixtures of the map-update tests: the tiny world driven twice per season and a base
classifier trained on it."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="module")
def twice(tiny_world_twice: Path) -> Path:
    return tiny_world_twice / "stacks" / "cpu"


@pytest.fixture(scope="module")
def base_classifier(twice: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from diagnosis.cli import main

    run = tmp_path_factory.mktemp("clf")
    rc = main(
        ["-q", "train-classifier", str(twice), "--out", str(run), "--train-epochs", "6",
         "--train-device", "cpu", "--no-progress"]
    )  # fmt: skip
    assert rc == 0
    return run / "best.safetensors"
