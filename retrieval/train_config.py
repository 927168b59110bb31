"""The descriptor's training configuration (seed 002, III-B and IV-A) and its named presets.

``descriptor_config(preset, **overrides)`` is how the CLI, the demo and the notebooks build one;
:func:`retrieval.train.train_descriptor` runs it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from retrieval.descriptor import DescriptorConfig
from retrieval.losses import LossConfig
from retrieval.mining import MiningConfig
from retrieval.pairs import PairConfig
from toolkit.core.config import check_fields, from_dict, param, to_dict
from toolkit.core.errors import ConfigError
from toolkit.learn.augment import AugmentConfig
from toolkit.learn.splits import SplitConfig
from toolkit.learn.training import TrainConfig


@dataclass(frozen=True)
class DescriptorTrainConfig:
    model: DescriptorConfig = field(default_factory=DescriptorConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    pairs: PairConfig = field(default_factory=PairConfig)
    mining: MiningConfig = field(default_factory=MiningConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    split: SplitConfig = field(default_factory=SplitConfig)
    train: TrainConfig = field(default_factory=lambda: TrainConfig(epochs=20, batch_size=32))
    optimizer: Literal["adam", "sgd"] = param(
        "adam", "optimizer of G and D: adam (seed 002 IV-A) or plain sgd (no momentum)"
    )
    lr: float = param(2e-5, "learning rate of G and D (seed 002 IV-A: Adam at 2e-5)", "> 0")
    lr_step_epochs: int = param(25, "multiply the learning rate by lr_gamma every N epochs", ">= 1")
    lr_gamma: float = param(0.5, "learning-rate factor per step (seed 002: halved)", "(0, 1]")
    betas: tuple[float, float] = param((0.9, 0.999), "Adam betas", "[0, 1)")
    val_radius_m: float = param(
        5.0, "validation: a retrieval within this distance [m] is right", "> 0"
    )
    database_spacing_m: float = param(
        0.0, "validation database: training images every N m of path (0 = all)", ">= 0"
    )
    embed_batch_size: int = param(
        64, "images per forward pass when embedding for validation", ">= 1"
    )
    val_other_traversals: bool = param(
        True, "validation retrieves from the other traversals only (as test queries must)"
    )
    monitor_every: int = param(
        0,
        "log recall@1 of every k-th image of the held-out map traversal and of each query "
        "season per epoch (information only, never selects; 0 = off)",
        ">= 0",
    )
    pair_masks: Literal["one", "both"] = param(
        "one",
        "masks per pair: one (at most one member masked: a masked query against an unmasked "
        "database image, as diagnosis asks) or both (independent masks)",
    )

    def __post_init__(self) -> None:
        check_fields(self)
        if not self.lr > 0 or self.lr_step_epochs < 1 or not 0 < self.lr_gamma <= 1:
            raise ValueError("lr must be > 0, lr_step_epochs >= 1 and lr_gamma in (0, 1]")
        if not self.val_radius_m > 0:
            raise ValueError(f"val_radius_m must be positive, got {self.val_radius_m}")


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


#: The recipe from the anchors (issue 17), at the demo's schedule (5 epochs; ``long``: 15):
#: hard negatives from a feature cache refreshed each epoch in every anchor's batch
#: (BEVPlace++: the 10 hardest beyond 7 m), a sector occlusion of half the images
#: (LoGG3D-Net), L_self alone (``conlocgan`` adds L_desc and L_adv), the CPU preset's rate
#: halved after 4 epochs. Small world, seed 0, R@1 at 5 m (held-out / SP / SU / AU): 100 /
#: 94.2 / 90.2 / 84.6 against the former 2-epoch ``cpu`` run's 100 / 88.0 / 84.7 / 79.9.
#: Without a yaw: the BEVPlace++ rotation of every training image (``augment.yaw_probability
#: = 1``) cost 9-19 points unturned (91.2 / 78.5 / 69.5 / 65.6 with GeM, 91.2 / 81.8 / 74.5 /
#: 72.2 with ``pooling = ring``) and still left queries turned by 45-180 deg at 1-9%: five
#: CPU epochs do not teach a plain CNN turn invariance (BEVPlace++ builds it in).
RECIPE: dict[str, Any] = {
    "lr": 1e-4,
    "lr_step_epochs": 4,
    "train": {"epochs": 5},
    "loss": {"losses": "self"},
    "mining": {"hard_negatives": 10, "negative_radius_m": 7.0},
    "augment": {"occlusion_probability": 0.5},
}

#: The yaw-invariant design (issue 17, :mod:`retrieval.polar`): a polar BEV, a CNN with
#: circular padding along azimuth, GeM along azimuth per ring; trained with the recipe (no yaw
#: augmentation: a turn is a shift of the polar grid, which the pooling forgets). Measured
#: (R@1 at 5 m, held-out / SP / SU / AU): small world seed 0 100 / 82.1 / 80.4 / 75.1 (the
#: recipe 100 / 92.3 / 90.9 / 86.8), within 4 points of that at every yaw of 0-180 deg (the
#: recipe: 0-8%); hard world seed 2 100 / 40.7 / 35.8 / 39.8 (recipe 100 / 48.6 / 7.3 / 49.8).
#: Turn invariant, but 10-12 points behind the recipe across seasons: not the demo's default.
POLAR_MODEL: dict[str, Any] = {"backbone": "polar", "pooling": "azimuth", "width": 16}

#: A descriptor that only localizes (the demo's localization descriptor on its tall stacks):
#: ``polar`` without the diagnosis' window masks (it is never asked a masked query), with
#: shifts up to 8 px (4.8 m: a footpath beside the map's road) and training pairs up to 5 m
#: apart (BEVPlace++'s positive radius). Chosen on the hard world seed 2 (issue 17), measured
#: once on seed 3 and the plain world: see the README, "Place recognition".
LOCALIZATION: dict[str, Any] = {
    "model": POLAR_MODEL,
    "augment": {"mask_probability": 0.0, "shift_px": 8.0},
    "pairs": {"d_lambda_m": 5.0},
}

#: Named presets (nested overrides of the defaults). ``paper``: seed 002's choices (VGG16, the
#: raw-cosine ratio anchored on originals only, every other sample a negative, loss weights
#: 0.1, d_lambda 0.5 m); ``self`` / ``self+desc``: the loss ablations; ``cpu``: the default network at
#: 5x the paper's learning rate, which converges in the few epochs a CPU affords (on the tiny
#: world 1e-3 collapsed every descriptor onto one direction within two steps); ``recipe``,
#: ``long``: the recipe above; ``conlocgan``: the recipe with seed 002's three losses;
#: ``polar``: the recipe with the yaw-invariant polar design; ``localization``: ``polar`` tuned
#: to localize only (above).
PRESETS: dict[str, dict[str, Any]] = {
    "default": {},
    "cpu": {"lr": 1e-4, "lr_step_epochs": 10},
    "paper": {
        "model": {"backbone": "vgg16"},
        "loss": {
            "contrastive": "paper",
            "symmetric": False,
            "negative_exclusion_m": 0.0,
            "lambda_adv": 0.1,
            "lambda_desc": 0.1,
        },
        "pairs": {"d_lambda_m": 0.5},
    },
    "self": {"loss": {"losses": "self"}},
    "self+desc": {"loss": {"losses": "self+desc"}},
    "recipe": RECIPE,
    # validation at 2 m: at 5 m the map season's validation R@1 saturates at 0.99 from epoch 6
    # and the choice is noise; at 2 m it keeps rising (seed 0: epoch 14, seed 2: epoch 10).
    # R@1 at 5 m, SP / SU / AU, 2 m minus 5 m selection (paired): seed 0 (tuning) +1.5 / +1.8 /
    # +3.7 (97.4 / 94.9 / 93.0); seed 2 +2.2 / +2.9 / +2.9 (95.7 / 90.9 / 87.0). The logged
    # per-season curves are at 2 m too.
    "long": _merge(RECIPE, {"train": {"epochs": 15}, "lr_step_epochs": 8, "val_radius_m": 2.0}),
    "conlocgan": _merge(RECIPE, {"loss": {"losses": "full"}}),
    "polar": _merge(RECIPE, {"model": POLAR_MODEL}),
    "localization": _merge(RECIPE, LOCALIZATION),
}


def descriptor_config(preset: str = "default", **overrides: Any) -> DescriptorTrainConfig:
    """The preset ``preset`` with nested ``overrides`` (e.g. ``loss={"losses": "self"}``)."""
    if preset not in PRESETS:
        raise ConfigError(f"unknown descriptor preset {preset!r}; choose from {sorted(PRESETS)}")
    base = to_dict(DescriptorTrainConfig())
    return from_dict(DescriptorTrainConfig, _merge(_merge(base, PRESETS[preset]), overrides))
