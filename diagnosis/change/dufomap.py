"""DUFOMap as a change detector: a ray-casting peer of the localizer's diagnosis (issue 18).

A user who has poses can skip the localizer: integrate the map session's and the live
session's scans into one DUFOMap (Duberg et al. 2024, KTH; ``pip install dufomap``: a voxel
octree where every ray marks the voxels it crosses free) and call every point that lies in
space some ray of the other session saw through a change. Live points seen through by map
rays are objects *added* since the map; map points seen through by live rays are objects
*removed*. The flags are rasterised onto the evaluation grid of each diagnosed live image
(the truth's ``cell_m`` cells over the live BEV window, levelled by the live pose, in the
height band; :mod:`toolkit.truth.cells`), so the project's scoring reads them unchanged.

Steps (:func:`dufomap_changes`)::

    scans within reach of the diagnosed live poses (both sessions, every k-th)
    -> integrate each into DUFOMap with its pose -> propagate (DUFOMap's void inflation)
    -> segment the diagnosed live scans (added) and their nearest map scans (removed)
    -> per cell: the flagged share of its in-band points, per side -> change map

What it needs that the localizer does not: both sessions' raw scans and metric poses (a map of
points, not the localizer's map images). What it sees that a BEV image does not: full 3D rays.

Cell score: the flagged share of the cell's in-band points (live points for ``added``, the
map views' points for ``removed``), the larger of the two; ``spread_cells`` adds half of the
neighbourhood's maximum so a flagged object's rim ranks above untouched cells (pose noise
puts one surface in neighbouring cells across sessions).
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from toolkit.core.config import check_fields, param
from toolkit.core.errors import ConfigError
from toolkit.core.geometry import yaw_of
from toolkit.datasets.scan import Scan
from toolkit.image.bev import BEVConfig, cell_indices
from toolkit.image.terrain import band_frame
from toolkit.truth.cells import in_band, truth_grid

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DufomapConfig:
    """DUFOMap's knobs (its paper: v = 0.1 m, d_s = 0.2 m, d_p = 1) and what is integrated."""

    resolution_m: float = param(0.3, "DUFOMap voxel side v [m] (paper: 0.1)", "> 0")
    inflate_hits_m: float = param(
        0.6, "d_s: hits inflated by this distance [m] (paper 0.2)", ">= 0"
    )
    inflate_unknown: int = param(1, "d_p: unknown voxels inflated by this many voxels", ">= 0")
    reach_m: float = param(
        40.0, "integrate scans within this distance of a diagnosed live pose [m]", "> 0"
    )
    max_range_m: float = param(
        40.0, "points farther than this from their sensor are cut [m]", "> 0"
    )
    min_range_m: float = param(0.5, "points nearer than this (the platform) are cut [m]", ">= 0")
    map_every: int = param(12, "integrate every k-th map-session scan within reach", ">= 1")
    live_every: int = param(12, "integrate every k-th live-session scan within reach", ">= 1")
    map_views: int = param(1, "nearest map scans whose flagged points are 'removed'", ">= 1")
    spread_cells: int = param(1, "cells around a flagged cell that get half its score", ">= 0")
    threads: int = param(0, "DUFOMap threads (0: every core)", ">= 0")
    label_all: bool = param(
        True, "label every live point (off: only those near the height band, all the maps read)"
    )

    def __post_init__(self) -> None:
        check_fields(self)
        if self.min_range_m >= self.max_range_m:
            raise ConfigError(
                f"DufomapConfig: min_range_m {self.min_range_m} must be below max_range_m "
                f"{self.max_range_m}"
            )


#: Named settings. ``default``: chosen on the tuning seed (seed 0, WI->SP, 92 live images):
#: cell mAP 0.530, against 0.540 for ``fine`` (three times the scans integrated, three map views)
#: and 0.527 for ``fine`` with one view; spreading flags to the neighbouring cells at half
#: strength beat none by 0.05-0.07 and tied two cells. ``demo``: half of ``default``'s scans,
#: for the demo's time budget. ``paper``: DUFOMap's published v, d_s, d_p, every scan.
DUFOMAP_PRESETS: dict[str, DufomapConfig] = {
    "default": DufomapConfig(),
    "fine": DufomapConfig(
        resolution_m=0.2, inflate_hits_m=0.4, map_every=4, live_every=4, map_views=3
    ),
    "demo": DufomapConfig(map_every=24, live_every=24, label_all=False),
    "paper": DufomapConfig(resolution_m=0.1, inflate_hits_m=0.2, map_every=1, live_every=1),
}


class ScanSource(Protocol):
    """What :func:`dufomap_changes` reads a session through: a :class:`toolkit.datasets.Session`
    or any indexable of :class:`Scan` with their ``poses [S, 4, 4]``."""

    poses: np.ndarray

    def __len__(self) -> int: ...

    def __getitem__(self, index: int) -> Scan: ...


class ScanList:
    """A :class:`ScanSource` over scans in memory (hand-made or pasted scans)."""

    def __init__(self, scans: Sequence[Scan]) -> None:
        self.scans = list(scans)
        self.poses = np.stack([s.pose for s in self.scans]) if self.scans else np.zeros((0, 4, 4))

    def __len__(self) -> int:
        return len(self.scans)

    def __getitem__(self, index: int) -> Scan:
        return self.scans[index]


@dataclass
class DufomapChanges:
    """Per diagnosed live image ``b`` (``B`` images, grid ``G = window / cell_m``).

    Attributes:
        added, removed: float32 ``[B, G, G]`` flagged share of each cell's in-band live
            points / map-view points (0 where none).
        maps: float32 ``[B, G, G]`` the change map scored (higher = change).
        live_labels: per image, bool ``[N_b]``: the live scan's points flagged (added); with
            ``label_all`` off only points near the height band are asked, the others False.
        map_labels: map scan index -> bool ``[N]``: its points flagged (removed); only points
            near the height band are asked (:func:`near_band`), the others are False.
        map_views: int64 ``[B, K]`` the map scans read as each image's removed side.
        seconds: wall time of ``integrate``, ``segment`` and ``rasterise`` [s].
        integrated: scans integrated per session (``map``, ``live``).
    """

    added: np.ndarray
    removed: np.ndarray
    maps: np.ndarray
    live_labels: list[np.ndarray]
    map_labels: dict[int, np.ndarray]
    map_views: np.ndarray
    grid: BEVConfig
    seconds: dict[str, float] = field(default_factory=dict)
    integrated: dict[str, int] = field(default_factory=dict)

    @property
    def seconds_per_image(self) -> float:
        return sum(self.seconds.values()) / max(len(self.maps), 1)


def _dufomap(config: DufomapConfig) -> Any:
    os.environ.setdefault("GLOG_minloglevel", "2")  # its C++ logs every call at INFO
    try:
        from dufomap import dufomap
    except ImportError as exc:  # a runtime dependency; say how to get it
        raise ConfigError(f"the dufomap peer needs `pip install dufomap` ({exc})") from exc
    return dufomap(
        config.resolution_m,
        config.inflate_hits_m,
        config.inflate_unknown,
        num_threads=config.threads,
    )


def _in_range(scan: Scan, config: DufomapConfig) -> np.ndarray:
    r = np.linalg.norm(scan.points[:, :3], axis=1)
    return (r >= config.min_range_m) & (r <= config.max_range_m)


def within_reach(poses: np.ndarray, targets: np.ndarray, reach_m: float) -> np.ndarray:
    """bool ``[S]``: poses ``[S, 4, 4]`` within ``reach_m`` (xy) of any target ``[T, 4, 4]``."""
    if len(poses) == 0 or len(targets) == 0:
        return np.zeros(len(poses), dtype=bool)
    d = np.linalg.norm(poses[:, None, :2, 3] - targets[None, :, :2, 3], axis=-1)
    return np.asarray(d.min(axis=1) <= reach_m)


def integration_plan(
    map_poses: np.ndarray,
    live_poses: np.ndarray,
    queries: np.ndarray,
    config: DufomapConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Scan indices to integrate ``(map, live)``: every k-th scan within reach of a diagnosed
    live pose, plus the diagnosed live scans themselves (they must see through what is gone)."""
    targets = live_poses[queries]
    near_map = np.flatnonzero(within_reach(map_poses, targets, config.reach_m))
    near_live = np.flatnonzero(within_reach(live_poses, targets, config.reach_m))
    live = np.union1d(near_live[:: config.live_every], queries)
    return near_map[:: config.map_every], live


def nearest_views(map_poses: np.ndarray, pose: np.ndarray, k: int) -> np.ndarray:
    """int64 ``[min(k, S)]``: the map scans nearest (xy) to ``pose``, nearest first."""
    d = np.linalg.norm(map_poses[:, :2, 3] - pose[:2, 3], axis=1)
    return np.argsort(d, kind="stable")[:k].astype(np.int64)


def to_level_frame(points_world: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """World points ``[N, 3]`` in the levelled frame of a sensor at ``pose`` (its position,
    heading kept, roll and pitch removed): the frame the live BEV image is drawn in
    (:func:`toolkit.image.stacks.level_points`)."""
    yaw = float(yaw_of(pose))
    c, s = np.cos(yaw), np.sin(yaw)
    d = np.asarray(points_world, dtype=np.float64)[:, :3] - pose[:3, 3]
    out = np.empty_like(d)
    out[:, 0] = c * d[:, 0] + s * d[:, 1]
    out[:, 1] = -s * d[:, 0] + c * d[:, 1]
    out[:, 2] = d[:, 2]
    return out.astype(np.float32)


def to_world(scan: Scan) -> np.ndarray:
    """float64 ``[N, 3]``: a scan's points in the world frame (``T_world_sensor``)."""
    xyz = scan.points[:, :3].astype(np.float64)
    return np.einsum("ij,kj->ki", scan.pose[:3, :3], xyz) + scan.pose[:3, 3]


def flag_share(points_level: np.ndarray, flags: np.ndarray, grid: BEVConfig) -> np.ndarray:
    """float32 ``[G, G]``: per cell, the share of its in-band points that are flagged."""
    band = in_band(points_level, grid)
    rows, cols, inside = cell_indices(points_level[band, :2], grid.size, grid.resolution_m)
    cell = rows[inside] * grid.size + cols[inside]
    total = np.bincount(cell, minlength=grid.size**2)
    hit = np.bincount(cell, weights=flags[band][inside].astype(np.float64), minlength=grid.size**2)
    hit = hit.astype(np.float64)  # bincount of no point at all is int64, even with weights
    share = np.divide(hit, total, out=np.zeros_like(hit), where=total > 0)
    return share.reshape(grid.size, grid.size).astype(np.float32)


def spread(score: np.ndarray, cells: int) -> np.ndarray:
    """``score`` plus half the maximum of the ``(2 cells + 1)^2`` neighbourhood where that
    exceeds it: a flagged cell's neighbours rank above untouched cells, below flagged ones."""
    if cells == 0:
        return score
    g0, g1 = score.shape
    pad = np.pad(score, cells)
    best = np.zeros_like(score)
    for dr in range(2 * cells + 1):
        for dc in range(2 * cells + 1):
            np.maximum(best, pad[dr : dr + g0, dc : dc + g1], out=best)
    return np.maximum(score, 0.5 * best).astype(np.float32)


def dufomap_changes(
    map_scans: ScanSource,
    live_scans: ScanSource,
    queries: Sequence[int] | np.ndarray,
    bev: BEVConfig,
    cell_m: float = 0.3,
    config: DufomapConfig | None = None,
    progress: bool = False,
) -> DufomapChanges:
    """Added / removed cells of the live scans ``queries`` (module docstring).

    Args:
        map_scans, live_scans: the two sessions (scans in their sensor frame, poses
            world-from-sensor, the same world frame).
        queries: indices into ``live_scans`` of the images to diagnose.
        bev: the live images' BEV config (window, height band and offset).
        cell_m: evaluation cell [m] (:class:`toolkit.truth.groundtruth.GroundTruthConfig`).

    Raises:
        ConfigError: no query, a query out of range, or an empty map session.
    """
    config = config or DufomapConfig()
    queries = np.asarray(queries, dtype=np.int64).reshape(-1)
    if len(queries) == 0:
        raise ConfigError("dufomap: no live scan to diagnose")
    if queries.min() < 0 or queries.max() >= len(live_scans):
        raise ConfigError(
            f"dufomap: live scan index out of range (the session has {len(live_scans)})"
        )
    if len(map_scans) == 0:
        raise ConfigError("dufomap: the map session has no scans")
    from tqdm.auto import tqdm

    grid = truth_grid(bev, cell_m)
    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    map_poses, live_poses = np.asarray(map_scans.poses), np.asarray(live_scans.poses)
    map_idx, live_idx = integration_plan(map_poses, live_poses, queries, config)
    engine = _dufomap(config)
    jobs = [(map_scans, int(i)) for i in map_idx] + [(live_scans, int(i)) for i in live_idx]
    for source, i in tqdm(jobs, desc="dufomap", disable=not progress):
        scan = source[i]
        engine.run(scan.points[_in_range(scan, config), :3], scan.pose, cloud_transform=True)
    engine.oncePropagateCluster(if_propagate=True, if_cluster=False)
    seconds["integrate"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    views = np.stack([nearest_views(map_poses, live_poses[q], config.map_views) for q in queries])
    map_labels: dict[int, np.ndarray] = {}
    map_world: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # near-band points, their flags
    for i in np.unique(views):
        scan = map_scans[int(i)]
        world = to_world(scan)
        near = near_band(world, scan.pose, bev)
        map_labels[int(i)] = _segment(engine, scan, config, near)
        map_world[int(i)] = world[near], map_labels[int(i)][near]
    live_labels, live_level = [], []
    for q in queries:
        scan = live_scans[int(q)]
        world = to_world(scan)
        ask = None if config.label_all else near_band(world, scan.pose, bev)
        live_labels.append(_segment(engine, scan, config, ask))
        live_level.append(to_level_frame(world, scan.pose))
    seconds["segment"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    g = grid.size
    added = np.zeros((len(queries), g, g), dtype=np.float32)
    removed = np.zeros_like(added)
    for b, q in enumerate(queries):
        pose = live_poses[q]
        added[b] = flag_share(band_frame(live_level[b], grid), live_labels[b], grid)
        pts = np.concatenate([map_world[int(v)][0] for v in views[b]])
        flags = np.concatenate([map_world[int(v)][1] for v in views[b]])
        removed[b] = flag_share(band_frame(to_level_frame(pts, pose), grid), flags, grid)
    maps = np.stack([spread(np.maximum(a, r), config.spread_cells) for a, r in zip(added, removed)])
    seconds["rasterise"] = time.perf_counter() - t0
    log.info(
        "dufomap: %d map + %d live scans integrated, %d images, %.1f s",
        len(map_idx), len(live_idx), len(queries), sum(seconds.values()),
    )  # fmt: skip
    return DufomapChanges(
        added=added,
        removed=removed,
        maps=maps,
        live_labels=live_labels,
        map_labels=map_labels,
        map_views=views,
        grid=grid,
        seconds=seconds,
        integrated={"map": len(map_idx), "live": len(live_idx)},
    )


def near_band(
    world: np.ndarray, pose: np.ndarray, bev: BEVConfig, margin_m: float = 1.0
) -> np.ndarray:
    """bool ``[N]``: world points ``[N, 3]`` whose height above the ground under a sensor at
    ``pose`` lies within ``margin_m`` of the BEV band (a nearby live sensor stands on ground
    of about the same height; the raster tests the band exactly in the live frame). Above a
    scan's own terrain (``bev.terrain_cell_m``) the band is not known before the raster: all."""
    if bev.terrain_cell_m:
        return np.ones(len(world), dtype=bool)
    h = world[:, 2] - pose[2, 3] + bev.height_offset_m
    return np.asarray((h >= bev.z_min_m - margin_m) & (h <= bev.z_max_m + margin_m))


def _segment(
    engine: Any, scan: Scan, config: DufomapConfig, select: np.ndarray | None = None
) -> np.ndarray:
    """bool ``[N]``: the scan's points DUFOMap calls dynamic (seen through by some ray);
    points cut by range, or outside ``select``, are never flagged."""
    keep = _in_range(scan, config) if select is None else _in_range(scan, config) & select
    flags = np.zeros(len(scan.points), dtype=bool)
    if keep.any():
        pts = np.ascontiguousarray(scan.points[keep, :3])
        flags[keep] = engine.segment(pts, scan.pose, cloud_transform=True).astype(bool)
    return flags
