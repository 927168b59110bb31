"""Recall@1 query by query: hand-made answers, intervals, yawed queries."""

from __future__ import annotations

import math

import numpy as np
import pytest

from retrieval.evaluate import Exclusion, recall_at_n
from retrieval.season_recall import recall_difference, recall_interval, top1_hits, yaw_cloud


def test_top1_hits_by_hand_and_as_recall_at_n() -> None:
    db_xy = np.array([[0.0, 0], [10, 0], [100, 0]])
    q_xy = np.array([[1.0, 0], [9, 0], [50, 0], [99, 0]])
    # query 0 answers db 0 (1 m: right); query 1 answers db 0 (9 m: wrong);
    # query 2 has no database item within 5 m (not counted); query 3 answers nothing (-1)
    retrieved = np.array([[0, 1], [0, 1], [1, 0], [-1, -1]])
    hit, counted = top1_hits(q_xy, retrieved, db_xy, 5.0)
    assert hit.tolist() == [True, False, False, False]
    assert counted.tolist() == [True, True, False, True]
    ref = recall_at_n(q_xy, retrieved, db_xy, radii_m=(5.0,), n_max=1)
    assert hit[counted].mean() == pytest.approx(ref.at(5.0, 1))  # 1 of 3
    # an excluded first answer moves the second up: query 1 now answers db 1 (1 m)
    ex = Exclusion.same_traversal(np.array([0, 1, 0, 0]), np.array([1, 0, 0]))
    hit, _ = top1_hits(q_xy, retrieved, db_xy, 5.0, ex)
    assert hit[1]
    with pytest.raises(ValueError, match="retrieved"):
        top1_hits(q_xy, retrieved[:2], db_xy)


def test_recall_interval_brackets_the_value_and_differences_pair() -> None:
    hit = np.array([True] * 80 + [False] * 20)
    r = recall_interval(hit)
    assert r.value == pytest.approx(80.0) and r.low < 80.0 < r.high and r.high - r.low < 20
    same = recall_difference(hit, hit)
    assert same.value == same.low == same.high == 0.0  # paired: identical methods, no spread
    worse = recall_difference(hit, np.roll(hit, 10) & hit)
    assert worse.value == pytest.approx(10.0) and worse.low > 0
    with pytest.raises(ValueError, match="non-empty"):
        recall_interval(np.array([], dtype=bool))


def test_a_left_turn_moves_a_point_ahead_to_the_right() -> None:
    p = np.array([[10.0, 0.0, 1.0, 0.5]])
    turned = yaw_cloud(p, math.pi / 2)
    np.testing.assert_allclose(turned[0], [0.0, -10.0, 1.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(yaw_cloud(turned, -math.pi / 2), p, atol=1e-12)
