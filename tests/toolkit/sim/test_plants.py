"""Trees: one crown instance per season they stand in (deciduous), one static conifer."""

from __future__ import annotations

import numpy as np

from toolkit.sim.objects import ALL_SEASONS, KIND_CODE, ObjectSet, season_mask
from toolkit.sim.plants import add_bush, add_tree, hedge_part


def test_a_tree_is_a_trunk_and_a_crown_per_season_or_one_conifer() -> None:
    kinds = set()
    for seed in range(30):
        objs = ObjectSet.empty()
        add_tree(objs, 5.0, -2.0, np.random.default_rng(seed), season_mask([0, 2]))
        added = [(k, m) for k, m in zip(objs.kinds[1:], objs.masks[1:])]
        if added[0][0] == KIND_CODE["conifer"]:
            assert added == [(KIND_CODE["conifer"], season_mask([0, 2]))]
        else:
            # The trunk stands whenever the tree does; a crown of its own for WI and for SU.
            assert added == [
                (KIND_CODE["trunk"], season_mask([0, 2])),
                (KIND_CODE["crown"], season_mask([0])),
                (KIND_CODE["crown"], season_mask([2])),
            ]
        kinds.add(added[0][0])
        table = objs.table()
        assert (table["x"] == 5.0).all() and (table["y"] == -2.0).all()
    assert kinds == {KIND_CODE["conifer"], KIND_CODE["trunk"]}


def test_bushes_and_hedges_are_static_and_in_the_band() -> None:
    rng = np.random.default_rng(0)
    objs = ObjectSet.empty()
    add_bush(objs, 1.0, 1.0, rng)
    assert objs.kinds[1] == KIND_CODE["bush"] and objs.masks[1] == ALL_SEASONS
    _, x, y, length, width, yaw, z0, z1 = hedge_part(0.0, 1.0, 6.0, 0.3, rng)
    assert (x, y, length, yaw, z0) == (0.0, 1.0, 6.0, 0.3, 0.0)
    assert 0.6 <= width <= 1.4 and 0.8 <= z1 <= 1.7
