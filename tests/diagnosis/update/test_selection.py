"""Which update-half images an update re-surveys, within a budget (known answers)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from diagnosis.update.halves import Halves
from diagnosis.update.selection import (
    SELECTIONS,
    SelectConfig,
    budget_count,
    select_images,
)
from tests.fixtures.update import evidence_by_hand
from toolkit.core.errors import ConfigError


class TestSelection:
    def test_diagnosis_spends_the_budget_in_evidence_order(self) -> None:
        halves, ev = evidence_by_hand()
        places = np.array([0, 0, 1, 1, 1, 2, 2, 0, 1, 2])
        cfg = SelectConfig(select="diagnosis", survey_fraction=4 / 7, unit="place")
        sel = select_images(halves, cfg, places, ev)
        # place 1 first (failure 0.9): images 3 and 4 (1.0, tie broken by index), then 2 (0.7);
        # then place 2 (0.5): its worst image 6 (0.8). Place 0 (0.1) gets nothing.
        assert sel.order.tolist() == [3, 4, 2, 6]
        assert sel.places == (1, 2)
        assert sel.indices.tolist() == [2, 3, 4, 6]

    def test_image_unit_ranks_images_first(self) -> None:
        halves, ev = evidence_by_hand()
        cfg = SelectConfig(select="diagnosis", survey_fraction=4 / 7, unit="image")
        sel = select_images(halves, cfg, np.zeros(10, int), ev)
        # failures 1.0, 1.0 (place 1), 0.8 (place 2), 0.7 (place 1)
        assert sel.order.tolist() == [3, 4, 6, 2]

    def test_spacing_defers_near_duplicates(self) -> None:
        halves, ev = evidence_by_hand()
        ev.image_xy = np.stack([10.0 * np.arange(7), np.zeros(7)], axis=1)
        ev.image_xy[4] = ev.image_xy[3] + [1.0, 0.0]  # image 4 is 1 m from image 3
        cfg = SelectConfig(select="diagnosis", survey_fraction=4 / 7, unit="image", spacing_m=2.0)
        # image order 3, 4, 6, 2, ...: 4 lies within 2 m of 3 and waits behind the rest
        assert select_images(halves, cfg, np.zeros(10, int), ev).order.tolist() == [3, 6, 2, 5]

    def test_multimap_evidence_reorders_places(self) -> None:
        halves, ev = evidence_by_hand()
        ev.multimap = np.array([1.0, 0.0, 0.0])  # place 0: the other maps localize, this fails
        cfg = SelectConfig(select="diagnosis", survey_fraction=2 / 7, unit="place")
        sel = select_images(halves, cfg, np.array([0, 0, 1, 1, 1, 2, 2, 0, 1, 2]), ev)
        # scores 0.1 + 0.5 * 1 = 0.6 > 0.5: place 0 now comes second; budget 2 still place 1
        assert sel.places == (1,)
        sel = select_images(
            halves,
            SelectConfig(survey_fraction=5 / 7, unit="place"),
            np.array([0, 0, 1, 1, 1, 2, 2]),
            ev,
        )
        assert sel.places == (1, 0)

    @settings(max_examples=40, deadline=None)
    @given(
        u=st.integers(1, 60),
        fraction=st.floats(0.01, 1.0),
        seed=st.integers(0, 99),
        method=st.sampled_from(["random", "uniform"]),
    )
    def test_random_and_uniform_spend_exactly_the_budget(
        self, u: int, fraction: float, seed: int, method: str
    ) -> None:
        halves = Halves(np.arange(u) * 2, np.arange(u) * 2 + 1, (0,), (1,))  # interleaved
        sel = select_images(
            halves,
            SelectConfig(select=method, survey_fraction=fraction, seed=seed),
            np.zeros(2 * u, int),
        )
        assert len(sel.indices) == budget_count(fraction, u) == max(1, min(u, round(fraction * u)))
        assert len(np.unique(sel.indices)) == len(sel.indices)
        assert np.isin(sel.indices, halves.update).all()
        assert not np.isin(sel.indices, halves.evaluate).any()

    def test_uniform_is_evenly_spaced(self) -> None:
        halves = Halves(np.arange(100, 110), np.arange(5), (1,), (0,))
        sel = select_images(
            halves, SelectConfig(select="uniform", survey_fraction=0.4), np.zeros(110, int)
        )
        # 4 of 10: positions floor((k + 0.5) * 2.5) = 1, 3, 6, 8
        assert sel.indices.tolist() == [101, 103, 106, 108]

    def test_random_is_seeded(self) -> None:
        halves = Halves(np.arange(50), np.arange(50, 60), (0,), (1,))
        a, b, c = (
            select_images(
                halves,
                SelectConfig(select="random", survey_fraction=0.2, seed=s),
                np.zeros(60, int),
            )
            for s in (3, 3, 4)
        )
        assert np.array_equal(a.indices, b.indices) and not np.array_equal(a.indices, c.indices)

    def test_all_takes_the_whole_update_half(self) -> None:
        halves, _ = evidence_by_hand()
        sel = select_images(
            halves, SelectConfig(select="all", survey_fraction=0.05), np.zeros(10, int)
        )
        assert sel.indices.tolist() == list(range(7)) and sel.survey_fraction == 1.0

    def test_every_method_keeps_off_the_evaluation_half(self) -> None:
        halves, ev = evidence_by_hand()
        for method in SELECTIONS:
            for fraction in (0.05, 0.5, 1.0):
                sel = select_images(
                    halves,
                    SelectConfig(select=method, survey_fraction=fraction),
                    np.zeros(10, int),
                    ev,
                )
                assert not np.isin(sel.order, halves.evaluate).any(), method

    def test_errors(self) -> None:
        halves, ev = evidence_by_hand()
        with pytest.raises(ConfigError, match="needs the place evidence"):
            select_images(halves, SelectConfig(), np.zeros(10, int))
        with pytest.raises(
            ValueError, match=r"SelectConfig.survey_fraction must be a number in \(0, 1\]"
        ):
            SelectConfig(survey_fraction=0.0)
        with pytest.raises(ConfigError, match="survey fraction"):
            budget_count(1.5, 10)
        other = Halves(np.arange(1, 8), np.arange(8, 10), (0,), (1,))
        with pytest.raises(ValueError, match="other images than the update half"):
            select_images(other, SelectConfig(), np.zeros(10, int), ev)


def test_selection_registry_matches_the_cli_choices() -> None:
    from typing import get_args, get_type_hints

    assert set(get_args(get_type_hints(SelectConfig)["select"])) == set(SELECTIONS)
    assert torch.is_tensor(torch.zeros(1))
