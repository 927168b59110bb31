"""map_splits: the last traversals held out, a seeded validation draw from the rest."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.core.errors import DatasetError
from toolkit.learn.splits import SplitConfig, map_splits


def test_the_last_traversal_is_the_test_split_and_the_rest_is_partitioned() -> None:
    traversals = np.repeat([0, 1, 2], [10, 10, 5])
    valid = np.ones(25, bool)
    valid[3] = valid[22] = False
    s = map_splits(traversals, valid, SplitConfig(val_fraction=0.1, seed=4))
    assert s.test.tolist() == [20, 21, 23, 24]
    assert len(s.val) == round(0.1 * 19) == 2
    assert sorted(s.train.tolist() + s.val.tolist()) == [i for i in range(20) if i != 3]
    again = map_splits(traversals, valid, SplitConfig(val_fraction=0.1, seed=4))
    assert again.val.tolist() == s.val.tolist()


def test_train_every_thins_only_the_training_split() -> None:
    traversals = np.repeat([0, 1], [20, 4])
    full = map_splits(traversals, np.ones(24, bool), SplitConfig(seed=1))
    thin = map_splits(traversals, np.ones(24, bool), SplitConfig(seed=1, train_every=3))
    assert thin.train.tolist() == full.train[::3].tolist()
    assert thin.val.tolist() == full.val.tolist() and thin.test.tolist() == full.test.tolist()


def test_holding_out_every_traversal_is_refused() -> None:
    with pytest.raises(DatasetError, match=r"has 2 traversal\(s\); cannot hold out 2"):
        map_splits(np.array([0, 0, 1]), np.ones(3, bool), SplitConfig(test_traversals=2))
    with pytest.raises(DatasetError, match="no training images left"):
        map_splits(np.array([0, 1]), np.array([True, True]), SplitConfig(val_fraction=0.5))
