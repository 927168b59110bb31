"""Localization on the evaluation half: the retrieval hit rule (R@1 within a radius)."""

from __future__ import annotations

import numpy as np

from diagnosis.update.evaluate import metric_name, retrieval_hits
from retrieval.index import build_index
from tests.diagnosis.fakes import FixedLocalizer


def test_a_hit_is_a_top1_item_within_the_radius() -> None:
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[:, 0, 3] = [0.0, 10.0, 20.0]  # database items at x = 0, 10, 20 m
    index = build_index(np.eye(3, dtype=np.float32), poses, np.array([0, 1, 2]), session="WI")
    queries = np.eye(3, dtype=np.float32)[[1, 2, 0]]  # top-1 items 1, 2, 0 (at 10, 20, 0 m)
    xy = np.array([[12.0, 0.0], [20.0, 6.0], [0.0, 5.0]])  # 2 m, 6 m and 5 m away
    assert retrieval_hits(index, queries, xy).tolist() == [True, False, True]
    assert retrieval_hits(index, queries, xy, radius_m=1.0).tolist() == [False, False, False]
    assert metric_name(FixedLocalizer([0.5, 0.5])) == "top-1"  # type: ignore[arg-type]
