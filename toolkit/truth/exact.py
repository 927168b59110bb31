"""Exact change truth from the simulator (:func:`truth_exact`): a cell is changed when a live
point of an object that differs between the seasons lands there in the band (pedestrians
always differ), or a point of such an object that the map season shows from the same pose (an
object removed since the map). Same grid as the truth from data (:mod:`toolkit.truth.cells`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from toolkit.datasets.scan import Scan
from toolkit.image.bev import BEVConfig
from toolkit.image.stacks import level_points
from toolkit.image.terrain import band_frame
from toolkit.truth.cells import CellTruth, cells_of, height_grid, in_band, truth_grid
from toolkit.truth.groundtruth import GroundTruthConfig

if TYPE_CHECKING:
    from toolkit.sim import World, WorldTruth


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
    live = band_frame(level_points(live_scan.points, live_scan.pose), bev)
    past = band_frame(level_points(map_points, live_scan.pose), bev)
    live_h, live_occ = height_grid(live, grid)
    map_h, map_occ = height_grid(past, grid)
    live_changed = _changed(world_truth, live_scan.labels, map_season, live_season, config)
    map_changed = _changed(world_truth, map_labels, map_season, live_season, config)
    changed = cells_of(live, live_changed & in_band(live, grid), grid)
    changed |= cells_of(past, map_changed & in_band(past, grid), grid)
    everywhere = np.ones_like(changed)
    return CellTruth.exact(
        changed, (live_h, map_h), (live_occ, map_occ), (everywhere, everywhere),
        grid.resolution_m, scan_index, live_scan.stamp, pose,
    )  # fmt: skip


def _changed(
    world_truth: WorldTruth, labels: np.ndarray, map_season: str, live_season: str,
    config: GroundTruthConfig,
) -> np.ndarray:  # fmt: skip
    """bool ``[N]``: the points of objects that differ between the seasons, those of
    ``config.unchanged_kinds`` left out."""
    changed = world_truth.is_changed(labels, map_season, live_season)
    if config.unchanged_kinds:  # names checked by the config
        changed &= ~np.isin(world_truth.kinds(labels), config.unchanged_kinds)
    return changed
