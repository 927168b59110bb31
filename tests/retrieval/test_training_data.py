"""The descriptor's training data: splits and mined pairs of the map stack, pair augmentation."""

from __future__ import annotations

import pytest
import torch

from retrieval.training_data import DescriptorData, pair_augmentation
from tests.fixtures.descriptor import tiny_config
from toolkit.core.errors import DatasetError
from toolkit.image.stacks import ImageStack


def test_data_uses_training_split_only(stack: ImageStack) -> None:
    data = DescriptorData.from_stack(stack, tiny_config())
    train = set(data.splits.train.tolist())
    assert set(data.pairs.anchors.tolist()) <= train
    assert set(data.pairs.candidates.tolist()) <= train
    assert set(data.database.tolist()) == train
    # Traversals 0 and 1 sit 0.5 m apart on the same x grid: every training image has one.
    assert data.pairs.summary()["with_candidates"] == len(train) == 43


def test_too_few_pairs_is_a_clear_error(stack: ImageStack) -> None:
    with pytest.raises(DatasetError, match="candidate match within 0.1 m"):
        DescriptorData.from_stack(stack, tiny_config(pairs={"d_lambda_m": 0.1}))


@pytest.mark.parametrize("mode", ["one", "both"])
def test_pair_masks(mode: str) -> None:
    config = tiny_config(pair_masks=mode, augment={"mask_probability": 0.6})
    orig, cand = pair_augmentation(config, 400, 32, 32, torch.Generator().manual_seed(0))
    both = int((orig.masked & cand.masked).sum())
    # one: never both. both: independent draws, 0.6^2 of 400 = 144 expected.
    assert both == 0 if mode == "one" else 100 < both < 190
    assert bool(orig.masked.any()) and bool(cand.masked.any())
    assert not torch.equal(orig.shift, cand.shift)  # each member keeps its own shift
