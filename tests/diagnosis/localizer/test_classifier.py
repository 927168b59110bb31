"""The place classifier: backbones, loading, prediction."""

from __future__ import annotations

import math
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
from diagnosis.localizer.train_classifier import train_classifier
from tests.fixtures.localizer import tiny
from toolkit.learn.augment import rotate_yaw
from toolkit.learn.checkpoint import CheckpointError, save_checkpoint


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


class TestLoading:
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


def test_two_turns_localize_a_reversed_view_as_the_forward_one(
    stacks: Path, tmp_path: Path
) -> None:
    # A traversal driven the other way sees the place turned by 180 deg; with turns=2 the PDV
    # is the mean over the image and its half turn, so both views get the same answer (a
    # 180 deg turn of a square image maps pixel centres onto pixel centres: exact).
    result = train_classifier(
        stacks, tmp_path / "run", tiny(train={"epochs": 1, "batch_size": 16}), progress=False
    )
    one = ClassifierLocalizer.load(result.best_path, device="cpu")
    two = ClassifierLocalizer.load(result.best_path, device="cpu", turns=2)
    images = torch.rand(3, 1, 32, 32)
    turned = rotate_yaw(images, math.pi)
    torch.testing.assert_close(two.predict(images), two.predict(turned))
    torch.testing.assert_close(two.predict(images), (one.predict(images) + one.predict(turned)) / 2)
    assert two.source["turns"] == 2 and "turns" not in one.source
    with pytest.raises(ValueError, match="turns must be >= 1"):
        ClassifierLocalizer.load(result.best_path, device="cpu", turns=0)
