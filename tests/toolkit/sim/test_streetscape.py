"""Road sides: kerbs on both sides, nothing else near the intersections."""

from __future__ import annotations

import numpy as np

from toolkit.sim import sim_config
from toolkit.sim.objects import KIND_CODE, ObjectSet
from toolkit.sim.seasons import Slots
from toolkit.sim.streetscape import CORNER_CLEAR_M, road_side


def test_a_road_shorter_than_its_clear_corners_gets_only_kerbs() -> None:
    objs, slots = ObjectSet.empty(), Slots()
    road_side(sim_config("tiny"), np.zeros(2), np.array([2 * CORNER_CLEAR_M - 1.0, 0.0]), objs,
              slots, np.random.default_rng(0))  # fmt: skip
    assert objs.kinds[1:] == [KIND_CODE["kerb"]] * 2
    assert slots == Slots()


def test_road_side_objects_stand_beside_the_road_away_from_the_corners() -> None:
    cfg = sim_config("tiny")
    objs, slots = ObjectSet.empty(), Slots()
    road_side(cfg, np.zeros(2), np.array([0.0, 100.0]), objs, slots, np.random.default_rng(3))
    table = objs.table()
    kerb = np.isin(table["obj"], [i for i, k in enumerate(objs.kinds) if k == KIND_CODE["kerb"]])
    others = table[~kerb]
    assert len(others) > 10
    # Outside the carriageway, inside the corners' clearance (plus a crown's or bench's size).
    assert (np.abs(others["x"]) >= cfg.road_half_width_m).all()
    assert (others["y"] > CORNER_CLEAR_M - 4).all() and (
        others["y"] < 100 - CORNER_CLEAR_M + 4
    ).all()
    for _x, y, _ in slots.cars + slots.furniture + slots.bicycles:
        assert CORNER_CLEAR_M - 1 <= y <= 100 - CORNER_CLEAR_M + 1
