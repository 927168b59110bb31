"""RetrievalLocalizer: PDV from neighbours, temperature calibration, coarse pose, file round
trip and the map-index pipeline, on hand-made descriptors (embed = flatten the image)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from retrieval.index import IndexConfig, build_index
from retrieval.localizer import (
    RetrievalLocalizer,
    calibrate_temperature,
    mean_entropy,
    pdv_from_neighbours,
    place_scores,
)
from tests.fixtures.places import places_table, poses_at
from toolkit.core.errors import ConfigError, DatasetError


def flatten(images: torch.Tensor) -> torch.Tensor:
    return images.flatten(1)


def localizer_1d(
    values: list[float], places: list[int], n_places: int, **kwargs: object
) -> RetrievalLocalizer:
    """Database of scalar descriptors; a query image [B, 1, 1, 1] holds its descriptor."""
    x = np.asarray(values, np.float32)[:, None]
    index = build_index(x, poses_at(np.arange(len(x)) * 10.0), np.asarray(places), IndexConfig())
    return RetrievalLocalizer(flatten, index, places_table(n_places), (1, 1, 1), **kwargs)  # type: ignore[arg-type]


def query(*values: float) -> torch.Tensor:
    return torch.tensor(values, dtype=torch.float32).reshape(-1, 1, 1, 1)


class TestPDV:
    def test_hand_computed_pdv(self) -> None:
        # Database (L1 on scalars): place 0 at 1 and 2, place 1 at 3, place 2 at 10.
        # Query 0, K = 3: neighbours d = 1 (p0), 2 (p0), 3 (p1); d_K = 3.
        # Scores: p0 = min(1, 2) = 1; p1 = 3; p2 absent = d_K + margin * tau = 3 + 1 = 4.
        # PDV = softmax(-[1, 3, 4] / 1) = [e^-1, e^-3, e^-4] / (e^-1 + e^-3 + e^-4)
        #     = [0.36787944, 0.04978707, 0.01831564] / 0.43598215
        #     = [0.84379473, 0.11419519, 0.04201007].
        loc = localizer_1d([1, 2, 3, 10], [0, 0, 1, 2], 3, k=3, temperature=1.0, margin=1.0)
        pdv = loc.predict(query(0.0))
        assert pdv.shape == (1, 3) and pdv.dtype == torch.float32
        np.testing.assert_allclose(pdv[0].numpy(), [0.84379473, 0.11419519, 0.04201007], 1e-6)

    def test_temperature_and_margin_scale_as_derived(self) -> None:
        # Same neighbours, tau = 2, margin = 0.5: scores [1, 3, 3 + 0.5 * 2 = 4] -> softmax of
        # -[0.5, 1.5, 2.0] = [e^-0.5, e^-1.5, e^-2] / sum
        #                  = [0.60653066, 0.22313016, 0.13533528] / 0.96499610
        #                  = [0.62853172, 0.23122390, 0.14024438].
        loc = localizer_1d([1, 2, 3, 10], [0, 0, 1, 2], 3, k=3, temperature=2.0, margin=0.5)
        np.testing.assert_allclose(
            loc.predict(query(0.0))[0].numpy(), [0.62853172, 0.23122390, 0.14024438], 1e-6
        )

    def test_rows_sum_to_one_right_place_first_absent_places_lowest(self) -> None:
        # Six places, descriptors 3 * e_p + noise, five images each; K = 5 neighbours of a
        # query near place p are all place p's, so the other five places are all absent.
        rng = np.random.default_rng(0)
        n_places, per = 6, 5
        eye = np.eye(8, dtype=np.float32)[:n_places]
        db = np.repeat(3 * eye, per, axis=0) + 0.05 * rng.standard_normal((n_places * per, 8))
        labels = np.repeat(np.arange(n_places), per)
        index = build_index(db.astype(np.float32), poses_at(labels * 40.0), labels, IndexConfig())
        loc = RetrievalLocalizer(flatten, index, places_table(n_places), (1, 2, 4), k=5)
        truth = np.array([0, 3, 5, 1])
        q = 3 * eye[truth] + 0.05 * rng.standard_normal((4, 8))
        pdv = loc.predict(torch.from_numpy(q.astype(np.float32)).reshape(4, 1, 2, 4))
        np.testing.assert_allclose(pdv.sum(dim=1).numpy(), 1.0, rtol=1e-6)
        np.testing.assert_array_equal(pdv.argmax(dim=1).numpy(), truth)
        for row, t in zip(pdv.numpy(), truth):
            others = np.delete(row, t)
            assert np.ptp(others) < 1e-7  # all absent places share one value ...
            assert others.max() < row[t]  # ... the lowest

    def test_neighbours_outside_every_place_are_ignored(self) -> None:
        # d = 1 (place -1), 2 (p1); d_K = 2 -> scores [p0 absent 2 + 1, p1 2] = [3, 2].
        loc = localizer_1d([1, 2], [-1, 1], 2, k=2, temperature=1.0, margin=1.0)
        expected = np.array([math.exp(-3), math.exp(-2)]) / (math.exp(-3) + math.exp(-2))
        np.testing.assert_allclose(loc.predict(query(0.0))[0].numpy(), expected, rtol=1e-6)

    def test_no_usable_neighbour_gives_a_flat_pdv(self) -> None:
        pdv = pdv_from_neighbours(
            np.array([[np.inf, np.inf], [1.0, 2.0]]), np.array([[-1, -1], [-1, -1]]), 4, 1.0
        )
        np.testing.assert_allclose(pdv.numpy(), 0.25, rtol=1e-6)

    @settings(max_examples=40, deadline=None)
    @given(
        st.integers(1, 6),
        st.integers(1, 8),
        st.floats(0.01, 10.0),
        st.floats(0.0, 3.0),
        st.integers(0, 2**31 - 1),
    )
    def test_pdv_properties(
        self, n_places: int, k: int, tau: float, margin: float, seed: int
    ) -> None:
        rng = np.random.default_rng(seed)
        d = np.sort(rng.random((5, k)) * 4, axis=1)
        cols = rng.integers(-1, n_places, size=(5, k))
        pdv = pdv_from_neighbours(d, cols, n_places, tau, margin).double()
        np.testing.assert_allclose(pdv.sum(dim=1).numpy(), 1.0, rtol=1e-6)
        scores = place_scores(d, cols, n_places, tau, margin).numpy()
        for b in range(5):
            present = np.unique(cols[b][cols[b] >= 0])
            for p in present:  # a place's score is its best neighbour's distance
                assert scores[b, p] == pytest.approx(d[b][cols[b] == p].min())
            absent = np.setdiff1d(np.arange(n_places), present)
            if len(absent):
                assert np.allclose(scores[b, absent], d[b, -1] + margin * tau)
                assert pdv[b, absent].max() <= pdv[b].min() + 1e-12

    def test_bad_arguments_raise(self) -> None:
        with pytest.raises(ValueError, match="temperature must be positive"):
            pdv_from_neighbours(np.zeros((1, 2)), np.zeros((1, 2), int), 3, 0.0)
        with pytest.raises(ValueError, match=r"must be \[B, K\]"):
            pdv_from_neighbours(np.zeros((1, 2)), np.zeros((1, 3), int), 3, 1.0)
        with pytest.raises(ValueError, match="place column 5 outside the 3 places"):
            pdv_from_neighbours(np.zeros((1, 2)), np.array([[0, 5]]), 3, 1.0)


class TestLocalizer:
    def test_protocol_attributes(self) -> None:
        loc = localizer_1d([1, 2, 3], [0, 1, 2], 4)
        np.testing.assert_array_equal(loc.places, [0, 1, 2, 3])
        assert loc.places.dtype == np.int64 and loc.input_shape == (1, 1, 1)

    def test_wrong_input_shapes_raise(self) -> None:
        loc = localizer_1d([1, 2, 3], [0, 1, 2], 3)
        with pytest.raises(ValueError, match=r"expected images \[B, 1, 1, 1\], got \[2, 1, 1, 2\]"):
            loc.predict(torch.zeros(2, 1, 1, 2))
        with pytest.raises(ValueError, match=r"expected images \[B, 1, 1, 1\], got \[1, 1, 1\]"):
            loc.predict(torch.zeros(1, 1, 1))

    def test_embed_of_the_wrong_dim_raises(self) -> None:
        index = build_index(np.zeros((3, 4), np.float32), poses_at(np.zeros(3)), [0, 1, 2])
        loc = RetrievalLocalizer(flatten, index, places_table(3), (1, 1, 2))
        with pytest.raises(ValueError, match="embed returned \\[1, 2\\].*dim 4"):
            loc.predict(torch.zeros(1, 1, 1, 2))

    def test_index_from_another_place_table_raises(self) -> None:
        index = build_index(np.zeros((3, 1), np.float32), poses_at(np.zeros(3)), [0, 1, 7])
        with pytest.raises(DatasetError, match="place id 7, the place table only 3"):
            RetrievalLocalizer(flatten, index, places_table(3), (1, 1, 1))

    def test_coarse_pose_is_the_top_neighbours_pose(self) -> None:
        # Database item i sits at x = 10 i; query 2.9 is nearest to item 2 (value 3).
        loc = localizer_1d([1, 2, 3, 10], [0, 0, 1, 2], 3)
        poses = loc.coarse_pose(query(2.9, 9.0, 0.0))
        assert poses.shape == (3, 4, 4)
        np.testing.assert_allclose(poses[:, 0, 3], [20.0, 30.0, 0.0])

    def test_neighbours_batched_like_one_by_one(self) -> None:
        loc = localizer_1d([1, 2, 3, 10, 11], [0, 0, 1, 2, 2], 3, batch_size=2)
        q = query(0.0, 2.6, 10.4, 7.0, 1.4)
        d, i = loc.neighbours(q, 3)
        for b in range(len(q)):
            d1, i1 = loc.neighbours(q[b : b + 1], 3)
            np.testing.assert_array_equal(i[b], i1[0])
            np.testing.assert_allclose(d[b], d1[0])
        assert loc.predict(q[:0]).shape == (0, 3)


class TestCalibration:
    def test_two_place_known_value(self) -> None:
        # Neighbours d = 0 (p0), 1 (p1), P = 2, margin irrelevant (no absent place).
        # p0 = 1 / (1 + e^(-1/tau)); target p0 = 0.9 gives
        # H = -(0.9 ln 0.9 + 0.1 ln 0.1) = 0.3250830 nat and tau = 1 / ln 9 = 0.4551199.
        h = -(0.9 * math.log(0.9) + 0.1 * math.log(0.1))
        tau = calibrate_temperature(
            np.array([[0.0, 1.0]]), np.array([[0, 1]]), 2, target_entropy_nat=h
        )
        assert tau == pytest.approx(1 / math.log(9), rel=1e-6)

    @settings(max_examples=20, deadline=None)
    @given(st.floats(0.05, 1.0), st.integers(0, 2**31 - 1))
    def test_reaches_the_target_mean_entropy(self, target: float, seed: int) -> None:
        rng = np.random.default_rng(seed)
        d = np.sort(rng.random((20, 6)) * 5, axis=1)
        cols = rng.integers(0, 8, size=(20, 6))
        tau = calibrate_temperature(d, cols, 8, target_entropy_nat=target)
        mean_h = mean_entropy(pdv_from_neighbours(d, cols, 8, tau))
        assert mean_h == pytest.approx(target, abs=1e-4)

    def test_unreachable_target_raises(self) -> None:
        # Two places, both present: entropy cannot exceed ln 2 = 0.693.
        with pytest.raises(ConfigError, match="out of reach"):
            calibrate_temperature(
                np.array([[0.0, 1.0]]), np.array([[0, 1]]), 2, target_entropy_nat=0.8
            )

    def test_method_sets_the_temperature(self) -> None:
        loc = localizer_1d([0, 1], [0, 1], 2, k=2)
        h = -(0.9 * math.log(0.9) + 0.1 * math.log(0.1))
        assert loc.calibrate(query(0.0), h) == pytest.approx(1 / math.log(9), rel=1e-6)
        assert loc.predict(query(0.0))[0, 0] == pytest.approx(0.9, rel=1e-5)
