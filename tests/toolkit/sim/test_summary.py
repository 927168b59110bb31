"""The SimSummary of a written world."""

from __future__ import annotations

from tests.fixtures.sim import Tiny
from toolkit.sim import (
    MAP_SEASON,
    SEASONS,
)


class TestOutputs:
    def test_summary_counts(self, tiny: Tiny) -> None:
        summary = tiny.summary
        assert summary.places >= 6
        assert summary.traversals == {s: 3 if s == MAP_SEASON else 1 for s in SEASONS}
        assert summary.body_height_m == 0.5
        assert all(summary.changed_objects[f"{MAP_SEASON}/{s}"] > 0 for s in SEASONS[1:])
        assert (
            summary.changed_point_fraction["2012-08-04"]
            > summary.changed_point_fraction[MAP_SEASON]
        )
