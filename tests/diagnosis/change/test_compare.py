"""Classifier vs retrieval: the map rank correlation (known values) and the comparison table."""

from __future__ import annotations

import numpy as np
import pytest

from diagnosis.change.compare import comparison_table, map_rank_correlation
from diagnosis.change.detect import Detection
from diagnosis.score.experiments import PairResult
from toolkit.core.errors import ConfigError


def test_rank_correlation_known_values() -> None:
    x = np.arange(16, dtype=float).reshape(1, 4, 4)
    maps = np.concatenate([x, x, np.zeros_like(x)])
    # same order: 1; reversed: -1; a constant map ranks nothing: NaN.
    got = map_rank_correlation(maps, np.concatenate([x**3, -x, x]))
    assert got[0] == pytest.approx(1.0) and got[1] == pytest.approx(-1.0) and np.isnan(got[2])
    with pytest.raises(ValueError, match="different shapes"):
        map_rank_correlation(maps, maps[:, :2])


def _detection(maps: np.ndarray) -> Detection:
    n = len(maps)
    arrays = {k: np.zeros((n, 1)) for k in Detection.ARRAYS}
    arrays.update(maps=maps, image_ids=np.arange(n))
    return Detection(**arrays, mode="keep", meta={})


def _scores(top1: float, cell_map: float) -> dict[str, object]:
    return {
        "localizer_top1": top1,
        "cell": {"map": cell_map, "positive_rate": 0.1},
        "region": {"ap": 0.5, "positive_rate": 0.2},
    }


def test_table_puts_both_localizers_side_by_side() -> None:
    x = np.random.default_rng(0).random((3, 8, 8))
    pair = PairResult("2012-01-22", "2012-03-31", np.arange(3))
    pair.detections = {"classifier": _detection(x), "retrieval": _detection(-x)}
    pair.truths = {"exact": []}
    pair.scores = {
        "classifier": {"exact": _scores(0.9, 0.3)},
        "retrieval": {"exact": _scores(0.8, 0.2)},
    }
    table = comparison_table(pair, "exact")
    assert table["classifier"]["top1"] == 0.9 and table["retrieval"]["cell_map"] == 0.2
    assert table["map_rank_correlation"] == pytest.approx(-1.0)
    with pytest.raises(ConfigError, match=r"the data truth \(missing: \['data'\]\)"):
        comparison_table(pair, "data")
