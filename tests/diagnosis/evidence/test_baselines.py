from __future__ import annotations

import numpy as np
import pytest
import torch

from diagnosis.evidence.baselines import BASELINES, baseline_maps, box_mean, window_means


def _images() -> torch.Tensor:
    x = torch.zeros(2, 1, 8, 8)
    x[0, 0, 2, 3] = 0.5
    x[1, 0, :, :4] = 1.0
    return x


def test_every_baseline_gives_a_finite_map_per_image() -> None:
    maps = baseline_maps(_images())
    assert set(maps) == set(BASELINES)
    for m in maps.values():
        assert m.shape == (2, 8, 8) and np.isfinite(m).all()


def test_known_values() -> None:
    maps = baseline_maps(_images(), ["empty", "sparse-3", "high", "far"])
    assert maps["empty"][0, 2, 3] == 0.0 and maps["empty"][0, 0, 0] == 1.0
    # one occupied pixel among the 9 around (2, 2): sparse = 1 - 1/9
    assert maps["sparse-3"][0, 2, 2] == pytest.approx(1 - 1 / 9)
    assert maps["high"][0, 2, 3] == 0.5
    # pixel (0, 0) centre at (-3.5, -3.5) px from the image centre
    assert maps["far"][0, 0, 0] == pytest.approx(np.hypot(3.5, 3.5))
    assert maps["far"][0, 3, 3] == pytest.approx(np.hypot(0.5, 0.5))


def test_box_mean_zero_padded_and_odd() -> None:
    ones = torch.ones(1, 3, 3)
    assert box_mean(ones, 3)[0, 0, 0].item() == pytest.approx(4 / 9)
    with pytest.raises(ValueError, match="odd"):
        box_mean(ones, 2)


def test_window_means_keep_and_erase() -> None:
    maps = np.zeros((1, 4, 4))
    maps[0, :2, :2] = 1.0
    windows = np.array([[[0, 0, 2, 2], [2, 2, 2, 2]]])
    np.testing.assert_allclose(window_means(maps, windows, "keep"), [[1.0, 0.0]])
    np.testing.assert_allclose(window_means(maps, windows, "erase"), [[0.0, 4 / 12]])


def test_unknown_baseline() -> None:
    with pytest.raises(ValueError, match="unknown baseline"):
        baseline_maps(_images(), ["nope"])
