"""Point level: live points back-projected to hand-made change maps (toolkit.score.points)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.fixtures.truth import truth
from toolkit.datasets.scan import Scan
from toolkit.image.bev import BEVConfig
from toolkit.score.metrics import render
from toolkit.score.points import point_level, truth_flag_rates


def test_point_level_hand_made() -> None:
    # 4 x 4 image of 1 m cells (row = floor(2 - x), col = floor(2 - y)), identity pose. Points:
    # cells (0, 0) changed, (1, 1) changed, (2, 2) static, (3, 3) static; one above the band
    # and one outside the window (ignored). Map: (0, 0) 0.9, (1, 1) 0.1, (2, 2) 0.8.
    bev = BEVConfig(size=4, resolution_m=1.0)
    points = np.array(
        [[1.5, 1.5, 1], [0.5, 0.5, 1], [-0.5, -0.5, 1], [-1.5, -1.5, 1], [0.5, 0.5, 3], [10, 0, 1]],
        np.float32,
    )
    scan = Scan(np.c_[points, np.zeros(6, np.float32)], np.eye(4), 0, "s")
    labels = np.array([True, True, False, False, True, True])
    change = np.zeros((1, 4, 4))
    change[0, 0, 0], change[0, 1, 1], change[0, 2, 2] = 0.9, 0.1, 0.8
    # Threshold 0.5 flags (0, 0) and (2, 2), 2 of the 4 occupied cells: changed found 1/2,
    # static kept 1/2.
    result = point_level(change, [scan], [labels], bev, threshold=0.5)
    assert (result.changed_found, result.static_kept) == (0.5, 0.5)
    assert (result.changed_points, result.static_points) == (2, 2)
    assert result.flagged_fraction == 2 / 4
    assert render(result).startswith(
        "changed points found 0.500 (random 0.500), static points kept 0.500"
    )
    # Only occupied cells are flagged: (1, 2) scores highest but holds no point.
    change[0, 1, 2] = 1.0
    assert point_level(change, [scan], [labels], bev, threshold=0.5).flagged_fraction == 2 / 4
    # Flag as many cells as a truth with 1 changed of 4 occupied: the top occupied one, (0, 0).
    top = point_level(change, [scan], [labels], bev, flag_rates=[1 / 4])
    assert (top.changed_found, top.static_kept, top.thresholds[0]) == (0.5, 1.0, 0.9)
    # Ties: an all-zero map flags the lowest occupied pixel indices first: (0, 0), (1, 1).
    tied = point_level(np.zeros((1, 4, 4)), [scan], [labels], bev, flag_rates=[2 / 4])
    assert tied.changed_found == 1.0 and tied.static_kept == 1.0
    with pytest.raises(ValueError, match="exactly one of threshold and flag_rates"):
        point_level(change, [scan], [labels], bev)
    with pytest.raises(ValueError, match=r"scan 0: \(2,\) labels for 6 points"):
        point_level(change, [scan], [labels[:2]], bev, threshold=0.5)


def test_truth_flag_rates() -> None:
    changed = np.zeros((8, 8), dtype=bool)
    changed[0, :4] = True
    occupied = np.zeros((8, 8), dtype=bool)
    occupied[:2] = True  # 16 occupied cells, 4 of them changed
    assert truth_flag_rates([truth(changed, occupied)]).tolist() == [4 / 16]
    assert truth_flag_rates([truth(changed), truth(~changed)]).tolist() == [1.0, 1.0]
