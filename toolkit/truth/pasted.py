"""Exact change truth of a folder written by :func:`toolkit.truth.paste.paste_changes`, on
the live images' evaluation grid (:mod:`toolkit.truth.cells`), in the same form as the
simulator's (:func:`toolkit.truth.exact.truth_exact`): a cell is changed where a pasted
(added) object's return in the live scan lands in the height band, or where a removed
object's return, as the map shows it from the live pose, does.

The map side of each truth is the live scan's ``k_nearest`` map scans by position, moved into
the live frame by the dataset poses (pasted data is registered by construction). Cells that
neither side could observe (:func:`toolkit.truth.cells.seen_cells`) are never changed: they
are left out of scoring, and :func:`unobserved_changes` counts what that drops.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from toolkit.core.errors import DatasetError
from toolkit.core.geometry import invert, transform_points
from toolkit.core.io import read_json, read_npy
from toolkit.datasets import open_session
from toolkit.datasets.scan import Scan, Session
from toolkit.image.bev import BEVConfig
from toolkit.image.stacks import level_points
from toolkit.image.terrain import above_terrain, band_frame, band_terrain
from toolkit.truth.cells import CellTruth, cells_of, height_grid, in_band, seen_cells, truth_grid
from toolkit.truth.groundtruth import GroundTruthConfig
from toolkit.truth.paste import PASTE_FILE, PASTE_FORMAT, TRUTH_DIR


def is_pasted(root: str | Path) -> bool:
    """Whether ``root`` was written by ``paste_changes`` (it holds ``paste.json``)."""
    return (Path(root) / PASTE_FILE).is_file()


def pasted_meta(root: str | Path, map_session: str, live_session: str) -> dict:
    """``paste.json`` of ``root``, checked against the sessions asked for.

    Raises:
        DatasetError: another format, or the sessions are not its map and live sessions.
    """
    path = Path(root) / PASTE_FILE
    meta = read_json(path)
    if meta.get("format") != PASTE_FORMAT:
        raise DatasetError(f"{path}: format {meta.get('format')!r}, expected {PASTE_FORMAT!r}")
    if (map_session, live_session) != (meta["map_session"], meta["live_session"]):
        raise DatasetError(
            f"{path}: the pasted truth is of map {meta['map_session']!r} -> live "
            f"{meta['live_session']!r}, not {map_session!r} -> {live_session!r}"
        )
    return meta


def point_changed(root: str | Path, scan: Scan) -> np.ndarray:
    """bool ``[N]``: the live (or map) scan's returns that belong to a pasted object."""
    assert scan.path is not None
    path = Path(root) / TRUTH_DIR / scan.session / f"{scan.path.stem}_ids.npy"
    if not path.is_file():
        raise DatasetError(f"{path}: not found (the pasted truth of {scan.path})")
    ids = read_npy(path)
    if len(ids) != len(scan.points):
        raise DatasetError(
            f"{path}: {len(ids)} ids for the {len(scan.points)} points of {scan.path}"
        )
    return ids > 0


def removed_points(root: str | Path, scan: Scan) -> np.ndarray:
    """float32 ``[K, 4]`` (x, y, z sensor frame, object id): what the map shows of the removed
    objects from the live scan's pose."""
    assert scan.path is not None
    path = Path(root) / TRUTH_DIR / scan.session / f"{scan.path.stem}_removed.npy"
    if not path.is_file():
        raise DatasetError(f"{path}: not found (the removed-object truth of {scan.path})")
    return read_npy(path)


def _map_points(live: Scan, maps: Session, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` nearest map scans in the live sensor frame ``[M, 4]`` and their origins
    ``[k, 3]``."""
    d = np.linalg.norm(maps.positions - live.pose[:3, 3], axis=1)
    clouds, origins = [], []
    T_live_world = invert(live.pose)
    for i in np.argsort(d, kind="stable")[:k]:
        scan = maps[int(i)]
        T = T_live_world @ scan.pose
        pts = scan.points.copy()
        pts[:, :3] = transform_points(T, scan.points[:, :3].astype(np.float64))
        clouds.append(pts)
        origins.append(T[:3, 3])
    return np.concatenate(clouds), np.array(origins)


def truth_pasted(
    live: Scan,
    maps: Session,
    root: str | Path,
    bev: BEVConfig,
    config: GroundTruthConfig | None = None,
    scan_index: int = -1,
) -> CellTruth:
    """Exact truth of one live scan of a pasted folder (module docstring)."""
    config = config or GroundTruthConfig()
    grid = truth_grid(bev, config.cell_m)
    live_lvl = level_points(live.points, live.pose)
    terrain = band_terrain(live_lvl, bev)  # the removed objects stand on the live scan's ground
    live_pts = above_terrain(live_lvl, terrain)
    map_raw, origins = _map_points(live, maps, config.k_nearest)
    map_pts = band_frame(level_points(map_raw, live.pose), bev)
    gone = removed_points(root, live)
    gone_pts = (
        above_terrain(level_points(gone, live.pose), terrain)
        if len(gone)
        else np.zeros((0, 4), np.float32)
    )
    live_h, live_occ = height_grid(live_pts, grid)
    map_h, map_occ = height_grid(map_pts, grid)
    changed = cells_of(live_pts, point_changed(root, live) & in_band(live_pts, grid), grid)
    changed |= cells_of(gone_pts, in_band(gone_pts, grid), grid)
    live_seen = seen_cells(live_pts, np.zeros(2), grid, config.azimuth_bin_deg) | live_occ
    map_seen = map_occ.copy()
    level_o = level_points(np.c_[origins, np.zeros(len(origins))].astype(np.float32), live.pose)
    for o in level_o:
        map_seen |= seen_cells(map_pts, o[:2].astype(np.float64), grid, config.azimuth_bin_deg)
    changed &= live_seen | map_seen
    return CellTruth.exact(
        changed, (live_h, map_h), (live_occ, map_occ), (live_seen, map_seen),
        grid.resolution_m, scan_index, live.stamp, live.pose,
    )  # fmt: skip


def unobserved_changes(
    live: Scan, root: str | Path, bev: BEVConfig, truth: CellTruth, config: GroundTruthConfig
) -> int:
    """Changed cells of the pasted objects that ``truth`` leaves out (observed by neither)."""
    grid = truth_grid(bev, config.cell_m)
    live_lvl = level_points(live.points, live.pose)
    terrain = band_terrain(live_lvl, bev)
    live_pts = above_terrain(live_lvl, terrain)
    every = cells_of(live_pts, point_changed(root, live) & in_band(live_pts, grid), grid)
    gone = removed_points(root, live)
    if len(gone):
        gone_pts = above_terrain(level_points(gone, live.pose), terrain)
        every |= cells_of(gone_pts, in_band(gone_pts, grid), grid)
    return int((every & ~truth.changed).sum())


def truths_pasted(
    root: str | Path,
    format: str,
    map_session: str,
    live_session: str,
    scan_indices: Sequence[int],
    bev: BEVConfig,
    config: GroundTruthConfig | None = None,
) -> list[CellTruth]:
    """Exact truths of live scans ``scan_indices`` of a pasted folder (what ``mapdiag score
    --truth exact`` reads there)."""
    pasted_meta(root, map_session, live_session)
    live = open_session(format, root, live_session)
    maps = open_session(format, root, map_session)
    return [truth_pasted(live[int(i)], maps, root, bev, config, int(i)) for i in scan_indices]


__all__ = [
    "is_pasted",
    "pasted_meta",
    "point_changed",
    "removed_points",
    "truth_pasted",
    "truths_pasted",
    "unobserved_changes",
]
