from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from toolkit.score.ap import average_precision
from toolkit.score.bootstrap import (
    mean_difference,
    paired_bootstrap,
    pooled_ap_ratio,
    ratio_of_means,
)


def test_constant_statistic_has_a_point_interval() -> None:
    iv = paired_bootstrap(lambda idx: 2.0, 5, resamples=50)
    assert (iv.value, iv.low, iv.high) == (2.0, 2.0, 2.0)


def test_deterministic_from_seed() -> None:
    a = np.random.default_rng(1).random(20)
    one = ratio_of_means(a, np.ones(20), resamples=200, seed=3)
    two = ratio_of_means(a, np.ones(20), resamples=200, seed=3)
    assert one == two


def test_ratio_of_means_known_value_and_interval_brackets_it() -> None:
    # method AP 0.4 on half the images, 0.2 on the rest; random 0.1 everywhere -> 3x
    num = np.array([0.4, 0.2] * 10)
    iv = ratio_of_means(num, np.full(20, 0.1), resamples=500)
    assert iv.value == pytest.approx(3.0)
    assert 2.0 <= iv.low <= 3.0 <= iv.high <= 4.0


def test_ratio_of_means_leaves_out_nan_images() -> None:
    iv = ratio_of_means(np.array([0.5, np.nan, 0.5]), np.array([0.25, 0.25, np.nan]))
    assert iv.value == pytest.approx(2.0)


def test_pooled_ap_ratio_against_random_and_a_reference() -> None:
    labels = np.array([[True, False, False, False]] * 6)
    perfect = labels.astype(float)
    iv = pooled_ap_ratio(perfect, labels, resamples=100)
    assert iv.value == pytest.approx(4.0) and iv.low == pytest.approx(4.0)
    same = pooled_ap_ratio(perfect, labels, reference=perfect, resamples=100)
    assert same.value == same.low == same.high == pytest.approx(1.0)


@settings(max_examples=30, deadline=None)
@given(st.integers(2, 12), st.integers(0, 10_000))
def test_paired_interval_contains_full_sample_ratio_of_identical_methods(b: int, seed: int) -> None:
    # A method compared with itself is 1.0 on every resample, whatever the data.
    rng = np.random.default_rng(seed)
    s = rng.random((b, 5))
    y = rng.random((b, 5)) < 0.3
    y[0, 0] = True
    iv = pooled_ap_ratio(s, y, reference=s, resamples=30)
    assert iv.low == pytest.approx(1.0) and iv.high == pytest.approx(1.0)
    assert iv.value == pytest.approx(
        average_precision(s.ravel(), y.ravel()) / average_precision(s.ravel(), y.ravel())
    )


def _pooled_by_definition(
    s: np.ndarray, y: np.ndarray, u: np.ndarray, ref: np.ndarray | None, seed: int, r: int
) -> tuple[float, float, float]:
    """The region ratio as defined: each resample's images pooled (an image drawn twice
    twice) and ranked on their own, one resample at a time (the draws of paired_bootstrap)."""

    def ratio(idx: np.ndarray) -> float:
        keep = u[idx]
        yy = y[idx][keep]
        if not yy.any():
            return float("nan")
        den = yy.mean() if ref is None else average_precision(ref[idx][keep], yy)
        return average_precision(s[idx][keep], yy) / den if den > 0 else float("nan")

    value = ratio(np.arange(len(s)))
    rng = np.random.default_rng(seed)
    draws = np.array([ratio(rng.integers(0, len(s), len(s))) for _ in range(r)])
    draws = draws[np.isfinite(draws)]
    if len(draws) < 10:
        return value, float("nan"), float("nan")
    low, high = np.percentile(draws, [2.5, 97.5])
    return value, float(low), float(high)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000), b=st.integers(1, 9), m=st.integers(1, 6),
    rate=st.floats(0.0, 0.6), with_reference=st.booleans(),
)  # fmt: skip
def test_pooled_ap_ratio_equals_its_definition(
    seed: int, b: int, m: int, rate: float, with_reference: bool
) -> None:
    # Sorted once with each draw's image counts as weights, the interval is the one of
    # ranking every resampled pool on its own (scores in tenths: many ties across images).
    rng = np.random.default_rng(seed)
    s = np.round(rng.random((b, m)), 1)
    y = rng.random((b, m)) < rate
    u = rng.random((b, m)) < 0.8
    ref = np.round(rng.random((b, m)), 1) if with_reference else None
    got = pooled_ap_ratio(s, y, ref, u, resamples=60, seed=seed).as_tuple()
    np.testing.assert_allclose(got, _pooled_by_definition(s, y, u, ref, seed, 60), rtol=1e-12)


def test_bad_arguments() -> None:
    with pytest.raises(ValueError):
        paired_bootstrap(lambda idx: 1.0, 0)
    with pytest.raises(ValueError, match="numerator"):
        ratio_of_means(np.ones(3), np.ones(4))
    with pytest.raises(ValueError, match="scores and labels"):
        pooled_ap_ratio(np.ones((2, 3)), np.ones((2, 4), bool))


class TestMeanDifference:
    """The gain of one run over another on the same images (the map update's comparison)."""

    def test_known_answers(self) -> None:
        assert mean_difference(np.ones(20), np.zeros(20)).as_tuple() == (1.0, 1.0, 1.0)
        assert mean_difference(np.ones(20), np.ones(20)).as_tuple() == (0.0, 0.0, 0.0)

    def test_interval_contains_the_mean_and_is_seeded(self) -> None:
        rng = np.random.default_rng(1)
        a, b = rng.random(200) < 0.8, rng.random(200) < 0.6
        mean, lo, hi = mean_difference(a, b, resamples=500, seed=3).as_tuple()
        assert lo < mean < hi and mean == pytest.approx(a.mean() - b.mean())
        assert mean_difference(a, b, resamples=500, seed=3).as_tuple() == (mean, lo, hi)

    def test_draws_all_resamples_at_once(self) -> None:
        # batched: one [R, E] draw of the seeded generator (the map update's figures).
        a, b = np.arange(7.0), np.zeros(7)
        idx = np.random.default_rng(0).integers(0, 7, size=(300, 7))
        means = a[idx].mean(axis=1)
        tail = 50.0 * (1.0 - 0.95)
        iv = mean_difference(a, b, resamples=300)
        assert (iv.low, iv.high) == tuple(np.percentile(means, [tail, 100.0 - tail]))

    def test_shape_error(self) -> None:
        with pytest.raises(ValueError, match="equal, non-empty"):
            mean_difference(np.zeros(0), np.zeros(0))
