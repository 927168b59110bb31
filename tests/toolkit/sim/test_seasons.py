"""Season occupancy schedules and the change rate they give."""

from __future__ import annotations

import numpy as np

from tests.fixtures.sim import MOVABLE
from toolkit.sim import (
    MAP_SEASON,
    World,
    sim_config,
)
from toolkit.sim.seasons import occupancy_schedule


class TestChangeRate:
    def test_schedule_changes_exactly_the_rate(self) -> None:
        # 100 slots at occupancy 0.5 -> 50 instances; a rate of 0.2 removes round(0.2 * 50) = 10
        # per season step and as many arrive, so every season holds 50.
        rng = np.random.default_rng(0)
        schedule = occupancy_schedule(100, 0.5, 0.2, rng)
        present = [{(s, k0) for s, k0, k1 in schedule if k0 <= k <= k1} for k in range(4)]
        assert [len(p) for p in present] == [50, 50, 50, 50]
        assert [len(present[k] - present[k + 1]) for k in range(3)] == [10, 10, 10]

    def test_changed_point_fraction_grows_with_change_rate(self) -> None:
        # From WI to SP a rate r swaps r of the cars and furniture: changed points on them scale
        # about with r; foliage and the construction site change alike for every rate.
        fractions, movable = [], []
        for rate in (0.05, 0.6):
            world = World(sim_config("tiny", change_rate=rate), 0)
            changed_lut = world.present("SP") ^ world.present(MAP_SEASON)
            movable_lut = np.isin([world.kind_of(i) for i in range(world.n_objects)], MOVABLE)
            changed = moved = total = 0
            for pose in world.traversals["2012-03-31"][0].poses[::6]:
                _, labels = world.raycast("SP", pose)
                changed += int(changed_lut[labels].sum())
                moved += int((changed_lut & movable_lut)[labels].sum())
                total += len(labels)
            fractions.append(changed / total)
            movable.append(moved / total)
        assert fractions[1] > fractions[0]
        assert movable[1] > 4 * movable[0] > 0
