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
