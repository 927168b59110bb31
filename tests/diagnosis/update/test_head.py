"""The head-only update: a classifier network split into its body and its head."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from diagnosis.localizer.classifier import ClassifierConfig, build_model
from diagnosis.update.head import body_features, split_head
from toolkit.core.errors import ConfigError


def test_the_head_of_the_body_is_the_network() -> None:
    torch.manual_seed(0)
    model = build_model(ClassifierConfig(width=8), 1, 5).eval()
    _, head = split_head(model)
    images = torch.randint(0, 256, (3, 1, 32, 32), dtype=torch.uint8)
    with torch.no_grad():
        whole = model(images.float() / 255.0)
    features = body_features(model, images, torch.device("cpu"), batch_size=2)
    torch.testing.assert_close(head.eval()(features), whole)


def test_an_unknown_network_is_refused() -> None:
    with pytest.raises(ConfigError, match="no known head for a Linear network"):
        split_head(nn.Linear(4, 2))
