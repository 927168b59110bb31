"""Point-level scores of change maps: each live point back-projected to its change-map cell
(the preservation / rejection rates of LiDAR map-cleaning benchmarks), beside the random
flags of the same share of cells.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from toolkit.datasets.scan import Scan
from toolkit.image.bev import BEVConfig, cell_indices
from toolkit.image.stacks import level_points
from toolkit.image.terrain import band_frame
from toolkit.score.metrics import check_maps
from toolkit.truth.cells import CellTruth, in_band


@dataclass(frozen=True)
class PointScores:
    """Point-level figures (LiDAR map-cleaning benchmarks' preservation / rejection rates).

    ``changed_found``: changed points whose cell is flagged / changed points; ``static_kept``:
    static points whose cell is not flagged / static points. Only cells holding points are
    flagged; random flags of the same ``flagged_fraction`` of those cells reach about
    ``flagged_fraction`` and ``1 - flagged_fraction``.
    """

    changed_found: float
    static_kept: float
    changed_points: int
    static_points: int
    flagged_fraction: float
    thresholds: np.ndarray


def truth_flag_rates(truths: Sequence[CellTruth]) -> np.ndarray:
    """float ``[B]``: each truth's changed cells / its occupied cells (for ``flag_rates``)."""
    return np.array([t.changed.sum() / max(int(t.occupied.sum()), 1) for t in truths])


def _flags(
    flat: np.ndarray, occupied: np.ndarray, threshold: float | None, rate: float | None
) -> tuple[np.ndarray, float]:
    """Flagged occupied cells of one flattened map and the threshold that flags them.

    Only cells holding points can be flagged: flags on empty cells find no point, and a rate
    over all cells would flag a tiny blob (changed cells are ~0.2% of a BEV window's cells).
    """
    if threshold is not None:
        return (flat > threshold) & occupied, float(threshold)
    candidates = np.flatnonzero(occupied)
    k = round((rate or 0.0) * len(candidates))
    flags = np.zeros(flat.size, dtype=bool)
    order = np.argsort(-flat[candidates], kind="stable")  # ties: the lower pixel index first
    flags[candidates[order[:k]]] = True
    return flags, float(flat[flags].min()) if k else float("inf")


def point_level(
    change_maps: np.ndarray,
    scans: Sequence[Scan],
    point_labels_changed: Sequence[np.ndarray],
    bev: BEVConfig,
    *,
    threshold: float | None = None,
    flag_rates: Sequence[float] | np.ndarray | None = None,
    gravity_align: bool = True,
) -> PointScores:
    """Back-project each live point in the height band to its change-map cell and count.

    Args:
        change_maps: float ``[B, H, W]`` over the live images' window (any resolution).
        scans: the ``B`` live scans; point_labels_changed: bool ``[N_b]`` per scan.
        bev: the images' BEV config (window, band, offset); points levelled as the images were.
        threshold: flag cells scoring above it; or
        flag_rates: ``[B]`` fraction of each map's occupied cells (holding a band point) to
            flag, highest scores first (ties by pixel index); ``truth_flag_rates(truths)``
            flags the truth's share of changed among occupied cells.
    """
    maps = check_maps(change_maps, len(scans))
    if (threshold is None) == (flag_rates is None):
        raise ValueError("give exactly one of threshold and flag_rates")
    if len(point_labels_changed) != len(scans):
        raise ValueError(f"{len(point_labels_changed)} label arrays for {len(scans)} scans")
    _, h, w = maps.shape
    if h != w:
        raise ValueError(f"change maps must be square (BEV windows are), got {h} x {w}")
    rates = (
        None if flag_rates is None else np.broadcast_to(np.asarray(flag_rates, float), len(scans))
    )
    cell_m = bev.resolution_m if h == bev.size else bev.size * bev.resolution_m / h
    found = changed = kept = static = flagged_cells = occupied_cells = 0
    thresholds = np.zeros(len(scans))
    for b, scan in enumerate(scans):
        labels = np.asarray(point_labels_changed[b], dtype=bool)
        if labels.shape != (len(scan.points),):
            raise ValueError(f"scan {b}: {labels.shape} labels for {len(scan.points)} points")
        points = level_points(scan.points, scan.pose) if gravity_align else scan.points
        points = band_frame(points, bev)
        band = in_band(points, bev)
        rows, cols, inside = cell_indices(points[band, :2], h, cell_m)
        pixel = rows[inside] * w + cols[inside]
        occupied = np.bincount(pixel, minlength=h * w) > 0
        rate = None if rates is None else float(rates[b])
        flags, thresholds[b] = _flags(maps[b].ravel(), occupied, threshold, rate)
        flagged_cells += int(flags.sum())
        occupied_cells += int(occupied.sum())
        hit = flags[pixel]
        is_changed = labels[band][inside]
        found += int((hit & is_changed).sum())
        changed += int(is_changed.sum())
        kept += int((~hit & ~is_changed).sum())
        static += int((~is_changed).sum())
    return PointScores(
        changed_found=found / changed if changed else float("nan"),
        static_kept=kept / static if static else float("nan"),
        changed_points=changed,
        static_points=static,
        flagged_fraction=flagged_cells / occupied_cells if occupied_cells else float("nan"),
        thresholds=thresholds,
    )
