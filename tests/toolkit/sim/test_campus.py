"""The campus: one block per grid cell, every static object and slot inside the world."""

from __future__ import annotations

import numpy as np

from toolkit.sim import sim_config
from toolkit.sim.campus import build_campus
from toolkit.sim.route import build_roads


def test_the_campus_fills_every_block_of_the_road_grid() -> None:
    cfg = sim_config("tiny")
    rng = np.random.default_rng(0)
    roads = build_roads(cfg, rng)
    campus = build_campus(cfg, roads, rng)
    nx, ny = roads.nodes.shape[:2]
    assert len(campus.blocks) == (nx - 1) * (ny - 1)
    assert {kind for kind, _ in campus.blocks} <= {"parking", "park", "buildings"}
    assert len(campus.sites) <= cfg.construction_sites
    lo = roads.nodes.reshape(-1, 2).min(axis=0) - cfg.road_half_width_m - cfg.sidewalk_m
    hi = roads.nodes.reshape(-1, 2).max(axis=0) + cfg.road_half_width_m + cfg.sidewalk_m
    table = campus.objects.table()
    xy = np.c_[table["x"], table["y"]]
    assert ((xy > lo - 5) & (xy < hi + 5)).all()
    assert len(campus.slots.cars) > 0 and len(campus.slots.furniture) > 0
    # The same seed builds the same campus, part for part.
    rng = np.random.default_rng(0)
    again = build_campus(cfg, build_roads(cfg, rng), rng)
    np.testing.assert_array_equal(again.objects.table(), table)
