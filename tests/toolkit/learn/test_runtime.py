"""The training process runtime: per-rank shares of a global batch, running means, devices."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.core.errors import ConfigError
from toolkit.learn.runtime import (
    Dist,
    RunningMean,
    epoch_batches,
    epoch_generator,
    resolve_device,
)


def test_the_ranks_shares_make_the_single_process_batches() -> None:
    """Two ranks of a global batch of 4 over 10 samples: each takes 2 contiguous indices of
    every batch, and together they are exactly the one-process batches (drop_last: 2 batches)."""
    one = list(epoch_batches(10, 4, epoch_generator(3, 1), Dist()))
    ranks = [list(epoch_batches(10, 4, epoch_generator(3, 1), Dist(r, 2, r))) for r in (0, 1)]
    assert [len(b) for b in one] == [4, 4]
    for b, (r0, r1) in enumerate(zip(*ranks)):
        assert np.array_equal(np.concatenate([r0, r1]), one[b])


def test_the_order_is_a_function_of_seed_and_epoch() -> None:
    def order(seed: int, epoch: int) -> list[int]:
        return np.concatenate(
            list(epoch_batches(8, 2, epoch_generator(seed, epoch), Dist()))
        ).tolist()

    assert order(0, 1) == order(0, 1)
    assert order(0, 1) != order(0, 2) and sorted(order(0, 2)) == list(range(8))


def test_batches_that_do_not_split_or_fill_are_refused() -> None:
    with pytest.raises(ConfigError, match="global batch 3 does not split over 2 processes"):
        next(epoch_batches(10, 3, epoch_generator(0, 0), Dist(0, 2, 0)))
    with pytest.raises(ConfigError, match="3 training samples are fewer than one batch of 4"):
        next(epoch_batches(3, 4, epoch_generator(0, 0), Dist()))


def test_running_mean() -> None:
    mean = RunningMean()
    mean.update({"loss": 1.0})
    mean.update({"loss": 2.0, "acc": 0.5})
    assert mean.means() == {"loss": 1.5, "acc": 0.25}  # acc: 0.5 over 2 updates


def test_devices() -> None:
    assert resolve_device("cpu").type == "cpu"
    with pytest.raises(ConfigError, match="unknown device 'tpu'"):
        resolve_device("tpu")
