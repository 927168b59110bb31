"""Change ground truth from data (seeds 000/001): registration and height differencing, the
only truth a real dataset has (:func:`truth_from_scan`), as named steps::

    map scans near the live pose -> local map (world) -> register the live scan to it (prior =
    dataset pose) -> map into the live sensor frame -> level both like the BEV image ->
    MNTH height grids at ``cell_m`` over the image's window -> label the cells

The grid, the labels and the TH sweep are :mod:`toolkit.truth.cells`; exact truth from the
simulator's object ids is :mod:`toolkit.truth.exact`; how well the two agree is
:func:`toolkit.score.metrics.agreement`.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from toolkit.core.config import check_fields, param
from toolkit.core.errors import ConfigError
from toolkit.core.geometry import invert, transform_points
from toolkit.datasets.scan import Scan, Session
from toolkit.image.bev import BEVConfig
from toolkit.image.stacks import level_points
from toolkit.image.terrain import above_terrain, band_frame, band_terrain
from toolkit.truth.cells import CellTruth, changed_cells, height_grid, seen_cells, truth_grid
from toolkit.truth.registration import Registration, RegistrationConfig, register

log = logging.getLogger(__name__)


#: The prior is the dataset pose (GPS/odometry grade), so the global step is only for a prior
#: that is plainly wrong: cross-season change alone brings a right alignment's fitness down
#: to 0.3-0.6 (on the small synthetic world 107 global attempts above 0.3 never improved on
#: ICP from the prior, and cost half the truth's time).
TRUTH_REGISTRATION = RegistrationConfig(global_below_fitness=0.3)

#: :class:`GroundTruthConfig` fields added after truth caches were first written: left out of a
#: cache's key at their defaults (:func:`toolkit.core.config.key_dict`), so caches stay valid
LATE_FIELDS = ("unchanged_kinds",)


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
    unchanged_kinds: tuple[str, ...] = param(
        (), "exact truth: objects of these simulator kinds count as unchanged (a diagnostic, "
        "e.g. crown: the tree crowns, a new instance each season)",
    )  # fmt: skip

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
        from toolkit.sim.objects import KIND_NAMES

        unknown = sorted(set(self.unchanged_kinds) - set(KIND_NAMES))
        if unknown:
            raise ConfigError(
                f"unchanged_kinds {unknown} are not simulator kinds (choose from {KIND_NAMES})"
            )

    @property
    def without(self) -> str:
        """``without-crown-bush`` for the kinds counted as unchanged, ``""`` for none: the
        name outputs scored on such a truth carry, so they sit beside the full truth's."""
        return "without-" + "-".join(self.unchanged_kinds) if self.unchanged_kinds else ""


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
        world = map_session.read(int(i), labels=False).world_xyz().astype(np.float64)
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
        registration = _rejected(f"no map scan within {config.radius_m:g} m", prior, config)
    elif len(world) == 0:
        registration = _rejected("the map scans near the live pose hold no points", prior, config)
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

    live_points = band_frame(level_points(live.points, prior), bev)
    map_level = _into_live(world, pose, prior)
    map_terrain = band_terrain(map_level, bev)  # one terrain for the local map and its scans
    map_points = above_terrain(map_level, map_terrain)
    live_h, live_occ = height_grid(live_points, grid)
    map_h, map_occ = height_grid(map_points, grid)
    live_seen = map_seen = np.ones_like(live_occ)
    if config.visibility:
        live_seen = seen_cells(live_points, np.zeros(2), grid, config.azimuth_bin_deg) | live_occ
        map_seen = map_occ.copy()
        for i, chunk in zip(near, chunks):
            origin = _into_live(map_session.poses[int(i)][None, :3, 3], pose, prior)[0, :2]
            scan = above_terrain(_into_live(chunk, pose, prior), map_terrain)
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


def _rejected(reason: str, prior: np.ndarray, config: GroundTruthConfig) -> Registration:
    """Rejected before registering: named by the method that would have run."""
    return Registration(prior, 0.0, float("inf"), config.registration.method, False, reason)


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
