"""What the descriptor trains on: the map session's splits and mined pairs, and each pair's
augmentation.

:class:`DescriptorData` holds the map stack, its train / validation / test splits, the
training pairs (:mod:`retrieval.pairs`) and the validation database; :func:`pair_augmentation`
draws the shifts, rotations and masks of a global batch of pairs (:mod:`toolkit.learn.augment`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import torch

from retrieval.pairs import Pairs, database_indices, mine_pairs
from retrieval.train_config import DescriptorTrainConfig
from toolkit.core.errors import DatasetError
from toolkit.image.preprocess import PreprocessResult
from toolkit.image.stacks import ImageStack
from toolkit.learn import augment
from toolkit.learn.augment import AugmentParams
from toolkit.learn.splits import Splits, map_splits


@dataclass
class DescriptorData:
    """The map session's image stack, its splits and the mined training pairs."""

    stack: ImageStack
    splits: Splits
    pairs: Pairs  # ids are stack indices of the training split
    database: np.ndarray  # int64 stack indices: the validation database (training images)
    #: information only, never selection: query set name -> (stack, indices) (see validation)
    monitor: dict[str, tuple[ImageStack, np.ndarray]] = field(default_factory=dict)

    @classmethod
    def from_stack(cls, stack: ImageStack, config: DescriptorTrainConfig) -> DescriptorData:
        splits = map_splits(stack.traversals, np.ones(len(stack), dtype=bool), config.split)
        train = splits.train
        pairs = mine_pairs(
            stack.xy[train], stack.yaws[train], stack.traversals[train], config.pairs, ids=train
        )
        if len(pairs) < config.train.batch_size:
            raise DatasetError(
                f"{stack.path}: only {len(pairs)} of {len(train)} training images have a "
                f"candidate match within {config.pairs.d_lambda_m} m in another traversal, "
                f"fewer than one batch of {config.train.batch_size} (raise pairs.d_lambda_m, "
                "lower the batch size, or add traversals)"
            )
        db = train[
            database_indices(stack.xy[train], config.database_spacing_m, stack.traversals[train])
        ]
        return cls(stack, splits, pairs, db)


def monitor_sets(
    stacks: PreprocessResult, data: DescriptorData, every: int
) -> dict[str, tuple[ImageStack, np.ndarray]]:
    """Every ``every``-th image of the map season's held-out traversal (``held-out``) and of
    each other session in ``stacks`` (by session name): the learning curves' query sets."""
    out = {}
    if len(data.splits.test):
        out["held-out"] = (data.stack, data.splits.test[::every])
    for name, stack in stacks.stacks.items():
        if name != data.stack.session and len(stack):
            out[name] = (stack, np.flatnonzero(stack.places >= 0)[::every])
    return out


def pair_augmentation(
    config: DescriptorTrainConfig, n: int, height: int, width: int, generator: torch.Generator
) -> tuple[AugmentParams, AugmentParams]:
    """Augmentation of ``n`` pairs (originals, candidates), drawn for the global batch.

    Both members always get their own small shift and rotation. With ``pair_masks = one`` a
    candidate is masked only when its original is not, so every masked view is matched
    against an unmasked one, as a masked diagnosis query is against the map's database; two
    independent windows (a 32 px keep window against an erased other view) often leave a
    pair nothing in common. Tiny world, ``cpu`` preset, 8 epochs: ``one`` reached
    ``L_self`` 3.12 and held-out recall@1 (5 m) 0.87, ``both`` 3.70 and 0.67.
    """
    orig = augment.draw(config.augment, n, height, width, generator)
    cand = augment.draw(config.augment, n, height, width, generator)
    if config.pair_masks == "one":
        cand = dataclasses.replace(cand, masked=cand.masked & ~orig.masked)
    return orig, cand
