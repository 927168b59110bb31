from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from diagnosis.evidence.nuisance import NuisanceConfig, drop_points, foliage, seasonal_nuisance


def _points(seed: int = 0, n: int = 200) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = np.zeros((1, 32, 32), dtype=np.float32)
    r, c = rng.integers(0, 32, size=(2, n))
    x[0, r, c] = rng.uniform(0.1, 1.0, size=n)
    return x


def test_dropout_known_answers() -> None:
    x, rng = _points(), np.random.default_rng(0)
    assert np.array_equal(drop_points(x, 0.0, rng), x)
    assert drop_points(x, 1.0, rng).sum() == 0


def test_foliage_changes_only_its_disc() -> None:
    x, rng = _points(), np.random.default_rng(1)
    for grow in (False, True):
        out = foliage(x, (8.0, 8.0), 4.0, grow, 1.0, rng)
        rr, cc = np.ogrid[:32, :32]
        outside = (rr - 8) ** 2 + (cc - 8) ** 2 > 16
        assert np.array_equal(out[:, outside], x[:, outside])
        occupied, now = x[0] > 0, out[0] > 0
        if grow:  # growth only adds points, each beside an existing one
            assert (now >= occupied).all() and (now.sum() >= occupied.sum())
        else:
            assert (now <= occupied).all()


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_nuisance_is_deterministic_and_in_range(seed: int) -> None:
    x = _points(seed)
    a = seasonal_nuisance(x, NuisanceConfig(), np.random.default_rng(seed))
    b = seasonal_nuisance(x, NuisanceConfig(), np.random.default_rng(seed))
    assert np.array_equal(a, b) and a.min() >= 0 and a.max() <= 1


def test_config_is_checked() -> None:
    with pytest.raises(ValueError, match="dropout"):
        NuisanceConfig(dropout=1.5)
