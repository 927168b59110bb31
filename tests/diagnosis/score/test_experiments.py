"""The scoring experiments' names of season pairs (the tables' and figures' labels)."""

from __future__ import annotations

from diagnosis.score.experiments import pair_name, season_label


def test_a_pair_is_named_by_its_season_labels() -> None:
    assert season_label("2012-01-22") == "WI"
    assert pair_name("2012-01-22", "2012-03-31") == "WI->SP"
    # a session of no known season keeps its own name
    assert pair_name("2012-01-22", "my-drive") == "WI->my-drive"
