"""The descriptor's training configuration: presets and overrides."""

from __future__ import annotations

import pytest

from retrieval.train_config import descriptor_config
from toolkit.core.errors import ConfigError


def test_presets() -> None:
    assert descriptor_config("self").loss.losses == "self"
    paper = descriptor_config("paper", train={"epochs": 3})
    assert paper.model.backbone == "vgg16" and paper.loss.contrastive == "paper"
    assert paper.train.epochs == 3 and paper.lr == 2e-5
    with pytest.raises(ConfigError, match="unknown descriptor preset"):
        descriptor_config("fast")
    with pytest.raises(ConfigError, match="unknown option"):
        descriptor_config(loss={"lambda": 1.0})
