"""Change ground truth per live image: from data (registration + height differencing, seeds
000/001) and exact from the simulator (object ids), on one evaluation grid; their agreement.

From data (:func:`truth_from_scan`), as named steps::

    map scans near the live pose -> local map (world) -> register the live scan to it (prior =
    dataset pose) -> map into the live sensor frame -> level both like the BEV image ->
    MNTH height grids at ``cell_m`` over the image's window -> label the cells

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

Exact (:func:`truth_exact`): a cell is changed when a live point of an object that differs
between the seasons lands there in the band (pedestrians always differ), or a point of such an
object that the map season shows from the same pose (an object removed since the map).

The grids are kept in every :class:`CellTruth`, so TH sweeps (seed 001 Fig. 5) relabel without
registering again (:func:`relabel`, :func:`sweep_th`; CR: :func:`toolkit.score.metrics.sweep_cr`).
Their agreement: :func:`toolkit.score.metrics.agreement`.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from toolkit.core.config import check_fields, param
from toolkit.core.errors import ConfigError
from toolkit.core.geometry import invert, transform_points
from toolkit.datasets.scan import Scan, Session
from toolkit.image.bev import BEVConfig, cell_indices, mnth_image
from toolkit.image.stacks import level_points
from toolkit.truth.registration import Registration, RegistrationConfig, register

if TYPE_CHECKING:
    from toolkit.sim import World, WorldTruth

log = logging.getLogger(__name__)


#: The prior is the dataset pose (GPS/odometry grade), so the global step is only for a prior
#: that is plainly wrong: cross-season change alone brings a right alignment's fitness down
#: to 0.3-0.6 (on the small synthetic world 107 global attempts above 0.3 never improved on
#: ICP from the prior, and cost half the truth's time).
TRUTH_REGISTRATION = RegistrationConfig(global_below_fitness=0.3)


@dataclass(frozen=True)
class GroundTruthConfig:
    """How change ground truth is made (defaults: seeds 000/001 plus the tolerances above)."""

    cell_m: float = param(0.3, "evaluation cell side [m] (seed 000's 0.3 m grid)", "> 0")
    th_percent: float = param(
        20.0,
        "a cell is changed when |live - map| MNTH exceeds this % of 1 (seed 001 TH)",
        "[0, 100]",
    )
    cr_percent: float = param(
        30.0,
        "a region is changed when changed / occupied cells exceeds this % (seed 001 CR; "
        "used when scoring at region level)",
        "[0, 100]",
    )
    tolerance_cells: int = param(
        2, "a height matched within this many cells is no change (0: seeds' cell-wise rule)", ">= 0"
    )
    visibility: bool = param(True, "count a change only where the other side could see the cell")
    azimuth_bin_deg: float = param(2.0, "azimuth bin of the visibility model [deg]", "(0, 90]")
    k_nearest: int = param(
        1, "map scans accumulated into the local map (nearest by position)", ">= 1"
    )
    radius_m: float = param(6.0, "only map scans within this distance of the live pose [m]", "> 0")
    crop_margin_m: float = param(
        5.0, "local map kept within the window half-diagonal + this [m]", ">= 0"
    )
    registration: RegistrationConfig = param(  # noqa: RUF009 (frozen, so sharing one is safe)
        TRUTH_REGISTRATION, "live-to-map registration (the dataset pose is the prior)"
    )

    def __post_init__(self) -> None:
        check_fields(self)
        if not self.cell_m > 0:
            raise ConfigError(f"GroundTruthConfig.cell_m must be > 0, got {self.cell_m}")
        for name in ("th_percent", "cr_percent"):
            if not 0.0 <= getattr(self, name) <= 100.0:
                raise ConfigError(
                    f"GroundTruthConfig.{name} must be in [0, 100], got {getattr(self, name)}"
                )
        if self.tolerance_cells < 0 or not 0 < self.azimuth_bin_deg <= 90:
            raise ConfigError(
                "GroundTruthConfig needs tolerance_cells >= 0, azimuth_bin_deg in (0, 90]"
            )
        if self.k_nearest < 1 or not self.radius_m > 0:
            raise ConfigError("GroundTruthConfig needs k_nearest >= 1 and radius_m > 0")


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


# ----------------------------------------------------------------------------- from data
def nearest_map_scans(
    map_session: Session, T_world_live: np.ndarray, config: GroundTruthConfig
) -> np.ndarray:
    """Indices of the ``k_nearest`` map scans within ``radius_m`` of the live position."""
    d = np.linalg.norm(map_session.positions - T_world_live[:3, 3], axis=1)
    order = np.argsort(d, kind="stable")[: config.k_nearest]
    return order[d[order] <= config.radius_m]


def local_map(
    map_session: Session, indices: Sequence[int] | np.ndarray, centre: np.ndarray, radius_m: float
) -> list[np.ndarray]:
    """Per map scan ``indices``: float64 ``[K_i, 3]`` world points within ``radius_m`` (xy) of
    ``centre`` ``[3]``."""
    chunks = []
    for i in indices:
        world = map_session[int(i)].world_xyz().astype(np.float64)
        chunks.append(world[np.hypot(world[:, 0] - centre[0], world[:, 1] - centre[1]) <= radius_m])
    return chunks


def _into_live(world: np.ndarray, pose: np.ndarray, level: np.ndarray) -> np.ndarray:
    """World points ``[N, 3]`` -> float32 ``[N, 4]`` in the live frame at ``pose``, levelled
    with the roll and pitch of ``level`` (exactly as the live image was made)."""
    points = np.zeros((len(world), 4), dtype=np.float32)
    points[:, :3] = transform_points(invert(pose), world)
    return level_points(points, level)


def truth_from_scan(
    live: Scan,
    map_session: Session,
    bev: BEVConfig,
    config: GroundTruthConfig | None = None,
    *,
    scan_index: int = -1,
) -> CellTruth:
    """Change ground truth of one live scan against the map session (module docstring steps).

    Args:
        live: the live scan (its pose = the dataset prior, ``T_world_sensor``).
        map_session: the map traversal(s); its poses pick and place the map scans.
        bev: the live images' BEV config (window, height band, height offset).
        config: :class:`GroundTruthConfig`.
        scan_index: recorded in the result (index of ``live`` in its session).

    Returns:
        :class:`CellTruth`; when the registration is rejected (or no map scan is near), the
        grids use the prior pose and ``accepted`` is False with the reason.
    """
    config = config or GroundTruthConfig()
    grid = truth_grid(bev, config.cell_m)
    prior = live.pose
    near = nearest_map_scans(map_session, prior, config)
    crop_m = grid.size * grid.resolution_m / np.sqrt(2.0) + config.crop_margin_m
    chunks = local_map(map_session, near, prior[:3, 3], crop_m)
    world = np.concatenate(chunks) if chunks else np.zeros((0, 3))
    if not len(near):
        registration = _rejected(f"no map scan within {config.radius_m:g} m", prior)
    elif len(world) == 0:
        registration = _rejected("the map scans near the live pose hold no points", prior)
    else:  # registered in the prior live frame: small coordinates, identity prior
        result = register(
            live.points, transform_points(invert(prior), world), None, config.registration
        )
        registration = dataclasses.replace(result, transform=prior @ result.transform)
    if not registration.accepted:
        log.warning(
            "live scan %d (stamp %d) rejected: %s", scan_index, live.stamp, registration.reason
        )
    pose = registration.transform if registration.accepted else prior

    live_points = level_points(live.points, prior)
    map_points = _into_live(world, pose, prior)
    live_h, live_occ = height_grid(live_points, grid)
    map_h, map_occ = height_grid(map_points, grid)
    live_seen = map_seen = np.ones_like(live_occ)
    if config.visibility:
        live_seen = seen_cells(live_points, np.zeros(2), grid, config.azimuth_bin_deg) | live_occ
        map_seen = map_occ.copy()
        for i, chunk in zip(near, chunks):
            origin = _into_live(map_session.poses[int(i)][None, :3, 3], pose, prior)[0, :2]
            scan = _into_live(chunk, pose, prior)
            map_seen |= seen_cells(scan, origin.astype(np.float64), grid, config.azimuth_bin_deg)
    th, tol = config.th_percent, config.tolerance_cells
    changed = changed_cells(live_h, map_h, live_occ, map_occ, th, tol, live_seen, map_seen)
    return CellTruth(
        changed=changed,
        live_height=live_h,
        map_height=map_h,
        live_occupied=live_occ,
        map_occupied=map_occ,
        live_seen=live_seen,
        map_seen=map_seen,
        cell_m=grid.resolution_m,
        source="data",
        th_percent=th,
        tolerance_cells=tol,
        scan_index=scan_index,
        stamp=live.stamp,
        registration=registration,
        T_world_sensor=pose,
    )


def _rejected(reason: str, prior: np.ndarray) -> Registration:
    return Registration(prior, 0.0, float("inf"), "icp", False, reason)


def truth_from_data(
    live_session: Session,
    live_indices: Sequence[int] | np.ndarray,
    map_session: Session,
    bev: BEVConfig,
    config: GroundTruthConfig | None = None,
    progress: bool = True,
) -> list[CellTruth]:
    """:func:`truth_from_scan` for the scans ``live_indices`` of ``live_session``.

    Rejected registrations are not fatal: their truths come back with ``accepted=False``
    (listed by :func:`rejected`) and scoring leaves them out.
    """
    from tqdm.auto import tqdm

    config = config or GroundTruthConfig()
    log.info("change ground truth for %d live scans: %s", len(live_indices), config)
    truths = [
        truth_from_scan(live_session[int(i)], map_session, bev, config, scan_index=int(i))
        for i in tqdm(live_indices, desc="ground truth", disable=not progress)
    ]
    log.info("%d of %d registrations accepted", sum(t.accepted for t in truths), len(truths))
    return truths


def rejected(truths: Sequence[CellTruth]) -> list[tuple[int, str]]:
    """``(scan_index, reason)`` of every truth whose registration was rejected."""
    return [(t.scan_index, t.reason) for t in truths if not t.accepted]


# ----------------------------------------------------------------------------- exact
def truth_exact(
    live_scan: Scan,
    world_truth: WorldTruth,
    world: World,
    map_season: str,
    live_season: str,
    bev: BEVConfig,
    config: GroundTruthConfig | None = None,
    *,
    true_pose: np.ndarray | None = None,
    scan_index: int = -1,
) -> CellTruth:
    """Exact change truth of a simulated live scan (module docstring), on the same grid.

    Args:
        live_scan: a simulated scan with ``labels`` (object id per point).
        world_truth, world: :func:`toolkit.sim.load_truth` / :func:`toolkit.sim.load_world`.
        map_season, live_season: NCLT dates (or labels) of the map and the live session.
        bev: the live images' BEV config (its height offset = the sim's ``body_height_m``).
        config: only ``cell_m`` is used.
        true_pose: ``[4, 4]`` pose the scan was cast from (:func:`toolkit.sim.load_true_poses`);
            the map season is ray cast from it (default: the scan's dataset pose, which
            carries the simulator's pose noise). Both clouds are levelled with the dataset
            pose, as the live image is.
    Raises:
        ValueError: the scan has no labels.
    """
    if live_scan.labels is None:
        raise ValueError("truth_exact needs a simulated scan with per-point labels (object ids)")
    config = config or GroundTruthConfig()
    grid = truth_grid(bev, config.cell_m)
    pose = live_scan.pose if true_pose is None else np.asarray(true_pose, dtype=np.float64)
    map_points, map_labels = world.raycast(map_season, pose)
    live = level_points(live_scan.points, live_scan.pose)
    past = level_points(map_points, live_scan.pose)
    live_h, live_occ = height_grid(live, grid)
    map_h, map_occ = height_grid(past, grid)
    live_changed = world_truth.is_changed(live_scan.labels, map_season, live_season)
    map_changed = world_truth.is_changed(map_labels, map_season, live_season)
    changed = cells_of(live, live_changed & in_band(live, grid), grid)
    changed |= cells_of(past, map_changed & in_band(past, grid), grid)
    everywhere = np.ones_like(changed)
    return CellTruth(
        changed=changed,
        live_height=live_h,
        map_height=map_h,
        live_occupied=live_occ,
        map_occupied=map_occ,
        live_seen=everywhere,
        map_seen=everywhere,
        cell_m=grid.resolution_m,
        source="exact",
        th_percent=float("nan"),
        tolerance_cells=0,
        scan_index=scan_index,
        stamp=live_scan.stamp,
        registration=None,
        T_world_sensor=pose,
    )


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


__all__ = [
    "CellTruth",
    "GroundTruthConfig",
    "Registration",
    "RegistrationConfig",
    "cells_of",
    "change_magnitude",
    "changed_cells",
    "height_grid",
    "in_band",
    "local_map",
    "nearest_map_scans",
    "register",
    "rejected",
    "relabel",
    "seen_cells",
    "sweep_th",
    "truth_exact",
    "truth_from_data",
    "truth_from_scan",
    "truth_grid",
]
