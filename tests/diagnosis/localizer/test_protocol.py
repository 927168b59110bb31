"""The localizer protocol's helpers on PDVs: place columns, ranks, entropy (known values)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from diagnosis.localizer.protocol import check_images, entropy, place_columns, rank_of


def test_place_columns_maps_ids_to_columns() -> None:
    places = np.array([5, 2, 9])
    assert place_columns(places, np.array([9, 5, 2, 9])).tolist() == [2, 0, 1, 2]
    assert place_columns(places, torch.tensor([2])).tolist() == [1]
    with pytest.raises(
        ValueError, match=r"place id\(s\) \[7\] unknown to the localizer \(it knows 3"
    ):
        place_columns(places, np.array([5, 7]))


def test_ranks_count_ties_against_the_target_and_entropy_is_in_nats() -> None:
    probs = torch.tensor([[0.5, 0.3, 0.2], [0.25, 0.25, 0.5], [1 / 3, 1 / 3, 1 / 3]])
    assert rank_of(probs, torch.tensor([0, 1, 2])).tolist() == [1, 2, 1]
    assert rank_of(probs, torch.tensor([2, 0, 0])).tolist() == [3, 2, 1]
    h = entropy(torch.tensor([[0.25] * 4, [1.0, 0.0, 0.0, 0.0]]))
    torch.testing.assert_close(h, torch.tensor([math.log(4), 0.0]))


def test_check_images_names_the_expected_shape() -> None:
    check_images(torch.zeros(2, 1, 8, 8), (1, 8, 8))
    with pytest.raises(ValueError, match=r"expected images \[B, 1, 8, 8\], got \[1, 8, 8\]"):
        check_images(torch.zeros(1, 8, 8), (1, 8, 8))
