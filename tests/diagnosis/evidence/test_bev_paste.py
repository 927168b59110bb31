from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from diagnosis.evidence.bev_paste import (
    BEVPasteConfig,
    cut_object,
    object_crops,
    object_labels,
    paste_bev_changes,
    paste_object,
    shadow,
)


def _scene() -> np.ndarray:
    """A 32 x 32 image: a 2 x 2 object (4 px), a lone point (1 px) and a 1 x 30 wall."""
    x = np.zeros((1, 32, 32), dtype=np.float32)
    x[0, 4:6, 4:6] = 0.5
    x[0, 20, 20] = 0.7
    x[0, 28, 1:31] = 0.9
    return x


class TestObjects:
    def test_only_object_sized_components(self) -> None:
        labels, ids = object_labels(_scene(), BEVPasteConfig(min_pixels=4, max_side_px=14))
        assert len(ids) == 1  # the point is too small, the wall too long
        assert (labels == ids[0]).sum() == 4 and labels[4, 4] == ids[0]

    def test_crops_keep_the_object_only(self) -> None:
        crops = object_crops([_scene()], BEVPasteConfig(), np.random.default_rng(0))
        assert len(crops) == 1 and crops[0].shape == (1, 2, 2) and (crops[0] == 0.5).all()


class TestShadow:
    def test_known_answer_straight_ahead(self) -> None:
        # Sensor at the centre of a 9 x 9 image (between pixels 4 and 5 is h/2 = 4.5, so pixel
        # row 4 col 4 is 0.7 px from it); an object at row 1, col 4 hides row 0 col 4 (further
        # along the same bearing) and nothing between it and the sensor.
        mask = np.zeros((9, 9), dtype=bool)
        mask[1, 4] = True
        hidden = shadow(mask)
        assert hidden[0, 4] and not hidden[1, 4] and not hidden[2, 4] and not hidden[3, 4]
        assert not hidden[8].any()  # the far side of the sensor is not behind the object

    def test_paste_clears_what_it_hides(self) -> None:
        x = np.zeros((1, 9, 9), dtype=np.float32)
        x[0, 0, 4] = 0.3  # a point behind where the object goes
        x[0, 7, 4] = 0.3  # a point on the other side
        out, mask, hidden = paste_object(x, np.full((1, 1, 1), 0.8, np.float32), (1, 4))
        assert out[0, 1, 4] == pytest.approx(0.8) and mask.sum() == 1
        assert out[0, 0, 4] == 0 and hidden[0, 4] and out[0, 7, 4] == pytest.approx(0.3)

    def test_an_object_that_does_not_fit_is_refused(self) -> None:
        with pytest.raises(ValueError, match="does not fit"):
            paste_object(np.zeros((1, 8, 8)), np.ones((1, 3, 3)), (6, 0))


def test_cut_leaves_empty_space() -> None:
    x = _scene()
    labels, ids = object_labels(x, BEVPasteConfig())
    out = cut_object(x, labels == ids[0])
    assert out[0, 4:6, 4:6].sum() == 0 and out[0, 20, 20] == pytest.approx(0.7)
    assert x[0, 4, 4] == pytest.approx(0.5)  # the input is left as it was


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_pasted_changes_differ_only_where_marked(seed: int) -> None:
    rng = np.random.default_rng(seed)
    x = np.zeros((1, 48, 48), dtype=np.float32)
    for r, c in rng.integers(4, 44, size=(6, 2)):  # a few 2 x 3 objects
        x[0, r : r + 2, c : c + 3] = rng.uniform(0.1, 1.0)
    crops = object_crops([x], BEVPasteConfig(), rng)
    cfg = BEVPasteConfig(added=3, removed=2)
    p = paste_bev_changes(x, crops, cfg, np.random.default_rng(seed))
    q = paste_bev_changes(x, crops, cfg, np.random.default_rng(seed))
    assert np.array_equal(p.image, q.image)  # deterministic from the generator
    differs = (p.image != x).any(axis=0)
    assert not (differs & ~(p.changed | p.ignore)).any()  # every difference is marked
    assert not (p.changed & p.ignore).any()
