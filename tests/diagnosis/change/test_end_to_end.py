"""End to end on the tiny world: the default evidence finds change better than random, than
the best detector that needs no localizer, and than seed 001's literal settings."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from diagnosis.change.detect import DetectConfig, LiveConfig
from diagnosis.change.wfm import WFMConfig, wfm_preset
from diagnosis.localizer.classifier import ClassifierConfig, ClassifierLocalizer
from diagnosis.localizer.train_classifier import train_classifier
from diagnosis.score.experiments import diagnose_pair, preset_scores
from diagnosis.score.protocol import ProtocolConfig
from toolkit.core.config import replace
from toolkit.image.preprocess import open_stacks
from toolkit.learn.training import TrainConfig

MAP, LIVE = "2012-01-22", "2012-03-31"


@pytest.fixture(scope="module")
def run(tiny_world: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    stacks = open_stacks(tiny_world / "stacks" / "cpu")
    out = tmp_path_factory.mktemp("change-detection")
    cfg = replace(ClassifierConfig(width=16), train=TrainConfig(epochs=3, device="cpu", seed=0))
    fit = train_classifier(stacks, out / "clf", cfg, progress=False)
    localizers = {"classifier": ClassifierLocalizer.load(fit.best_path, "cpu")}
    default = DetectConfig(live=LiveConfig(every=4), wfm=WFMConfig(windows=16))
    paper = replace(default, wfm=wfm_preset("paper", windows=16))
    pair = diagnose_pair(stacks, localizers, MAP, LIVE, out / "pair", detect_config=default,
                         truth_kinds=("exact",), progress=False)  # fmt: skip
    return out / "pair", preset_scores(
        stacks, localizers, pair, out / "pair", {"default": default, "paper": paper},
        protocol=ProtocolConfig(resamples=200),
    )["classifier"]  # fmt: skip


@pytest.fixture(scope="module")
def figures(run: tuple[Path, dict]) -> dict:
    return run[1]


def test_a_preset_with_the_diagnosis_settings_is_that_detection(run: tuple[Path, dict]) -> None:
    folder, figures = run
    assert not (folder / "classifier" / "preset-default").exists()  # not detected again
    assert (folder / "classifier" / "preset-paper" / "maps.npy").exists()
    scores = json.loads((folder / "classifier" / "scores_wfm.json").read_text())
    assert figures["default"]["cell"]["all"]["map"] == pytest.approx(scores["exact"]["cell"]["map"])


def test_default_beats_random_the_trivial_baseline_and_the_paper(figures: dict) -> None:
    default, paper = figures["default"]["cell"]["all"], figures["paper"]["cell"]["all"]
    assert default["x_random"]["low"] > 1.5
    assert default["x_baseline"]["value"] > 1.0  # over the best live-image-only detector
    assert default["map"] > paper["map"]


def test_default_finds_added_and_removed_changes(figures: dict) -> None:
    cell = figures["default"]["cell"]
    assert cell["added"]["x_random"]["low"] > 1.0
    assert cell["removed"]["x_random"]["low"] > 1.0  # only the map twin can show these
    assert figures["default"]["region"]["x_random"]["value"] > 1.0
