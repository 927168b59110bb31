"""Train / validation / test splits of the map session, by traversal.

The map season is driven several times. The last ``test_traversals`` traversals are held out
entirely (the "held-out traversal of the map season" every result is reported on); the
validation split, which alone chooses checkpoints, is a seeded random fraction of the
remaining images. Query seasons are never used for either.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolkit.core.config import check_fields, param
from toolkit.core.errors import DatasetError


@dataclass(frozen=True)
class SplitConfig:
    test_traversals: int = param(
        1, "last traversals of the map session held out for testing", ">= 0"
    )
    val_fraction: float = param(
        0.1, "fraction of the training traversals' images for validation", "(0, 1)"
    )
    seed: int = param(0, "seed of the validation draw", ">= 0")
    train_every: int = param(
        1, "keep every k-th training image (consecutive scans 2 m apart are near duplicates)",
        ">= 1",
    )  # fmt: skip

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class Splits:
    train: np.ndarray
    val: np.ndarray
    test: np.ndarray


def map_splits(traversals: np.ndarray, valid: np.ndarray, config: SplitConfig) -> Splits:
    """Index arrays into the map stack.

    Args:
        traversals: int ``[N]`` traversal of each map image.
        valid: bool ``[N]`` images usable at all (e.g. inside a place class).
    """
    traversals = np.asarray(traversals)
    ids = np.unique(traversals)
    if config.test_traversals >= len(ids):
        raise DatasetError(
            f"the map session has {len(ids)} traversal(s); cannot hold out "
            f"{config.test_traversals} for testing and still train"
        )
    test_ids = ids[len(ids) - config.test_traversals :] if config.test_traversals else ids[:0]
    is_test = np.isin(traversals, test_ids)
    pool = np.flatnonzero(~is_test & valid)
    rng = np.random.default_rng(config.seed)
    n_val = max(1, round(config.val_fraction * len(pool)))
    val = np.sort(rng.choice(pool, size=n_val, replace=False))
    train = np.setdiff1d(pool, val)[:: config.train_every]
    if len(train) == 0:
        raise DatasetError("no training images left after the validation/test splits")
    return Splits(train, val, np.flatnonzero(is_test & valid))
