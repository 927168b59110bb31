from __future__ import annotations

import logging
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from diagnosis.localizer.classifier import (
    BACKBONES,
    ClassifierConfig,
    ClassifierLocalizer,
    build_model,
)
from diagnosis.localizer.train_classifier import ClassifierTraining, train_classifier
from tests.diagnosis.ddp_train import TINY_CLASSIFIER
from tests.synthetic import synthetic_stacks
from toolkit.core.config import from_dict
from toolkit.image.preprocess import open_stacks
from toolkit.learn.checkpoint import CheckpointError, load_checkpoint, save_checkpoint

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def stacks(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return synthetic_stacks(tmp_path_factory.mktemp("stacks"), per_place=10)


def tiny(**changes: object) -> ClassifierConfig:
    return from_dict(ClassifierConfig, {**TINY_CLASSIFIER, **changes})


class TestBackbones:
    @pytest.mark.parametrize("shape", [(1, 32, 32), (1, 128, 128), (3, 64, 96)])
    def test_small_cnn_shapes(self, shape: tuple[int, int, int]) -> None:
        model = build_model(ClassifierConfig(width=8), shape[0], 5)
        assert model(torch.rand(2, *shape)).shape == (2, 5)

    @pytest.mark.parametrize("name", sorted(BACKBONES))
    def test_every_backbone_takes_one_channel(self, name: str) -> None:
        model = build_model(ClassifierConfig(backbone=name, width=8), 1, 3)
        with torch.no_grad():
            assert model.eval()(torch.rand(1, 1, 64, 64)).shape == (1, 3)

    def test_local_weights_are_loaded_where_shapes_fit(self, tmp_path: Path) -> None:
        source = build_model(ClassifierConfig(width=8), 1, 4)
        torch.save(source.state_dict(), tmp_path / "w.pt")
        # A different place count: every layer but the last one fits.
        model = build_model(ClassifierConfig(width=8, weights=str(tmp_path / "w.pt")), 1, 6)
        first = next(iter(source.state_dict()))
        assert torch.equal(model.state_dict()[first], source.state_dict()[first])

    def test_weights_file_with_pickled_objects_is_refused_in_one_line(self, tmp_path: Path) -> None:
        """Regression: a pickle given as ``--weights`` printed torch's dozen-line advice with
        terminal colour codes; now one line names the file and says what it is not."""
        torch.save({"model": object()}, tmp_path / "evil.pt")
        with pytest.raises(CheckpointError) as err:
            build_model(ClassifierConfig(weights=str(tmp_path / "evil.pt")), 1, 4)
        message = str(err.value)
        assert message.startswith(f"{tmp_path / 'evil.pt'}: not a safetensors/weights-only file")
        assert "\n" not in message and "\x1b" not in message and "Unsupported global" in message


class TestTraining:
    def test_learns_places_better_than_chance(self, stacks: Path, tmp_path: Path) -> None:
        result = train_classifier(
            stacks, tmp_path / "run", tiny(train={"epochs": 15, "batch_size": 16}), progress=False
        )
        assert (tmp_path / "run" / "metrics.csv").exists()
        assert len(result.history) == 15 and result.best_metric >= 0.75
        localizer = ClassifierLocalizer.load(result.best_path, device="cpu")
        query = open_stacks(stacks).stacks["query"]
        probs = localizer.predict(torch.from_numpy(query.float_images(slice(None))))
        assert torch.allclose(probs.sum(1), torch.ones(len(query)), atol=1e-5)
        # 4 places: chance is 0.25.
        assert (probs.argmax(1).numpy() == query.places).mean() >= 0.6

    def test_resume_reaches_the_same_weights(
        self, stacks: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
    ) -> None:
        train_classifier(stacks, tmp_path / "full", tiny(), progress=False)
        # Interrupt the second epoch before its checkpoint, as a kill would.
        original = ClassifierTraining.validate
        calls = []

        def interrupted(self: ClassifierTraining) -> dict[str, float]:
            calls.append(1)
            if len(calls) == 2:
                raise KeyboardInterrupt
            return original(self)

        monkeypatch.setattr(ClassifierTraining, "validate", interrupted)
        with pytest.raises(KeyboardInterrupt):
            train_classifier(stacks, tmp_path / "cut", tiny(), progress=False)
        monkeypatch.undo()
        result = train_classifier(stacks, tmp_path / "cut", tiny(), resume=True, progress=False)
        assert [row["epoch"] for row in result.history] == [0.0, 1.0]
        a, _ = load_checkpoint(tmp_path / "full" / "last.safetensors")
        b, _ = load_checkpoint(tmp_path / "cut" / "last.safetensors")
        for key, value in a["model"].items():
            assert torch.equal(value, b["model"][key]), key

    def test_resume_names_the_epoch_as_shown(
        self, stacks: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
    ) -> None:
        """Regression: resuming logged "after epoch 0" for the epoch shown as "epoch 1/2".
        (Step decay: a cosine schedule spans the epochs, and --resume may not change them.)"""
        one = tiny(lr_step_epochs=1, train={**TINY_CLASSIFIER["train"], "epochs": 1})
        train_classifier(stacks, tmp_path / "run", one, progress=False)
        two = tiny(lr_step_epochs=1, train={**TINY_CLASSIFIER["train"], "epochs": 2})
        with caplog.at_level(logging.INFO, logger="toolkit.learn.training"):
            train_classifier(stacks, tmp_path / "run", two, resume=True, progress=False)
        shown = [r.getMessage() for r in caplog.records if r.name == "toolkit.learn.training"]
        assert any(m.endswith("after epoch 1/2") for m in shown), shown
        assert any(m.startswith("epoch 2/2: ") for m in shown), shown

    def test_resume_with_another_config_is_refused(self, stacks: Path, tmp_path: Path) -> None:
        train_classifier(stacks, tmp_path / "run", tiny(), progress=False)
        with pytest.raises(Exception, match="different configuration"):
            train_classifier(stacks, tmp_path / "run", tiny(lr=0.5), resume=True, progress=False)

    def test_two_processes_match_one(self, stacks: Path, tmp_path: Path) -> None:
        script = ROOT / "tests" / "diagnosis" / "ddp_train.py"
        env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
        single = [sys.executable, str(script), "classifier", str(stacks), str(tmp_path / "one")]
        multi = [
            sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node",
            "2", str(script), "classifier", str(stacks), str(tmp_path / "two"),
        ]  # fmt: skip
        for cmd in (single, multi):
            done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
            assert done.returncode == 0, done.stderr[-2000:]
        a, _ = load_checkpoint(tmp_path / "one" / "last.safetensors")
        b, _ = load_checkpoint(tmp_path / "two" / "last.safetensors")
        for key, value in a["model"].items():
            assert torch.allclose(value, b["model"][key], atol=1e-5), key

    def test_loading_a_non_classifier_checkpoint(self, tmp_path: Path) -> None:
        save_checkpoint(tmp_path / "x.safetensors", {"model": {"w": torch.zeros(1)}}, {"kind": "x"})
        with pytest.raises(CheckpointError, match="not a classifier checkpoint"):
            ClassifierLocalizer.load(tmp_path / "x.safetensors")


def test_predict_rejects_wrong_image_shape(stacks: Path, tmp_path: Path) -> None:
    result = train_classifier(
        stacks, tmp_path / "run", tiny(train={"epochs": 1, "batch_size": 16}), progress=False
    )
    localizer = ClassifierLocalizer.load(result.best_path, device="cpu")
    with pytest.raises(ValueError, match=r"expected images \[B, 1, 32, 32\], got \[2, 1, 16, 16\]"):
        localizer.predict(torch.zeros(2, 1, 16, 16))
    assert np.array_equal(localizer.places, np.arange(4))
