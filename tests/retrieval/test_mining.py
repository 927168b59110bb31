"""Hard-negative mining: known nearest negatives on hand-made descriptors, the epoch order."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from retrieval.mining import MiningConfig, hardest_negatives, mined_order


def test_hardest_negatives_skip_what_is_near_in_the_world() -> None:
    # four places on a line 5 m apart; descriptors on the unit circle at 0, 10, 20, 90 deg
    xy = np.array([[0.0, 0], [5, 0], [10, 0], [15, 0]])
    deg = np.deg2rad([0.0, 10.0, 20.0, 90.0])
    z = np.stack([np.cos(deg), np.sin(deg)], 1)
    hard = hardest_negatives(z, xy, k=2, radius_m=7.0)
    # item 0: item 1 (10 deg) is within 7 m, so its hardest are item 2 (20 deg), item 3 (90)
    assert hard[0].tolist() == [2, 3]
    # item 1: everything but itself within 7 m is items 0 and 2; only item 3 is a negative
    assert hard[1].tolist() == [3, -1]
    assert hard.shape == (4, 2) and hard.dtype == np.int64
    with pytest.raises(ValueError, match="disagree"):
        hardest_negatives(z, xy[:3], k=1, radius_m=7.0)


def test_mined_order_is_a_permutation_with_each_anchor_beside_its_negatives() -> None:
    rng = np.random.default_rng(0)
    z = rng.normal(size=(50, 8))
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    xy = rng.uniform(0, 100, size=(50, 2))
    hard = hardest_negatives(z, xy, k=3, radius_m=7.0)
    order = mined_order(hard, torch.Generator().manual_seed(1))
    assert sorted(order.tolist()) == list(range(50))
    # the first anchor is followed by its three hardest negatives (nothing placed before it)
    assert order[1:4].tolist() == hard[order[0]].tolist()
    again = mined_order(hard, torch.Generator().manual_seed(1))
    assert (order == again).all()  # deterministic from the generator (same on every rank)
    with pytest.raises(ValueError, match="hard_negatives"):
        MiningConfig(hard_negatives=-1)
    assert not MiningConfig().active and MiningConfig(hard_negatives=10).active
