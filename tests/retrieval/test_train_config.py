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


def test_the_recipe_presets_differ_only_where_named() -> None:
    recipe = descriptor_config("recipe")
    assert recipe.mining.hard_negatives == 10 and recipe.mining.negative_radius_m == 7.0
    assert recipe.augment.yaw_probability == 0.0 and recipe.augment.occlusion_probability > 0
    assert recipe.loss.losses == "self" and recipe.train.epochs == 5
    conlocgan = descriptor_config("conlocgan")
    assert conlocgan.loss.losses == "full" and conlocgan.loss.adversarial
    assert conlocgan.mining == recipe.mining and conlocgan.augment == recipe.augment
    long = descriptor_config("long")
    assert long.train.epochs > recipe.train.epochs and long.mining == recipe.mining
    assert long.val_radius_m == 2.0 < recipe.val_radius_m  # a validation that does not saturate
    # overrides still reach a preset's nested fields (the demo sets epochs and the seed)
    assert descriptor_config("recipe", train={"epochs": 2}).train.epochs == 2
    assert descriptor_config("recipe", train={"epochs": 2}).mining.hard_negatives == 10


def test_the_localization_preset_is_polar_without_masks_and_with_wider_pairs() -> None:
    polar, loc = descriptor_config("polar"), descriptor_config("localization")
    assert loc.model == polar.model and loc.model.backbone == "polar"
    assert loc.mining == polar.mining and loc.loss == polar.loss and loc.train == polar.train
    assert loc.augment.mask_probability == 0.0 < polar.augment.mask_probability
    assert loc.augment.shift_px == 8.0 > polar.augment.shift_px
    assert loc.pairs.d_lambda_m == 5.0 > polar.pairs.d_lambda_m
    assert loc.augment.occlusion_probability == polar.augment.occlusion_probability


def test_the_localization_preset_draws_no_window_masks_and_pairs_images_five_metres_apart() -> None:
    import numpy as np
    import torch

    from retrieval.pairs import mine_pairs
    from retrieval.training_data import pair_augmentation

    loc, polar = descriptor_config("localization"), descriptor_config("polar")
    gen = torch.Generator().manual_seed(0)
    for params in pair_augmentation(loc, 64, 128, 128, gen):
        assert not params.masked.any() and params.shift.abs().max() > 3.0
    assert any(p.masked.any() for p in pair_augmentation(polar, 64, 128, 128, gen))
    # two traversals 4.5 m apart: candidates under the localization preset only
    xy = np.array([[0.0, 0.0], [0.0, 4.5]])
    yaws, traversals = np.zeros(2), np.array([0, 1])
    assert mine_pairs(xy, yaws, traversals, loc.pairs).candidates.tolist() == [1, 0]
    assert len(mine_pairs(xy, yaws, traversals, polar.pairs).candidates) == 0
