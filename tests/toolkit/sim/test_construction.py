"""A construction site: fenced from the second season on, or none where the block has no room."""

from __future__ import annotations

import numpy as np

from toolkit.sim.construction import construction_site
from toolkit.sim.lot import Lot
from toolkit.sim.objects import KIND_CODE, ObjectSet, season_mask


def test_a_site_is_fenced_inside_its_block_after_the_first_season() -> None:
    lot = Lot(np.array([[0.0, 0.0], [80.0, 0.0], [80.0, 60.0], [0.0, 60.0]]))
    objs = ObjectSet.empty()
    site = construction_site(lot, objs, np.random.default_rng(0))
    assert site is not None and site.shape == (4, 2)
    assert (site >= 0).all() and (site[:, 0] <= 80).all() and (site[:, 1] <= 60).all()
    fences = [m for k, m in zip(objs.kinds, objs.masks) if k == KIND_CODE["construction_fence"]]
    assert fences == [season_mask([1, 2, 3])] * 4  # one fence per side, absent in winter


def test_a_block_too_small_gets_no_site() -> None:
    lot = Lot(np.array([[0.0, 0.0], [15.0, 0.0], [15.0, 15.0], [0.0, 15.0]]))
    objs = ObjectSet.empty()
    assert construction_site(lot, objs, np.random.default_rng(0)) is None
    assert len(objs) == 1  # only the ground
