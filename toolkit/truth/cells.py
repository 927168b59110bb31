"""Change ground truth of one live image on the evaluation grid: :class:`CellTruth`, the
grids it is made of and the rule that labels its cells, one for truth from data
(:mod:`toolkit.truth.groundtruth`) and exact truth from the simulator (:mod:`toolkit.truth.exact`).

Grid: exactly the live BEV image's window (``bev.size * bev.resolution_m``) at the evaluation
cell size (seed 000: 0.3 m), with the image's height band and offset, so a change map at image
resolution resamples onto it cell for cell (:mod:`toolkit.score.metrics`). Heights are MNTH values in
``[0, 1]`` (normalised maximum 1), so seed 001's TH (seed 000's ``Height``) is ``th_percent /
100``. A cell is *occupied* when a point of either cloud lands in it inside the band.

Labels (:func:`changed_cells`). Seeds 000/001 literally: an occupied cell is changed when
``|live - map| > TH``. That is ``tolerance_cells=0, visibility=False``. On the synthetic world
the literal rule barely beats chance against the exact truth (tiny world, seed 0, 14 spring
scans: F1 0.26 vs 0.23 for random flags; 0.19 vs 0.16 with 3 map scans accumulated): two
sparse scans from different poses put one surface in different cells, and a map scan sees what
the live scan cannot. So by default a live cell is changed only when no map cell within
``tolerance_cells`` has a height within TH (and symmetrically), and only where the other side
could have seen it (:func:`seen_cells`): F1 0.61 vs 0.15 on the same scans, one map scan.
A region's label (ratio of changed to occupied cells above CR: seed 001's CR, seed 000's Th)
is drawn where the regions are known: :func:`toolkit.score.metrics.region_ratios`.

The grids are kept in every :class:`CellTruth`, so TH sweeps (seed 001 Fig. 5) relabel without
registering again (:func:`relabel`, :func:`sweep_th`; CR: :func:`toolkit.score.metrics.sweep_cr`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from toolkit.core.errors import ConfigError
from toolkit.image.bev import BEVConfig, cell_indices, mnth_image
from toolkit.truth.registration import Registration


@dataclass(frozen=True, eq=False)
class CellTruth:
    """Change ground truth of one live image on the evaluation grid ``[G, G]``.

    Grid: ``G = window / cell_m`` cells over the live image's window, the image's pixel
    convention (row = floor(G/2 - x/cell_m), col = floor(G/2 - y/cell_m), levelled sensor frame).

    Attributes:
        changed: bool ``[G, G]`` changed cells (always within ``occupied``).
        live_height, map_height: float32 ``[G, G]`` MNTH in ``[0, 1]`` (0 where empty).
        live_occupied, map_occupied: bool ``[G, G]`` cells holding a point of that side in band.
        live_seen, map_seen: bool ``[G, G]`` cells that side could observe (all True for exact
            truth and without the visibility model).
        cell_m: cell side [m].
        source: ``"data"`` (registration + differencing) or ``"exact"`` (simulator ids).
        th_percent, tolerance_cells: the rule that made ``changed`` (NaN, 0 for exact truth).
        scan_index: index of the live scan in its session (-1 if unknown); stamp: microseconds.
        registration: live-to-map :class:`Registration` (None for exact truth).
        T_world_sensor: float64 ``[4, 4]`` live pose used (refined when accepted).
    """

    changed: np.ndarray
    live_height: np.ndarray
    map_height: np.ndarray
    live_occupied: np.ndarray
    map_occupied: np.ndarray
    live_seen: np.ndarray
    map_seen: np.ndarray
    cell_m: float
    source: Literal["data", "exact"]
    th_percent: float
    tolerance_cells: int
    scan_index: int
    stamp: int
    registration: Registration | None
    T_world_sensor: np.ndarray

    @classmethod
    def exact(
        cls,
        changed: np.ndarray,
        heights: tuple[np.ndarray, np.ndarray],
        occupied: tuple[np.ndarray, np.ndarray],
        seen: tuple[np.ndarray, np.ndarray],
        cell_m: float,
        scan_index: int,
        stamp: int,
        pose: np.ndarray,
    ) -> CellTruth:
        """Truth known exactly (simulator ids, pasted objects): no rule, no registration.
        ``heights``, ``occupied``, ``seen``: (live, map)."""
        return cls(
            changed=changed,
            live_height=heights[0],
            map_height=heights[1],
            live_occupied=occupied[0],
            map_occupied=occupied[1],
            live_seen=seen[0],
            map_seen=seen[1],
            cell_m=cell_m,
            source="exact",
            th_percent=float("nan"),
            tolerance_cells=0,
            scan_index=scan_index,
            stamp=stamp,
            registration=None,
            T_world_sensor=pose,
        )

    @property
    def occupied(self) -> np.ndarray:
        """bool ``[G, G]``: cells holding a live or map point in the height band."""
        return self.live_occupied | self.map_occupied

    @property
    def accepted(self) -> bool:
        """Whether the truth may be scored (exact truth always; data truth if registered)."""
        return self.registration is None or self.registration.accepted

    @property
    def reason(self) -> str:
        return "" if self.registration is None else self.registration.reason

    @property
    def fitness(self) -> float:
        return float("nan") if self.registration is None else self.registration.fitness

    @property
    def change_ratio(self) -> float:
        """Changed / occupied cells over the whole image (0 when nothing is occupied)."""
        occupied = int(self.occupied.sum())
        return float(self.changed.sum()) / occupied if occupied else 0.0


# ----------------------------------------------------------------------------- grids
def truth_grid(bev: BEVConfig, cell_m: float) -> BEVConfig:
    """The evaluation grid: the image's window and height band at ``cell_m`` cells.

    Raises:
        ConfigError: ``cell_m`` does not divide the image window (76.8 m / 0.3 m = 256 does).
    """
    extent = bev.size * bev.resolution_m
    size = round(extent / cell_m)
    if size < 1 or abs(size * cell_m - extent) > 1e-6 * extent:
        raise ConfigError(
            f"cell_m={cell_m} does not divide the image window {extent:g} m "
            f"({bev.size} px x {bev.resolution_m} m)"
        )
    return dataclasses.replace(bev, size=size, resolution_m=float(cell_m))


def in_band(points: np.ndarray, bev: BEVConfig) -> np.ndarray:
    """bool ``[N]``: points kept by :func:`toolkit.image.bev.mnth_image`'s height window.

    The same float32 test as the BEV module's definition (``f32(z_min) <= z + f32(offset) <=
    f32(z_max)``), so occupancy and MNTH heights never disagree about a point.
    """
    h = np.asarray(points)[:, 2].astype(np.float32) + np.float32(bev.height_offset_m)
    return (h >= np.float32(bev.z_min_m)) & (h <= np.float32(bev.z_max_m))


def cells_of(points: np.ndarray, select: np.ndarray, grid: BEVConfig) -> np.ndarray:
    """bool ``[G, G]``: the cells that the selected points ``[N, 3+]`` land in."""
    rows, cols, inside = cell_indices(np.asarray(points)[select, :2], grid.size, grid.resolution_m)
    out = np.zeros((grid.size, grid.size), dtype=bool)
    out[rows[inside], cols[inside]] = True
    return out


def height_grid(points: np.ndarray, grid: BEVConfig) -> tuple[np.ndarray, np.ndarray]:
    """MNTH heights float32 ``[G, G]`` and occupancy bool ``[G, G]`` of levelled points
    ``[N, 3+]`` (metres, levelled sensor frame) on ``grid`` (:func:`truth_grid`)."""
    return mnth_image(points, grid), cells_of(points, in_band(points, grid), grid)


def seen_cells(
    points: np.ndarray, origin_xy: np.ndarray, grid: BEVConfig, azimuth_bin_deg: float
) -> np.ndarray:
    """bool ``[G, G]``: cells a scan could observe in the height band (a polar shadow model).

    Per azimuth bin around the scan's origin, the band is seen up to the nearest in-band
    return (what lies behind it is in its shadow) or, without one, up to the farthest return of
    any height (how far the rays went); plus one cell. Why this model: the band sits at the
    scanner's height (0.5-1.5 m vs ~1.5-1.7 m), so its rays cross it almost horizontally.

    Args:
        points: ``[N, 3+]`` the scan's points, levelled live frame, metres.
        origin_xy: ``[2]`` the scan's sensor position in that frame.
    """
    size, cell = grid.size, grid.resolution_m
    d = np.asarray(points, dtype=np.float64)[:, :2] - origin_xy
    n_bins = max(1, round(360.0 / azimuth_bin_deg))

    def bins(dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
        return ((np.arctan2(dy, dx) + np.pi) * (n_bins / (2 * np.pi))).astype(np.int64) % n_bins

    rho, b = np.hypot(d[:, 0], d[:, 1]), bins(d[:, 0], d[:, 1])
    reach = np.zeros(n_bins)
    np.maximum.at(reach, b, rho)
    band = in_band(points, grid)
    block = np.full(n_bins, np.inf)
    np.minimum.at(block, b[band], rho[band])
    centre = (size / 2 - (np.arange(size) + 0.5)) * cell  # x of row i = y of column i
    cx = centre[:, None] - origin_xy[0]
    cy = centre[None, :] - origin_xy[1]
    return np.hypot(cx, cy) <= np.minimum(reach, block)[bins(cx, cy)] + cell


def _min_neighbour_diff(a: np.ndarray, b: np.ndarray, r: int) -> np.ndarray:
    """``min |a[c] - b[c']|`` over the cells ``c'`` within Chebyshev distance ``r`` of ``c``
    (``b`` is 0 outside the grid, as empty cells are)."""
    if r == 0:
        return np.abs(a - b)
    g0, g1 = a.shape
    pad = np.pad(b, r)
    best = np.full(a.shape, np.inf, dtype=np.float32)
    for dr in range(2 * r + 1):
        for dc in range(2 * r + 1):
            np.minimum(best, np.abs(a - pad[dr : dr + g0, dc : dc + g1]), out=best)
    return best


def change_magnitude(
    live_height: np.ndarray,
    map_height: np.ndarray,
    live_occupied: np.ndarray,
    map_occupied: np.ndarray,
    tolerance_cells: int = 0,
    live_seen: np.ndarray | None = None,
    map_seen: np.ndarray | None = None,
) -> np.ndarray:
    """float32 ``[G, G]``: the height difference that the labels threshold (0 where none).

    For a live-occupied cell the map saw (``map_seen``): the smallest ``|live - map|`` over the
    map cells within ``tolerance_cells`` (empty cells have height 0); symmetrically for a
    map-occupied cell the live scan saw; the larger of the two. With ``tolerance_cells=0`` and
    no ``seen`` grids: ``|live - map|`` on occupied cells.
    """
    live_side = _min_neighbour_diff(live_height, map_height, tolerance_cells)
    map_side = _min_neighbour_diff(map_height, live_height, tolerance_cells)
    live_ok = live_occupied if map_seen is None else live_occupied & map_seen
    map_ok = map_occupied if live_seen is None else map_occupied & live_seen
    return np.maximum(np.where(live_ok, live_side, 0), np.where(map_ok, map_side, 0)).astype(
        np.float32
    )


def changed_cells(
    live_height: np.ndarray,
    map_height: np.ndarray,
    live_occupied: np.ndarray,
    map_occupied: np.ndarray,
    th_percent: float,
    tolerance_cells: int = 0,
    live_seen: np.ndarray | None = None,
    map_seen: np.ndarray | None = None,
) -> np.ndarray:
    """bool ``[G, G]``: :func:`change_magnitude` above ``th_percent`` % (of the MNTH maximum 1).

    With ``tolerance_cells=0`` and no ``seen`` grids this is the seeds' rule: occupied in
    either grid and ``|live - map| > TH``.
    """
    magnitude = change_magnitude(
        live_height, map_height, live_occupied, map_occupied, tolerance_cells, live_seen, map_seen
    )
    return magnitude > np.float32(th_percent / 100.0)


# ----------------------------------------------------------------------------- TH sweep
def relabel(truth: CellTruth, th_percent: float, tolerance_cells: int | None = None) -> CellTruth:
    """The data truth relabelled at another TH (and tolerance), without registering again.

    Raises:
        ValueError: exact truth (its labels come from object ids, not a threshold).
    """
    if truth.source != "data":
        raise ValueError("exact truth has no TH to sweep: its labels come from object ids")
    tol = truth.tolerance_cells if tolerance_cells is None else int(tolerance_cells)
    changed = changed_cells(
        truth.live_height,
        truth.map_height,
        truth.live_occupied,
        truth.map_occupied,
        th_percent,
        tol,
        truth.live_seen,
        truth.map_seen,
    )
    return dataclasses.replace(
        truth, changed=changed, th_percent=float(th_percent), tolerance_cells=tol
    )


def sweep_th(
    truths: Sequence[CellTruth], th_values: Sequence[float] = (4.0, 8.0, 20.0, 40.0, 60.0)
) -> dict[float, list[CellTruth]]:
    """TH [%] -> the truths relabelled at it (seed 001 Fig. 5: TH = 4, 8, 20, 40, 60 %)."""
    return {float(th): [relabel(t, th) for t in truths] for th in th_values}
