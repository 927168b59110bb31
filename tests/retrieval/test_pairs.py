"""Pair mining (seed 002, III-A) and the sparse database."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from retrieval.pairs import PairConfig, database_indices, mine_pairs


def brute_force(
    xy: np.ndarray, yaws: np.ndarray, trav: np.ndarray, config: PairConfig
) -> dict[int, list[int]]:
    """The definition, one pair at a time."""
    out: dict[int, list[int]] = {}
    for i in range(len(xy)):
        for j in range(len(xy)):
            dyaw = abs((yaws[i] - yaws[j] + math.pi) % (2 * math.pi) - math.pi)
            if (
                trav[i] != trav[j]
                and np.linalg.norm(xy[i] - xy[j]) <= config.d_lambda_m
                and dyaw <= math.radians(config.max_heading_deg)
            ):
                out.setdefault(i, []).append(j)
    return out


def as_dict(pairs) -> dict[int, list[int]]:  # type: ignore[no-untyped-def]
    return {
        int(a): pairs.candidates[pairs.offsets[k] : pairs.offsets[k + 1]].tolist()
        for k, a in enumerate(pairs.anchors)
    }


def test_hand_example() -> None:
    # Images 0 and 3 (traversal 0) and 1, 2 (traversal 1). 0-1 are 1 m apart, 1-3 1 m apart,
    # 0-3 share a traversal, 2 is 10 m from everything; 0-2... none.
    xy = np.array([[0.0, 0.0], [0.0, 1.0], [10.0, 0.0], [0.0, 2.0]])
    pairs = mine_pairs(xy, np.zeros(4), np.array([0, 1, 1, 0]), PairConfig(d_lambda_m=1.5))
    assert as_dict(pairs) == {0: [1], 1: [0, 3], 3: [1]}
    assert pairs.summary()["with_candidates"] == 3 and pairs.considered == 4
    assert "3 of 4 images (75.0%)" in pairs.describe()


def test_heading_bound_wraps_around() -> None:
    # Same spot, other traversal: 179 deg vs -179 deg differ by 2 deg (a match); 0 vs 45 deg
    # exceeds the 30 deg bound; 0 vs 180 deg is the other driving direction.
    xy = np.zeros((2, 2))
    trav = np.array([0, 1])
    deg = np.radians
    assert len(mine_pairs(xy, deg([179.0, -179.0]), trav)) == 2
    assert len(mine_pairs(xy, deg([0.0, 45.0]), trav)) == 0
    assert len(mine_pairs(xy, deg([0.0, 180.0]), trav)) == 0


def test_default_radius_covers_lateral_offsets() -> None:
    # The derivation of the 3.5 m default: traversals 3 m apart laterally (+-1.5 m offsets),
    # scans every 2.2 m, the second traversal's scans 1.1 m out of phase: the nearest scan of
    # the other traversal is sqrt(3^2 + 1.1^2) = 3.2 m away, so every image has a candidate.
    x = np.arange(20) * 2.2
    xy = np.concatenate([np.c_[x, np.zeros(20)], np.c_[x + 1.1, np.full(20, 3.0)]])
    trav = np.repeat([0, 1], 20)
    assert len(mine_pairs(xy, np.zeros(40), trav)) == 40
    assert len(mine_pairs(xy, np.zeros(40), trav, PairConfig(d_lambda_m=3.0))) == 0


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 40))
def test_matches_the_definition(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, 10, (n, 2))
    yaws = rng.uniform(-math.pi, math.pi, n)
    trav = rng.integers(0, 3, n)
    config = PairConfig(d_lambda_m=2.0, max_heading_deg=90.0)
    ids = rng.permutation(1000)[:n]  # reported ids need not be positions
    got = as_dict(mine_pairs(xy, yaws, trav, config, ids=ids))
    want = brute_force(xy, yaws, trav, config)
    assert got == {int(ids[i]): sorted(int(ids[j]) for j in js) for i, js in want.items()}


def test_draw_picks_each_candidate_of_its_anchor() -> None:
    xy = np.array([[0.0, 0.0], [0.0, 0.5], [0.5, 0.0], [0.3, 0.3]])
    pairs = mine_pairs(xy, np.zeros(4), np.array([0, 1, 2, 3]), PairConfig(d_lambda_m=1.0))
    lists = as_dict(pairs)
    gen = torch.Generator().manual_seed(0)
    seen: dict[int, set[int]] = {int(a): set() for a in pairs.anchors}
    for _ in range(200):
        for a, c in zip(pairs.anchors, pairs.draw(gen)):
            assert int(c) in lists[int(a)]
            seen[int(a)].add(int(c))
    assert all(seen[a] == set(lists[a]) for a in lists)  # every candidate gets drawn
    a = pairs.draw(torch.Generator().manual_seed(5))
    np.testing.assert_array_equal(a, pairs.draw(torch.Generator().manual_seed(5)))


def test_no_pairs_and_bad_inputs() -> None:
    empty = mine_pairs(np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=int))
    assert len(empty) == 0 and empty.draw(torch.Generator()).shape == (0,)
    with pytest.raises(ValueError, match="disagree"):
        mine_pairs(np.zeros((3, 2)), np.zeros(2), np.zeros(3))
    with pytest.raises(ValueError, match="PairConfig.d_lambda_m must be a number > 0"):
        PairConfig(d_lambda_m=0.0)


def test_database_path_sampling() -> None:
    # Two traversals along x at 1 m steps, spacing 3 m: the first image of every 3 m of
    # travelled path, restarting at each traversal: 0, 3 (x = 3) then 5 (start), 8 (x = 3).
    xy = np.c_[np.r_[np.arange(5.0), np.arange(5.0)], np.zeros(10)]
    trav = np.repeat([0, 1], 5)
    np.testing.assert_array_equal(database_indices(xy, 3.0, trav), [0, 3, 5, 8])
    # Without traversal ids the jump back to x = 0 counts as 4 m of path: travelled
    # 0 1 2 3 4 | 8 9 10 11 12 -> 3 m bins 0 0 0 1 1 | 2 3 3 3 4 -> keep 0, 3, 5, 6, 9.
    np.testing.assert_array_equal(database_indices(xy, 3.0), [0, 3, 5, 6, 9])
    np.testing.assert_array_equal(database_indices(xy, 0.0), np.arange(10))


def test_database_grid_sampling() -> None:
    # Cells of 3 m along x: [0, 3) holds x = 0, 1, 2 (centre 1.5: x = 1 and 2 tie, the first
    # wins), [3, 6) holds 3, 4, 5 (4 is nearest 4.5), [6, 9) holds 6 (alone).
    xy = np.c_[np.arange(7.0), np.full(7, 1.5)]
    np.testing.assert_array_equal(database_indices(xy, 3.0, mode="grid"), [1, 4, 6])
    with pytest.raises(ValueError, match="unknown database mode"):
        database_indices(xy, 3.0, mode="ring")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="spacing_m must be >= 0"):
        database_indices(xy, -1.0)
