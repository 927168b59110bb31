from __future__ import annotations

import numpy as np
import pytest
import torch

from diagnosis.multimap import MultiMapConfig, mutual_diagnosis
from tests.diagnosis.fakes import FixedLocalizer


def test_the_map_failing_where_others_succeed_is_flagged() -> None:
    # Maps a, b always top-rank place 0; map c always top-ranks place 1.
    locs = {
        "a": FixedLocalizer([0.7, 0.2, 0.1]),
        "b": FixedLocalizer([0.6, 0.3, 0.1]),
        "c": FixedLocalizer([0.2, 0.7, 0.1]),
    }
    images = torch.zeros(6, 1, 8, 8)
    targets = np.array([0, 0, 0, 1, 1, 1])
    out = mutual_diagnosis(locs, images, targets, MultiMapConfig(min_queries=3))
    assert out.places.tolist() == [0, 1]
    # place 0: c fails while a, b succeed -> c inconsistent 3/3.
    # place 1: a, b fail while only c succeeds -> others consistent 1/2 = 0.5 >= majority,
    # so a and b are blamed at place 1; c is consistent there.
    assert out.inconsistency.tolist() == [[0.0, 0.0, 1.0], [1.0, 1.0, 0.0]]
    assert out.flagged == [(0, "c"), (1, "a"), (1, "b")]
    assert "flagged for re-survey" in out.render()


def test_needs_two_maps_with_one_place_list() -> None:
    with pytest.raises(ValueError, match="at least two maps"):
        mutual_diagnosis({"a": FixedLocalizer([1.0, 0.0])}, torch.zeros(1, 1, 8, 8), np.array([0]))
    with pytest.raises(ValueError, match="different place list"):
        mutual_diagnosis(
            {"a": FixedLocalizer([1.0, 0.0]), "b": FixedLocalizer([1.0, 0.0, 0.0])},
            torch.zeros(1, 1, 8, 8),
            np.array([0]),
        )
