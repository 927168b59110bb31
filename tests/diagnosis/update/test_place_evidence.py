"""Place evidence: where the map fails, from the localizer's PDVs (known answers)."""

from __future__ import annotations

import numpy as np
import pytest

from diagnosis.update.place_evidence import EvidenceConfig, place_evidence
from tests.diagnosis.fakes import FixedLocalizer
from tests.fixtures.update import FakeStack, evidence_by_hand


class TestPlaceEvidence:
    def test_failure_is_the_mass_on_wrong_places(self) -> None:
        stack = FakeStack(np.repeat([0, 1], 4), np.array([0, 0, 1, 1, 0, 0, 1, 1]))
        loc = FixedLocalizer([0.7, 0.2, 0.1])  # always place 0 at p = 0.7
        ev = place_evidence(loc, stack, np.arange(4))  # type: ignore[arg-type]
        # place 0: 1 - 0.7 = 0.3; place 1: 1 - 0.2 = 0.8
        np.testing.assert_allclose(ev.failure, [0.3, 0.8], atol=1e-6)
        assert ev.places.tolist() == [0, 1] and ev.counts.tolist() == [2, 2]
        assert ev.sources == ("failure",)

    def test_multimap_blames_this_map_where_others_succeed(self) -> None:
        stack = FakeStack(np.repeat([0, 1], 4), np.array([0, 0, 1, 1, 0, 0, 1, 1]))
        this = FixedLocalizer([0.7, 0.2, 0.1])
        other = FixedLocalizer([0.1, 0.8, 0.1])  # another map that localizes place 1
        ev = place_evidence(this, stack, np.arange(4), others={"SP": other})  # type: ignore[arg-type]
        # place 0: this map right -> 0; place 1: this wrong, the other right -> 1
        np.testing.assert_allclose(ev.multimap, [0.0, 1.0])
        assert ev.sources == ("failure", "multimap")

    def test_weights(self) -> None:
        _, ev = evidence_by_hand()
        ev.change = np.array([1.0, 0.0, 0.5])
        cfg = EvidenceConfig(failure_weight=1.0, multimap_weight=0.0, change_weight=0.2)
        np.testing.assert_allclose(ev.scores(cfg), [0.3, 0.9, 0.6])
        with pytest.raises(ValueError, match="not all 0"):
            EvidenceConfig(failure_weight=0, multimap_weight=0, change_weight=0)
