"""The evaluation grid and the labelling rule of change ground truth, on hand-made grids
(toolkit.truth.cells)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from toolkit.core.errors import ConfigError
from toolkit.image.bev import BEVConfig, mnth_image
from toolkit.truth.cells import (
    CellTruth,
    changed_cells,
    height_grid,
    in_band,
    relabel,
    seen_cells,
    sweep_th,
    truth_grid,
)


# ----------------------------------------------------------------------------- grids
def test_truth_grid_covers_the_image_window() -> None:
    # 128 px x 0.6 m = 76.8 m = 256 cells of 0.3 m (seed 000's evaluation grid).
    grid = truth_grid(BEVConfig(height_offset_m=1.73), 0.3)
    assert (grid.size, grid.resolution_m, grid.height_offset_m) == (256, 0.3, 1.73)
    assert (grid.z_min_m, grid.z_max_m) == (0.5, 1.5)
    with pytest.raises(ConfigError, match=r"cell_m=0.7 does not divide the image window 76.8 m"):
        truth_grid(BEVConfig(), 0.7)


def test_height_grid_known_values() -> None:
    # 256 cells of 0.3 m, offset 0: a point at x = y = 0.15 m falls in row = floor(128 - 0.5)
    # = 127, col 127; z = 1.0 m -> MNTH (1.0 - 0.5) / 1.0 = 0.5. A point at exactly z_min is
    # occupied with MNTH 0; one at z = 2 m is outside the band.
    grid = truth_grid(BEVConfig(), 0.3)
    points = np.array([[0.15, 0.15, 1.0], [-3.0, 0.15, 0.5], [6.0, 6.0, 2.0]], np.float32)
    heights, occupied = height_grid(points, grid)
    assert heights[127, 127] == 0.5 and occupied[127, 127]
    assert occupied[138, 127] and heights[138, 127] == 0.0  # row floor(128 + 10) = 138
    assert occupied.sum() == 2 and np.count_nonzero(heights) == 1


@settings(max_examples=30, deadline=None)
@given(hnp.arrays(np.float32, (50, 3), elements=st.floats(-40, 40, width=32)), st.floats(-2, 2))
def test_in_band_is_mnth_window(points: np.ndarray, offset: float) -> None:
    # Dropping the points in_band rejects leaves the MNTH image unchanged, and the rejected
    # ones alone give an empty image: both use one float32 height test.
    bev = truth_grid(BEVConfig(height_offset_m=offset), 0.3)
    band = in_band(points, bev)
    assert np.array_equal(mnth_image(points[band], bev), mnth_image(points, bev))
    assert not mnth_image(points[~band], bev).any()


def test_seen_cells_shadow_model() -> None:
    # 4 x 4 cells of 10 m (offset 0, band [0.5, 1.5]), sensor at the centre; cell centres at
    # x, y in {15, 5, -5, -15} for rows / cols 0..3. 90-degree azimuth bins. An in-band return
    # at (12, 5) (13 m) and a ground return at (16, 8) (17.9 m) share the bin [0, 90) deg:
    # it is seen up to min(17.9, 13) + one cell = 23 m, so all four cells with x, y > 0 are
    # (the farthest centre, (15, 15), is 21.2 m away). The other bins hold no return (reach 0):
    # seen up to 10 m, i.e. the centres (5, -5), (-5, 5), (-5, -5) at 7.1 m.
    grid = BEVConfig(size=4, resolution_m=10.0)
    points = np.array([[12.0, 5.0, 1.0], [16.0, 8.0, 0.0]], np.float32)
    seen = seen_cells(points, np.zeros(2), grid, 90.0)
    expected = np.zeros((4, 4), dtype=bool)
    expected[:2, :2] = True
    expected[1, 2] = expected[2, 1] = expected[2, 2] = True
    assert np.array_equal(seen, expected)
    # Move the in-band return to 4 m: it now shadows the (15, *) and (*, 15) cells of the bin.
    points[0] = (4.0, 1.0, 1.0)
    shadowed = seen_cells(points, np.zeros(2), grid, 90.0)
    assert shadowed[1, 1] and not shadowed[0, 0] and not shadowed[0, 1] and not shadowed[1, 0]


# ----------------------------------------------------------------------------- labels
def test_changed_cells_hand_made() -> None:
    # 8 x 8 grids, TH 20 %: (0, 0) live 0.8 vs map 0.5 -> |0.3| > 0.2 changed; (0, 1) 0.8 vs
    # 0.7 -> 0.1 not; (2, 2) live-only 0.9 vs empty 0 -> changed; (4, 4) live-only 0.1 ->
    # 0.1 not; (6, 6) map-only 0.6 -> changed.
    live, mapped = np.zeros((8, 8), np.float32), np.zeros((8, 8), np.float32)
    live[0, 0], mapped[0, 0] = 0.8, 0.5
    live[0, 1], mapped[0, 1] = 0.8, 0.7
    live[2, 2], live[4, 4], mapped[6, 6] = 0.9, 0.1, 0.6
    live_occ, map_occ = live > 0, mapped > 0
    literal = changed_cells(live, mapped, live_occ, map_occ, 20.0)
    assert sorted(zip(*np.nonzero(literal))) == [(0, 0), (2, 2), (6, 6)]
    # Tolerance 1 cell: (0, 0) finds map 0.7 at (0, 1), within 0.1 -> no change; the map cell
    # (0, 0) = 0.5 finds live 0.8 at (0,0)/(0,1) only (0.3 > 0.2): still changed from the map side.
    tolerant = changed_cells(live, mapped, live_occ, map_occ, 20.0, tolerance_cells=1)
    assert sorted(zip(*np.nonzero(tolerant))) == [(0, 0), (2, 2), (6, 6)]
    # A live 0.55 at (1, 0): the map 0.5 at (0, 0) now has a match (0.05) one cell away, and
    # the new live cell matches the map 0.5 too.
    live[1, 0] = 0.55
    live_occ = live > 0
    tolerant = changed_cells(live, mapped, live_occ, map_occ, 20.0, tolerance_cells=1)
    assert sorted(zip(*np.nonzero(tolerant))) == [(2, 2), (6, 6)]
    # Visibility: the live scan could not see (6, 6), the map could not see (2, 2).
    live_seen, map_seen = np.ones((8, 8), dtype=bool), np.ones((8, 8), dtype=bool)
    live_seen[6, 6] = map_seen[2, 2] = False
    hidden = changed_cells(live, mapped, live_occ, map_occ, 20.0, 1, live_seen, map_seen)
    assert not hidden.any()
    live_seen[6, 6] = True
    assert sorted(
        zip(
            *np.nonzero(
                changed_cells(live, mapped, live_occ, map_occ, 20.0, 1, live_seen, map_seen)
            )
        )
    ) == [(6, 6)]


grids = hnp.arrays(
    np.float32,
    (12, 12),
    elements=st.sampled_from([float(np.float32(v)) for v in (0.0, 0.1, 0.3, 0.55, 0.9)]),
)


@settings(max_examples=40, deadline=None)
@given(grids, grids, st.sampled_from([4.0, 8.0, 20.0, 40.0, 60.0]))
def test_literal_rule_is_the_seeds_definition(
    live: np.ndarray, mapped: np.ndarray, th: float
) -> None:
    # Reference (seeds 000/001): occupied in either and |live - map| > TH% of the max (1).
    occupied = (live > 0) | (mapped > 0)
    reference = occupied & (np.abs(live - mapped) > th / 100)
    assert np.array_equal(changed_cells(live, mapped, live > 0, mapped > 0, th), reference)


@settings(max_examples=40, deadline=None)
@given(grids, grids, st.integers(0, 2))
def test_labels_shrink_with_threshold_and_tolerance(
    live: np.ndarray, mapped: np.ndarray, tol: int
) -> None:
    def label(th: float, t: int) -> np.ndarray:
        return changed_cells(live, mapped, live > 0, mapped > 0, th, t)

    assert not (label(40.0, tol) & ~label(20.0, tol)).any()  # higher TH: a subset
    assert not (label(20.0, tol + 1) & ~label(20.0, tol)).any()  # more tolerance: a subset
    assert not (label(20.0, tol) & ~((live > 0) | (mapped > 0))).any()  # only occupied cells


def make_truth(changed: np.ndarray, occupied: np.ndarray, **kw: Any) -> CellTruth:
    """A data-sourced truth around hand-made grids (heights: 1 where changed, else 0)."""
    height = changed.astype(np.float32)
    fields: dict[str, Any] = dict(
        changed=changed, live_height=height, map_height=np.zeros_like(height),
        live_occupied=occupied, map_occupied=np.zeros_like(occupied),
        live_seen=np.ones_like(occupied), map_seen=np.ones_like(occupied), cell_m=0.3,
        source="data", th_percent=20.0, tolerance_cells=0, scan_index=0, stamp=0,
        registration=None, T_world_sensor=np.eye(4),
    )  # fmt: skip
    fields.update(kw)
    return CellTruth(**fields)


def test_relabel_and_sweep_th() -> None:
    # Live heights 0.3 and 0.5 over an empty map: changed at TH 20 (both), at TH 40 (0.5 only),
    # at TH 60 none.
    live = np.zeros((4, 4), np.float32)
    live[0, 0], live[1, 1] = 0.3, 0.5
    truth = make_truth(live > 0, live > 0, live_height=live)
    sweep = sweep_th([truth], (20.0, 40.0, 60.0))
    assert [int(v[0].changed.sum()) for v in sweep.values()] == [2, 1, 0]
    assert sweep[40.0][0].th_percent == 40.0 and truth.th_percent == 20.0  # a copy
    assert truth.change_ratio == 1.0 and sweep[40.0][0].change_ratio == 0.5
    with pytest.raises(ValueError, match="exact truth has no TH to sweep"):
        relabel(make_truth(live > 0, live > 0, source="exact"), 20.0)
