"""Training the place classifier: learning, resume, config checks, two processes."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from diagnosis.localizer.classifier import ClassifierLocalizer
from diagnosis.localizer.train_classifier import ClassifierTraining, train_classifier
from tests.diagnosis.ddp_train import TINY_CLASSIFIER
from tests.fixtures.localizer import tiny
from toolkit.image.preprocess import open_stacks
from toolkit.learn import augment
from toolkit.learn.checkpoint import load_checkpoint

ROOT = Path(__file__).resolve().parents[3]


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

    def test_yaw_augmentation_turns_the_training_images(
        self, stacks: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
    ) -> None:
        # A reversed traversal sees its place turned by ~180 deg (issue 17's hard world); with
        # yaw_probability the classifier trains on images turned by any yaw (labels are places
        # by position, so a turned image keeps its place), without it by the small jitter only.
        import diagnosis.localizer.train_classifier as module

        seen: list[torch.Tensor] = []
        apply = module.augment.apply

        def spy(images: torch.Tensor, params: augment.AugmentParams) -> torch.Tensor:
            seen.append(params.angle)
            return apply(images, params)

        monkeypatch.setattr(module.augment, "apply", spy)
        for p in (0.0, 1.0):
            seen.clear()
            config = tiny(augment={"mask_sides": [8, 16], "yaw_probability": p})
            train_classifier(stacks, tmp_path / f"run{p}", config, progress=False)
            angles = torch.cat(seen).abs()
            if p == 0.0:
                assert angles.max() <= config.augment.rotate_deg
            else:
                assert (
                    angles.max() > 90 and (angles > config.augment.rotate_deg).float().mean() > 0.9
                )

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
