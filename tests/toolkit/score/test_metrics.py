"""Metrics: cell / region level on hand-made 8 x 8 truths, truth agreement, the oracle and
random baselines, rendering (AP itself: test_ap.py; point level: test_points.py)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from tests.fixtures.truth import truth
from toolkit.score.ap import average_precision, both_aps
from toolkit.score.cell_ranking import cells_descending
from toolkit.score.metrics import (
    agreement,
    cell_level,
    cell_levels,
    cell_pr_curve,
    oracle_scores,
    random_scores,
    region_level,
    region_ratios,
    render,
    resample,
    scored_cells,
    sweep_cr,
    window_cells,
)
from toolkit.truth.cells import CellTruth, changed_cells
from toolkit.truth.registration import Registration

REJECTED = Registration(np.eye(4), 0.1, 0.3, "icp", False, "fitness 0.100 < min_fitness 0.5")


@settings(max_examples=20, deadline=None)
@given(st.floats(0.05, 0.5), st.integers(0, 2**32 - 1))
def test_random_scores_concentrate_on_the_positive_rate(rate: float, seed: int) -> None:
    # All-point AP of random scores over 4000 items: within 0.05 of the positive rate
    # (measured: |AP - rate| <= 0.027 over 800 draws). Interpolated AP is biased upward
    # (taking the best precision to the right), +0.01-0.02 on average, so it is not tested here.
    rng = np.random.default_rng(seed)
    labels = rng.random(4000) < rate
    assert abs(average_precision(random_scores((4000,), rng), labels) - labels.mean()) < 0.05


def test_random_scores_are_seeded() -> None:
    a = random_scores((2, 3), np.random.default_rng(7))
    assert a.shape == (2, 3) and (a >= 0).all() and (a < 1).all()
    assert np.array_equal(a, random_scores((2, 3), np.random.default_rng(7)))


# ----------------------------------------------------------------------------- cell level
def hand_made() -> tuple[np.ndarray, CellTruth]:
    """A 4 x 4 change map over an 8 x 8 truth (each pixel covers 2 x 2 cells).

    Changed: the 4 cells under pixel (0, 0) and cell (7, 7) under pixel (3, 3). Map: pixel
    (0, 0) 0.9, (1, 1) 0.7, (3, 3) 0.5, the rest 0.
    """
    change = np.zeros((4, 4))
    change[0, 0], change[1, 1], change[3, 3] = 0.9, 0.7, 0.5
    changed = np.zeros((8, 8), dtype=bool)
    changed[:2, :2] = True
    changed[7, 7] = True
    occupied = changed.copy()
    occupied[2:4, 2:4] = True  # the cells under pixel (1, 1)
    return change, truth(changed, occupied)


def test_resample_is_nearest_over_the_same_window() -> None:
    # 4 -> 8: cell i reads pixel floor((i + 0.5) / 2) = i // 2; 8 -> 4: pixel 2i + 1.
    image = np.arange(16.0).reshape(4, 4)
    up = resample(image, 8)
    assert np.array_equal(up, np.kron(image, np.ones((2, 2))))
    assert np.array_equal(resample(up, 4), image)
    assert np.array_equal(resample(np.arange(64.0).reshape(8, 8), 4)[0], [9, 11, 13, 15])


def test_cell_level_hand_made() -> None:
    change, t = hand_made()
    # All 64 cells ranked: blocks 0.9 (4 changed), 0.7 (4 not), 0.5 (1 changed of 4), 0 (52
    # not): (P, R) = (1, 4/5), (1/2, 4/5), (5/12, 1), (5/64, 1) -> AP = 4/5 + 1/5 * 5/12.
    # Interpolated: recall 4/5 >= 0.5 is reached at precision 1 -> 1. Positive rate 5/64.
    empty = truth(np.zeros((8, 8), bool))
    rejected = truth(t.changed, registration=REJECTED)
    maps = np.stack([change, change, change])
    scores = cell_level(maps, [t, empty, rejected])
    assert scores.ap[0] == pytest.approx(0.8 + 0.2 * 5 / 12) and scores.interp_ap[0] == 1.0
    assert scores.positive_rate[0] == pytest.approx(5 / 64)
    assert np.isnan(scores.ap[1:]).all() and np.isnan(scores.positive_rate[1:]).all()
    assert (scores.images_scored, scores.images_without_change, scores.images_rejected) == (1, 1, 1)
    assert scores.mean_ap == pytest.approx(0.8 + 0.2 * 5 / 12)
    assert scores.mean_positive_rate == pytest.approx(5 / 64)
    assert render(scores).startswith("cell mAP 0.883 (random 0.078), 51-point mAP 1.000 (random")
    # Occupied cells only (9 of them): 0.9 (4 changed), 0.7 (4 not), 0.5 (cell (7, 7), changed)
    # -> (1, 4/5), (1/2, 4/5), (5/9, 1) -> AP = 4/5 + 1/5 * 5/9; positive rate 5/9.
    occ = cell_level(change[None], [t], cells="occupied")
    assert occ.ap[0] == pytest.approx(0.8 + 0.2 * 5 / 9)
    assert occ.mean_positive_rate == pytest.approx(5 / 9)
    with pytest.raises(ValueError, match=r"change maps must be \[B=2, H, W\]"):
        cell_level(change[None], [t, t])


def test_cell_pr_curve_hand_made() -> None:
    # One image, all cells: (P, R) = (1, 4/5), (1/2, 4/5), (5/12, 1), (5/64, 1) -> precision 1
    # up to recall 4/5, then 5/12 (the first block reaching each recall).
    change, t = hand_made()
    precision, recall = cell_pr_curve(change[None], [t])
    assert recall.tolist() == [0.0, 0.8, 0.8, 1.0]
    assert precision == pytest.approx([1.0, 1.0, 5 / 12, 5 / 12])


def test_cell_pr_curve_area_is_the_mean_ap() -> None:
    """Regression: the report's cell-level PR figure pooled every image's cells into one
    ranking, drawing curves flat near precision 0 beside a cell mAP of 0.22-0.27."""
    change, t = hand_made()
    # Image 2 has image 1's truth and 100x smaller scores: pooled, all of it ranks below.
    maps = np.stack([change, change / 100, np.zeros_like(change)])
    truths = [t, t, truth(np.zeros((8, 8), bool))]
    for cells in ("all", "occupied"):
        precision, recall = cell_pr_curve(maps, truths, cells=cells)
        area = np.trapezoid(precision, recall)
        assert area == pytest.approx(cell_level(maps, truths, cells=cells).mean_ap)
        assert recall[0] == 0.0 and recall[-1] == 1.0 and (np.diff(recall) >= 0).all()


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), images=st.integers(1, 4))
def test_cell_pr_curve_area_equals_mean_ap_on_random_input(seed: int, images: int) -> None:
    rng = np.random.default_rng(seed)
    truths = [truth(rng.random((8, 8)) < 0.2, rng.random((8, 8)) < 0.6) for _ in range(images)]
    maps = rng.integers(0, 4, (images, 4, 4)).astype(float)  # ties across blocks
    for cells in ("all", "occupied"):
        mean_ap = cell_level(maps, truths, cells=cells).mean_ap
        precision, recall = cell_pr_curve(maps, truths, cells=cells)
        if np.isnan(mean_ap):
            assert len(recall) == 0
        else:
            assert np.trapezoid(precision, recall) == pytest.approx(mean_ap)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), images=st.integers(1, 4), side=st.sampled_from([4, 3, 5, 12]))
def test_cell_levels_equal_each_variant_scored_alone(seed: int, images: int, side: int) -> None:
    # One sort per image serves every (cells, side): each variant equals the reference
    # definition, the image's kept cells ranked on their own (both_aps of scores[keep]).
    # Maps of 4 x 4 pixels under the 8 x 8 cells (each pixel 4 cells), 3 x 3 and 5 x 5
    # (uneven shares) and 12 x 12 (finer than the cells: some pixels read by none).
    rng = np.random.default_rng(seed)
    truths = [
        truth(
            rng.random((8, 8)) < 0.3,
            rng.random((8, 8)) < 0.6,
            map_occupied=rng.random((8, 8)) < 0.3,
        )
        for _ in range(images)
    ]
    maps = rng.integers(0, 4, (images, side, side)).astype(float)  # many ties
    variants = [(c, s) for c in ("all", "occupied") for s in ("all", "added", "removed")]
    for (cells, which), got in zip(variants, cell_levels(maps, truths, variants), strict=True):
        expected = np.full(images, np.nan)
        for i, t in enumerate(truths):
            keep, positives = scored_cells(t, cells, which)
            if positives[keep].any():
                expected[i] = both_aps(resample(maps[i], 8)[keep], positives[keep])[0]
        np.testing.assert_array_equal(got.ap, expected)
        assert got.cells == cells
        alone = cell_level(maps, truths, cells=cells, side=which)
        np.testing.assert_array_equal(got.interp_ap, alone.interp_ap)
        np.testing.assert_array_equal(got.positive_rate, alone.positive_rate)
        assert got.images_without_change == alone.images_without_change


def test_cells_descending_ranks_the_resampled_cells() -> None:
    # A 2 x 2 map under 4 x 4 cells: each pixel's 4 cells in a block, the highest pixel first;
    # under 3 x 3 cells pixel rows and columns 0, 1, 1 (floor((i + 0.5) * 2 / 3)), so the
    # pixels hold 1, 2, 2 and 4 cells.
    m = np.array([[1.0, 4.0], [3.0, 2.0]])
    order = cells_descending(m, 4)
    assert sorted(order.tolist()) == list(range(16))
    ranked = resample(m, 4).ravel()[order]
    np.testing.assert_array_equal(ranked, np.repeat([4.0, 3.0, 2.0, 1.0], 4))
    assert set(order[:4].tolist()) == {2, 3, 6, 7}
    np.testing.assert_array_equal(resample(m, 3).ravel()[cells_descending(m, 3)],
                                  [4.0, 4.0, 3.0, 3.0, 2.0, 2.0, 2.0, 2.0, 1.0])  # fmt: skip


# ----------------------------------------------------------------------------- region level
def region_truth() -> CellTruth:
    # 8 x 8 cells under a 4 x 4 image. Occupied: the 16 cells of rows/cols 0-3 (8 changed:
    # rows 0-1) and 10 cells of rows/cols 4-7 (1 changed).
    occupied = np.zeros((8, 8), dtype=bool)
    occupied[:4, :4] = True
    occupied[4:7, 4:7] = True
    occupied[7, 4] = True
    changed = np.zeros((8, 8), dtype=bool)
    changed[:2, :4] = True
    changed[5, 5] = True
    return truth(changed, occupied)


WINDOWS = np.array([[0, 0, 2, 2], [2, 2, 2, 2], [0, 2, 2, 2]])  # pixels: (top, left, h, w)


def test_window_cells_and_ratios_hand_made() -> None:
    # Pixel rows 1-2 of a 4-row image are cells 2-5 of 8 (cell i sits on pixel i // 2).
    assert window_cells(np.array([[1, 0, 2, 4]]), (4, 4), 8).tolist() == [[2, 6, 0, 8]]
    t = region_truth()
    # keep: window 1 = cells 0-3 x 0-3: 8 / 16; window 2 = cells 4-7 x 4-7: 1 / 10; window 3
    # = cells 0-3 x 4-7: nothing occupied -> 0. erase: the complements, of 9 changed / 26:
    # 1 / 10, 8 / 16, 9 / 26.
    keep = region_ratios([t], WINDOWS, "keep", 4)
    assert np.allclose(keep, [[0.5, 0.1, 0.0]])
    assert np.allclose(region_ratios([t], WINDOWS, "erase", (4, 4)), [[0.1, 0.5, 9 / 26]])
    sweep = sweep_cr([t], (5.0, 30.0, 60.0), WINDOWS, "keep", 4)
    assert [v[0].tolist() for v in sweep.values()] == [
        [True, True, False],
        [True, False, False],
        [False, False, False],
    ]
    with pytest.raises(ValueError, match="unknown mask mode 'blur'"):
        region_ratios([t], WINDOWS, "blur", 4)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"windows must be \[B=1, M, 4\]"):
        region_ratios([t], WINDOWS[:, :3], "keep", 4)


def test_region_level_hand_made() -> None:
    # Keep mode, CR 30 %: only window 1 of each image is changed. Pooled ranking over the 6
    # windows: 0.9 (changed), 0.8, 0.5, 0.3, 0.2, 0.1 (changed) -> AP = 1/2 * 1 + 1/2 * 2/6.
    t = region_truth()
    scores = np.array([[0.9, 0.2, 0.5], [0.1, 0.8, 0.3]])
    result = region_level(scores, WINDOWS, "keep", 4, [t, t])
    assert result.ap == pytest.approx(0.5 + 0.5 / 3) and result.positive_rate == pytest.approx(
        1 / 3
    )
    assert (result.windows, result.positives, result.windows_rejected) == (6, 2, 0)
    assert render(result).startswith("region AP 0.667 (random 0.333)")
    # A rejected image leaves the pool: then window 1 of image 1 ranks first -> AP 1.
    alone = region_level(scores, WINDOWS, "keep", 4, [t, truth(t.changed, registration=REJECTED)])
    assert alone.ap == 1.0 and (alone.windows, alone.windows_rejected) == (3, 3)
    with pytest.raises(ValueError, match=r"window scores must be \[B=2, M\]"):
        region_level(scores[0], WINDOWS, "keep", 4, [t, t])


@settings(max_examples=40, deadline=None)
@given(
    hnp.arrays(bool, (12, 12)),
    hnp.arrays(bool, (12, 12)),
    hnp.arrays(np.int64, (5, 4), elements=st.integers(0, 6)),
    st.sampled_from(["keep", "erase"]),
)
def test_region_ratios_equal_brute_force(
    changed: np.ndarray, extra: np.ndarray, raw: np.ndarray, mode: str
) -> None:
    # Reference: rasterise each window in the 6 x 6 image, resample the mask to the 12 x 12
    # truth grid (nearest, as change maps are), count cells.
    windows = np.c_[raw[:, :2], raw[:, 2:] + 1]
    t = truth(changed, changed | extra)
    got = region_ratios([t], windows, mode, 6)  # type: ignore[arg-type]
    for m, (top, left, h, w) in enumerate(windows):
        mask = np.zeros((6, 6), bool)
        mask[top : top + h, left : left + w] = True
        region = resample(mask, 12) if mode == "keep" else ~resample(mask, 12)
        occupied = (t.occupied & region).sum()
        expected = (t.changed & region).sum() / occupied if occupied else 0.0
        assert got[0, m] == pytest.approx(expected)


# ----------------------------------------------------------------------------- agreement, oracle
def test_agreement_hand_made() -> None:
    # Data flags cells a, b, c; exact d, b, c: TP 2, FP 1, FN 1 -> precision = recall = 2/3,
    # IoU 2/4, F1 4/6. Occupied (either): a, b, c, d + 4 more = 8 -> exact rate 3/8.
    data, exact, occupied = (np.zeros((4, 4), bool) for _ in range(3))
    data[0, 0] = data[0, 1] = data[0, 2] = True
    exact[0, 1] = exact[0, 2] = exact[0, 3] = True
    occupied[:2] = True
    d, e = truth(data, occupied), truth(exact, occupied, source="exact")
    rejected = truth(data, occupied, registration=REJECTED)
    result = agreement([d, rejected], [e, e])
    assert result["precision"] == pytest.approx(2 / 3) and result["recall"] == pytest.approx(2 / 3)
    assert result["iou"] == pytest.approx(0.5) and result["f1"] == pytest.approx(2 / 3)
    # Random flags at the data rate 3/8 against an exact rate 3/8: F1 = 2pq / (p + q) = 3/8.
    assert result["chance_precision"] == pytest.approx(3 / 8)
    assert result["chance_f1"] == pytest.approx(3 / 8)
    assert (result["images"], result["images_rejected"]) == (1, 1)
    with pytest.raises(ValueError, match="2 data truths but 1 exact truths"):
        agreement([d, d], [e])


heights = hnp.arrays(
    np.float32,
    (10, 10),
    elements=st.sampled_from([float(np.float32(v)) for v in (0.0, 0.15, 0.4, 0.6, 1.0)]),
)


@settings(max_examples=40, deadline=None)
@given(
    heights, heights, hnp.arrays(bool, (10, 10)), st.integers(0, 2), st.sampled_from([8.0, 20.0])
)
def test_oracle_reproduces_data_labels(
    live: np.ndarray, mapped: np.ndarray, seen: np.ndarray, tol: int, th: float
) -> None:
    # The oracle is the truth's own height difference: thresholding it gives back the labels,
    # so ranking by it scores AP 1 against them.
    occ_l, occ_m = live > 0, mapped > 0
    labels = changed_cells(live, mapped, occ_l, occ_m, th, tol, seen | occ_l, ~seen | occ_m)
    t = CellTruth(
        changed=labels, live_height=live, map_height=mapped, live_occupied=occ_l,
        map_occupied=occ_m, live_seen=seen | occ_l, map_seen=~seen | occ_m, cell_m=0.3,
        source="data", th_percent=th, tolerance_cells=tol, scan_index=0, stamp=0,
        registration=None, T_world_sensor=np.eye(4),
    )  # fmt: skip
    oracle = oracle_scores(t)
    assert oracle.shape == (10, 10) and oracle.dtype == np.float32
    assert np.array_equal(oracle > np.float32(th / 100), labels)
    if labels.any():
        assert cell_level(oracle[None], [t]).ap[0] == 1.0


class TestChangeSides:
    """Added changes are ranked among live-occupied cells, removed ones among live-empty cells."""

    def _truth(self) -> CellTruth:
        live = np.zeros((4, 4), bool)
        live[0, :] = True  # the live scan occupies row 0
        mapped = np.zeros((4, 4), bool)
        mapped[3, 3] = True  # the map had an object at (3, 3), gone now
        changed = np.zeros((4, 4), bool)
        changed[0, 1] = True  # added: a live point of a new object
        changed[3, 3] = True  # removed
        return truth(changed, live, map_occupied=mapped)

    def test_scored_cells_per_side(self) -> None:
        from toolkit.score.metrics import scored_cells

        t = self._truth()
        ranked, pos = scored_cells(t, "occupied", "added")
        assert ranked.sum() == 4 and pos.sum() == 1 and pos[0, 1]
        ranked, pos = scored_cells(t, "occupied", "removed")
        assert ranked.sum() == 12 and pos.sum() == 1 and pos[3, 3]
        ranked, pos = scored_cells(t, "occupied", "all")
        assert ranked.sum() == 5 and pos.sum() == 2
        with pytest.raises(ValueError, match="change side"):
            scored_cells(t, "occupied", "moved")  # type: ignore[arg-type]

    def test_removed_side_rewards_only_the_removed_cell(self) -> None:
        t = self._truth()
        m = np.zeros((1, 4, 4))
        m[0, 3, 3] = 1.0  # finds the removed object only
        assert cell_level(m, [t], side="removed").ap[0] == 1.0
        # added side: one positive among 4 live cells, all tied at 0 -> AP = positive rate
        assert cell_level(m, [t], side="added").ap[0] == pytest.approx(0.25)
        assert cell_level(m, [t], side="added").positive_rate[0] == pytest.approx(0.25)
