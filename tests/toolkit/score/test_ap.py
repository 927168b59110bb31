"""AP definitions: known values, ties, properties (toolkit.score.ap)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from toolkit.score.ap import average_precision, both_aps, interpolated_ap, precision_recall_curve


def test_ap_known_values() -> None:
    # Ranked labels 1 0 1 0: precision at the two positives 1/1 and 2/3 -> AP 5/6.
    s = np.array([0.9, 0.8, 0.7, 0.6])
    assert average_precision(s, np.array([1, 0, 1, 0])) == pytest.approx(5 / 6)
    # Ranked 0 1 1 0: blocks (P, R) = (0, 0), (1/2, 1/2), (2/3, 1), (1/2, 1):
    # AP = 1/2 * 1/2 + 1/2 * 2/3 = 7/12; interpolated precision is 2/3 at every r in [0, 0.5].
    labels = np.array([0, 1, 1, 0], dtype=bool)
    assert average_precision(s, labels) == pytest.approx(7 / 12)
    assert interpolated_ap(s, labels) == pytest.approx(2 / 3)
    # Ranked 1 0 0 1, VOC-style 11 points on [0, 1]: r = 0..0.5 (6 points) see precision 1,
    # r = 0.6..1 (5 points) see 1/2 -> (6 + 2.5) / 11. On [0, 0.5] (51 points): 1.
    labels = np.array([1, 0, 0, 1], dtype=bool)
    assert interpolated_ap(s, labels, n_points=11, max_recall=1.0) == pytest.approx(8.5 / 11)
    assert interpolated_ap(s, labels) == 1.0
    precision, recall, thresholds = precision_recall_curve(s, labels)
    assert np.allclose(precision, [1, 1 / 2, 1 / 3, 1 / 2]) and np.allclose(recall, [0.5] * 3 + [1])
    assert np.array_equal(thresholds, s)


def test_ties_form_one_block() -> None:
    # Three tied items holding one of two positives, then the other: blocks (P, R) =
    # (1/3, 1/2), (2/4, 1) -> AP = 1/2 * 1/3 + 1/2 * 1/2 = 5/12, whatever the tied order.
    s = np.array([0.5, 0.5, 0.5, 0.1])
    for labels in ([1, 0, 0, 1], [0, 1, 0, 1], [0, 0, 1, 1]):
        assert average_precision(s, np.array(labels)) == pytest.approx(5 / 12)
    precision, recall, thresholds = precision_recall_curve(s, np.array([0, 0, 1, 1]))
    assert np.allclose(precision, [1 / 3, 1 / 2]) and np.array_equal(thresholds, [0.5, 0.1])
    assert np.allclose(recall, [0.5, 1.0])


def test_no_positive_is_nan_and_bad_input_raises() -> None:
    assert np.isnan(average_precision(np.ones(3), np.zeros(3, bool)))
    assert np.isnan(interpolated_ap(np.ones(3), np.zeros(3, bool)))
    with pytest.raises(ValueError, match="1-D of one length"):
        average_precision(np.ones(3), np.ones(4, bool))
    with pytest.raises(ValueError, match="1 scores are NaN or infinite"):
        average_precision(np.array([0.1, np.nan]), np.array([True, False]))
    with pytest.raises(ValueError, match="labels must be boolean"):
        average_precision(np.ones(2), np.array([0, 2]))
    with pytest.raises(ValueError, match="max_recall in"):
        interpolated_ap(np.ones(2), np.ones(2, bool), max_recall=1.5)


label_arrays = hnp.arrays(bool, st.integers(2, 200)).filter(lambda y: 0 < y.sum() < len(y))


@settings(max_examples=60, deadline=None)
@given(label_arrays, st.integers(0, 2**32 - 1))
def test_perfect_ranking_scores_one(labels: np.ndarray, seed: int) -> None:
    noise = np.random.default_rng(seed).random(len(labels))
    scores = 2.0 * labels + noise  # every positive above every negative
    assert average_precision(scores, labels) == 1.0
    assert interpolated_ap(scores, labels) == 1.0


@settings(max_examples=60, deadline=None)
@given(label_arrays, st.integers(0, 2**32 - 1))
def test_reversed_ranking_scores_at_most_the_positive_rate(labels: np.ndarray, seed: int) -> None:
    # All-point AP: the k-th positive sits at rank N - P + k with precision k / (N - P + k),
    # increasing in k up to P / N, so their mean is <= P / N. Interpolated AP: the best
    # precision at any recall is the last one, P / N, so it equals the positive rate.
    noise = np.random.default_rng(seed).random(len(labels))
    scores = -2.0 * labels + noise
    rate = labels.mean()
    assert average_precision(scores, labels) <= rate + 1e-12
    assert interpolated_ap(scores, labels) == pytest.approx(rate, abs=1e-12)


@settings(max_examples=60, deadline=None)
@given(hnp.arrays(np.int64, st.integers(2, 100), elements=st.integers(-20, 20)), st.data())
def test_monotone_rescaling_changes_nothing(raw: np.ndarray, data: st.DataObject) -> None:
    labels = data.draw(hnp.arrays(bool, len(raw)))
    scores = raw.astype(np.float64)
    for f in (lambda x: 3 * x + 1, lambda x: x**3, lambda x: np.exp(x / 7)):
        assert average_precision(f(scores), labels) == average_precision(scores, labels) or (
            not labels.any()
        )
        assert interpolated_ap(f(scores), labels) == interpolated_ap(scores, labels) or (
            not labels.any()
        )
    order = np.random.default_rng(0).permutation(len(raw))  # input order does not matter
    same = average_precision(scores[order], labels[order]) == average_precision(scores, labels)
    assert same or not labels.any()


def test_both_aps_is_each_ap_from_one_sort() -> None:
    rng = np.random.default_rng(4)
    s, y = np.round(rng.random(300), 1), rng.random(300) < 0.2
    assert both_aps(s, y) == (average_precision(s, y), interpolated_ap(s, y))
    assert both_aps(s, y, 11, 1.0) == (average_precision(s, y), interpolated_ap(s, y, 11, 1.0))
