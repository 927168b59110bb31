"""Both localizers show their convolutional features (``FeatureLocalizer``), finest first."""

from __future__ import annotations

import pytest
import torch

from diagnosis.localizer.classifier import ClassifierConfig, ClassifierLocalizer, build_model
from diagnosis.localizer.protocol import FeatureLocalizer
from retrieval.descriptor import DescriptorConfig, build_descriptor
from retrieval.index import IndexConfig, build_index
from retrieval.localizer import RetrievalLocalizer
from tests.fixtures.places import places_table, poses_at
from toolkit.core.errors import ConfigError


@pytest.mark.parametrize("backbone", ["small", "resnet18"])
def test_classifier_feature_maps_finest_first(backbone: str) -> None:
    model = build_model(ClassifierConfig(backbone=backbone, width=8), 1, 3)  # type: ignore[arg-type]
    loc = ClassifierLocalizer(model, places_table(3), (1, 64, 64))
    assert isinstance(loc, FeatureLocalizer)
    maps = loc.feature_maps(torch.rand(2, 1, 64, 64))
    sides = [m.shape[-1] for m in maps]
    assert sides[0] == 16 and sides == sorted(sides, reverse=True)  # stride 4 first
    assert all(m.shape[0] == 2 for m in maps)


def test_retrieval_feature_maps_are_the_stem_and_taps() -> None:
    desc = build_descriptor(DescriptorConfig(width=8), 1).eval()
    index = build_index(
        torch.rand(4, desc.config.dim).numpy(),
        poses_at(torch.arange(4).numpy() * 1.0),
        torch.tensor([0, 1, 2, 0]).numpy(),
        IndexConfig(),
    )
    loc = RetrievalLocalizer(desc.embed, index, places_table(3), (1, 64, 64), batch_size=3,
                             features=desc.feature_maps)  # fmt: skip
    assert isinstance(loc, FeatureLocalizer)
    with torch.no_grad():
        maps = loc.feature_maps(torch.rand(5, 1, 64, 64))
    assert [m.shape[-1] for m in maps] == [32, 16, 8, 4]  # strides 2, 4, 8, 16
    assert all(m.shape[0] == 5 for m in maps)
    bare = RetrievalLocalizer(desc.embed, index, places_table(3), (1, 64, 64))
    with pytest.raises(ConfigError, match="feature maps"):
        bare.feature_maps(torch.rand(1, 1, 64, 64))
