"""Scoring change maps against change ground truth: average precision at the cell, region and
point level, each with the random baseline beside it (DESIGN "Ground truth and scoring").

Changed cells are a small fraction of an image (about 1% for parked cars in a 77 m window), so
an AP means little without its positive rate: every result here carries it, and :func:`render`
prints ``AP x (random y)``. The positive rate is what random scores are expected to reach in
all-point AP (up to a small-sample upward bias).

Definitions (numpy only):

- Ranking: scores descending. Tied scores form one *block* that enters the PR curve as a single
  step, its items counted together, so the order of tied items never matters (the definition
  of scikit-learn's ``average_precision_score``).
- :func:`average_precision`: all-point AP ``sum_k (R_k - R_{k-1}) P_k`` over the blocks
  (the area under the step PR curve). A perfect ranking scores 1; a reversed one (every
  positive below every negative) at most the positive rate, exactly it if the positives tie.
- :func:`interpolated_ap` (seed 000): the mean of the interpolated precision
  ``max{P_k : R_k >= r}`` at ``n_points`` recalls evenly spaced on ``[0, max_recall]`` (51 on
  ``[0, 0.5]``); a mean, not a sum times the spacing, so a perfect ranking scores 1. A reversed
  ranking scores exactly the positive rate (its best precision is the final one, P/N).
- No positive: both APs are NaN (and such images stay out of means).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from toolkit.datasets.scan import Scan
from toolkit.image.bev import BEVConfig, cell_indices
from toolkit.image.stacks import level_points
from toolkit.truth.groundtruth import CellTruth, change_magnitude, in_band

log = logging.getLogger(__name__)

MaskMode = Literal["keep", "erase"]


# ----------------------------------------------------------------------------- AP
def _ranked(scores: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    scores, labels = np.asarray(scores, dtype=np.float64), np.asarray(labels)
    if scores.ndim != 1 or labels.shape != scores.shape:
        raise ValueError(
            f"scores and labels must be 1-D of one length, got {scores.shape}, {labels.shape}"
        )
    if not np.isfinite(scores).all():
        raise ValueError(f"{int((~np.isfinite(scores)).sum())} scores are NaN or infinite")
    if labels.dtype != bool and not np.isin(labels, (0, 1)).all():
        raise ValueError("labels must be boolean (or 0/1)")
    # The order inside a tie block does not matter (scores are taken per block of equal
    # scores), so the unstable sort, ~5x faster than the stable one, is exact.
    order = np.argsort(-scores)
    return scores[order], labels[order].astype(bool)


def _blocks(scores: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per tie block, highest scores first: cumulative true positives, items flagged (both
    float64 counts) and the block's score."""
    s, y = _ranked(scores, labels)
    block_end = np.append(np.flatnonzero(np.diff(s) != 0), len(s) - 1) if len(s) else s[:0]
    tp = np.cumsum(y)[block_end.astype(np.int64)].astype(np.float64)
    return tp, block_end + 1.0, s[block_end.astype(np.int64)]


def precision_recall_curve(
    scores: np.ndarray, labels: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Precision, recall and threshold float64 ``[K]`` at each of the ``K`` distinct scores,
    highest first (flagging every item scoring at least the threshold).

    Args:
        scores: ``[N]`` finite, higher = more likely changed; labels: bool ``[N]``.
    Recall is NaN throughout when there is no positive.
    """
    tp, flagged, thresholds = _blocks(scores, labels)
    positives = tp[-1] if len(tp) else 0.0
    recall = tp / positives if positives else np.full(len(tp), np.nan)
    return tp / flagged, recall, thresholds


def average_precision(scores: np.ndarray, labels: np.ndarray) -> float:
    """All-point AP (module docstring): ``[N]`` scores and bool labels -> float (NaN if none
    positive). Summed as ``sum(new positives x precision) / P``, so a perfect ranking gives
    exactly 1 (``P / P``) rather than a sum of ``1 / P`` steps."""
    tp, flagged, _ = _blocks(scores, labels)
    return _all_point_ap(tp, flagged)


def _all_point_ap(tp: np.ndarray, flagged: np.ndarray) -> float:
    if not len(tp) or tp[-1] == 0:
        return float("nan")
    return float(np.sum(np.diff(tp, prepend=0.0) * (tp / flagged)) / tp[-1])


def interpolated_ap(
    scores: np.ndarray, labels: np.ndarray, n_points: int = 51, max_recall: float = 0.5
) -> float:
    """Seed 000's interpolated AP: mean interpolated precision at ``n_points`` recalls on
    ``[0, max_recall]`` (module docstring); NaN if none positive."""
    tp, flagged, _ = _blocks(scores, labels)
    return _interpolated_ap(tp, flagged, n_points, max_recall)


def _interpolated_ap(
    tp: np.ndarray, flagged: np.ndarray, n_points: int, max_recall: float
) -> float:
    if n_points < 1 or not 0.0 <= max_recall <= 1.0:
        raise ValueError(
            f"need n_points >= 1 and max_recall in [0, 1], got {n_points}, {max_recall}"
        )
    if not len(tp) or tp[-1] == 0:
        return float("nan")
    precision, recall = tp / flagged, tp / tp[-1]
    best_after = np.maximum.accumulate(precision[::-1])[::-1]  # max precision at recall >= R_k
    grid = np.linspace(0.0, max_recall, n_points)
    first = np.searchsorted(recall, grid - 1e-12, side="left")  # first block reaching r
    return float(np.mean(best_after[first]))  # recall reaches 1 at the last block


# ----------------------------------------------------------------------------- cell level
def resample(change_map: np.ndarray, size: int) -> np.ndarray:
    """Nearest resampling of ``[H, W]`` onto ``[size, size]`` over the same window: cell i
    takes pixel ``floor((i + 0.5) * H / size)`` (the pixel under its centre)."""
    h, w = change_map.shape
    centre = np.arange(size) + 0.5
    rows = np.floor(centre * h / size).astype(np.int64)
    cols = np.floor(centre * w / size).astype(np.int64)
    return np.asarray(change_map)[rows[:, None], cols[None, :]]


@dataclass(frozen=True)
class CellScores:
    """Cell-level scores (seed 000): per image ``[B]`` (NaN where not scored) and means over
    the images with an accepted truth and at least one changed cell."""

    ap: np.ndarray
    interp_ap: np.ndarray
    positive_rate: np.ndarray
    mean_ap: float
    mean_interp_ap: float
    mean_positive_rate: float
    images_scored: int
    images_without_change: int
    images_rejected: int
    cells: Literal["all", "occupied"]


def _check_maps(change_maps: np.ndarray, n: int) -> np.ndarray:
    maps = np.asarray(change_maps, dtype=np.float64)
    if maps.ndim != 3 or len(maps) != n:
        raise ValueError(f"change maps must be [B={n}, H, W], got shape {maps.shape}")
    return maps


#: Which changes a cell-level score is about, and which cells it ranks (see :func:`scored_cells`).
ChangeSide = Literal["all", "added", "removed"]


def scored_cells(
    truth: CellTruth, cells: Literal["all", "occupied"], side: ChangeSide
) -> tuple[np.ndarray, np.ndarray]:
    """``(ranked, positives)`` bool ``[G, G]`` of one truth for a cell-level score.

    ``all``: every change, over ``cells`` (all cells, or those occupied in the live scan or the
    map). ``added``: changes the live scan shows, over the cells it occupies. ``removed``:
    changes it cannot show (a changed cell without a live point: an object gone since the
    map), over every cell it leaves empty. Neither split ranks by the map's occupancy, which a
    detector does not know: only the localizer's knowledge of the map can find ``removed``.
    """
    live = truth.live_occupied
    if side == "added":
        return live, truth.changed & live
    if side == "removed":
        return ~live, truth.changed & ~live
    if side != "all":
        raise ValueError(f"unknown change side {side!r}; use all, added or removed")
    keep = truth.occupied if cells == "occupied" else np.ones_like(truth.changed)
    return keep, truth.changed


def cell_level(
    change_maps: np.ndarray,
    truths: Sequence[CellTruth],
    *,
    cells: Literal["all", "occupied"] = "all",
    side: ChangeSide = "all",
    n_points: int = 51,
    max_recall: float = 0.5,
) -> CellScores:
    """Rank each image's evaluation cells by its change map; AP per image, mAP over images.

    Args:
        change_maps: float ``[B, H, W]`` at image resolution (higher = more likely changed);
            resampled to each truth's ``[G, G]`` grid (same window) by :func:`resample`.
        truths: ``B`` :class:`CellTruth`; rejected registrations are left out.
        cells: ``all`` cells of the image are ranked (seed 000), or only ``occupied`` ones.
        side: ``all`` changes, or only the ``added`` / ``removed`` ones (:func:`scored_cells`).
    """
    maps = _check_maps(change_maps, len(truths))
    b = len(truths)
    ap, iap, rate = np.full(b, np.nan), np.full(b, np.nan), np.full(b, np.nan)
    rejected = without = 0
    for i, truth in enumerate(truths):
        if not truth.accepted:
            rejected += 1
            continue
        scores = resample(maps[i], truth.changed.shape[0])
        keep, positives = scored_cells(truth, cells, side)
        labels, ranked = positives[keep], scores[keep]
        rate[i] = labels.mean() if len(labels) else 0.0
        if not labels.any():
            without += 1
            continue
        tp, flagged, _ = _blocks(ranked, labels)  # one sort for both APs
        ap[i] = _all_point_ap(tp, flagged)
        iap[i] = _interpolated_ap(tp, flagged, n_points, max_recall)
    scored = ~np.isnan(ap)

    def mean(x: np.ndarray) -> float:
        return float(x[scored].mean()) if scored.any() else float("nan")

    return CellScores(
        ap=ap,
        interp_ap=iap,
        positive_rate=np.where(scored, rate, np.nan),
        mean_ap=mean(ap),
        mean_interp_ap=mean(iap),
        mean_positive_rate=mean(rate),
        images_scored=int(scored.sum()),
        images_without_change=without,
        images_rejected=rejected,
        cells=cells,
    )


def cell_pr_curve(
    change_maps: np.ndarray,
    truths: Sequence[CellTruth],
    *,
    cells: Literal["all", "occupied"] = "all",
    side: ChangeSide = "all",
) -> tuple[np.ndarray, np.ndarray]:
    """The cell-level precision-recall curve of :func:`cell_level`: its area is the mean AP.

    At each recall ``r``, the mean over the images :func:`cell_level` scores (same cells,
    same resampling) of each image's step precision, the precision of its first tie block
    reaching ``r``. Pooling every image's cells into one ranking instead compares scores
    across images, whose change maps need not share a scale, and draws a curve that has
    nothing to do with the mAP beside it.

    Returns:
        ``(precision, recall)`` float64 ``[2K]``: the step curve as a polyline (two points
        per step), so the area under the plotted line (trapezoids) is exactly the mean AP.
    """
    maps = _check_maps(change_maps, len(truths))
    steps = []
    for m, truth in zip(maps, truths):
        if not truth.accepted:
            continue
        keep, positives = scored_cells(truth, cells, side)
        labels = positives[keep]
        if labels.any():
            precision, recall, _ = precision_recall_curve(
                resample(m, len(truth.changed))[keep], labels
            )
            steps.append((precision, recall))
    if not steps:
        return np.zeros(0), np.zeros(0)
    ends = np.unique(np.concatenate([r for _, r in steps]))  # every image's recall steps
    # On (ends[j-1], ends[j]] each image's precision is that of its first block reaching it.
    mean = np.mean([p[np.searchsorted(r, ends, side="left")] for p, r in steps], axis=0)
    starts = np.concatenate([[0.0], ends[:-1]])
    return np.repeat(mean, 2), np.column_stack([starts, ends]).ravel()


# ----------------------------------------------------------------------------- region level
def window_cells(windows: np.ndarray, image_size: tuple[int, int], grid_size: int) -> np.ndarray:
    """Windows ``[M, 4]`` (top, left, height, width; image pixels) -> the cells under them,
    int64 ``[M, 4]`` half-open (row0, row1, col0, col1) on a ``grid_size`` grid: a cell belongs
    to a window when the pixel under its centre does (as :func:`resample` reads it)."""
    windows = np.asarray(windows, dtype=np.int64).reshape(-1, 4)
    centre = np.arange(grid_size) + 0.5
    rows = np.floor(centre * image_size[0] / grid_size).astype(np.int64)
    cols = np.floor(centre * image_size[1] / grid_size).astype(np.int64)
    top, left, height, width = windows.T
    return np.stack(
        [
            np.searchsorted(rows, top),
            np.searchsorted(rows, top + height),
            np.searchsorted(cols, left),
            np.searchsorted(cols, left + width),
        ],
        axis=1,
    )


def _box_sums(grid: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Sums of ``grid [G, G]`` inside half-open boxes ``[M, 4]`` (an integral image)."""
    integral = np.zeros((grid.shape[0] + 1, grid.shape[1] + 1), dtype=np.int64)
    integral[1:, 1:] = np.cumsum(np.cumsum(grid, axis=0, dtype=np.int64), axis=1)
    r0, r1, c0, c1 = box.T
    return integral[r1, c1] - integral[r0, c1] - integral[r1, c0] + integral[r0, c0]


def region_ratios(
    truths: Sequence[CellTruth],
    windows: np.ndarray,
    mode: MaskMode,
    image_size: int | tuple[int, int],
) -> np.ndarray:
    """float ``[B, M]``: changed / occupied cells in each window's evidence region (the window
    for ``keep``, its complement for ``erase``); 0 where the region holds no occupied cell.

    Args:
        windows: int ``[B, M, 4]`` (or ``[M, 4]`` shared) ``(top, left, height, width)`` pixels.
        image_size: the live image's side ``H`` or ``(H, W)``.
    """
    if mode not in ("keep", "erase"):
        raise ValueError(f"unknown mask mode {mode!r}; use 'keep' or 'erase'")
    size = (image_size, image_size) if isinstance(image_size, int) else tuple(image_size)
    win = np.asarray(windows, dtype=np.int64)
    if win.ndim == 2:
        win = np.broadcast_to(win, (len(truths), *win.shape))
    if win.ndim != 3 or win.shape[0] != len(truths) or win.shape[2] != 4:
        raise ValueError(f"windows must be [B={len(truths)}, M, 4] or [M, 4], got {win.shape}")
    out = np.zeros(win.shape[:2])
    for b, truth in enumerate(truths):
        box = window_cells(win[b], (int(size[0]), int(size[-1])), truth.changed.shape[0])
        changed, occupied = _box_sums(truth.changed, box), _box_sums(truth.occupied, box)
        if mode == "erase":
            changed = int(truth.changed.sum()) - changed
            occupied = int(truth.occupied.sum()) - occupied
        out[b] = np.divide(changed, occupied, out=np.zeros(len(box)), where=occupied > 0)
    return out


def sweep_cr(
    truths: Sequence[CellTruth],
    cr_values: Sequence[float],
    windows: np.ndarray,
    mode: MaskMode,
    image_size: int | tuple[int, int],
) -> dict[float, np.ndarray]:
    """CR [%] -> bool ``[B, M]`` window labels (ratio > CR); the ratios are computed once."""
    ratios = region_ratios(truths, windows, mode, image_size)
    return {float(cr): ratios > cr / 100.0 for cr in cr_values}


@dataclass(frozen=True)
class RegionScores:
    """Region-level scores (seed 001): every masked window of an accepted image is a sample."""

    ap: float
    interp_ap: float
    positive_rate: float
    windows: int
    positives: int
    windows_rejected: int
    labels: np.ndarray
    ratios: np.ndarray
    cr_percent: float


def region_level(
    window_scores: np.ndarray,
    windows: np.ndarray,
    mode: MaskMode,
    image_size: int | tuple[int, int],
    truths: Sequence[CellTruth],
    cr_percent: float = 30.0,
) -> RegionScores:
    """AP over masked windows, labelled changed when their evidence region's ratio of changed
    to occupied cells exceeds ``cr_percent`` (seed 001's CR, default 30 %).

    Args:
        window_scores: float ``[B, M]`` (higher = the localizer failed more = change).
        windows: int ``[B, M, 4]`` or ``[M, 4]`` image pixels; mode: ``keep`` / ``erase``.
        image_size: the live image's ``H`` or ``(H, W)``; truths: ``B`` :class:`CellTruth`.
    Returns:
        :class:`RegionScores`; ``labels`` / ``ratios`` ``[B, M]`` for every window.
    """
    scores = np.asarray(window_scores, dtype=np.float64)
    if scores.ndim != 2 or len(scores) != len(truths):
        raise ValueError(f"window scores must be [B={len(truths)}, M], got {scores.shape}")
    ratios = region_ratios(truths, windows, mode, image_size)
    if ratios.shape != scores.shape:
        raise ValueError(f"window scores {scores.shape} do not match windows {ratios.shape}")
    labels = ratios > cr_percent / 100.0
    use = np.array([t.accepted for t in truths])
    s, y = scores[use].ravel(), labels[use].ravel()
    return RegionScores(
        ap=average_precision(s, y),
        interp_ap=interpolated_ap(s, y),
        positive_rate=float(y.mean()) if len(y) else float("nan"),
        windows=len(y),
        positives=int(y.sum()),
        windows_rejected=int((~use).sum()) * scores.shape[1],
        labels=labels,
        ratios=ratios,
        cr_percent=float(cr_percent),
    )


# ----------------------------------------------------------------------------- point level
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
    maps = _check_maps(change_maps, len(scans))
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


# ----------------------------------------------------------------------------- truth vs truth
def agreement(
    data_truths: Sequence[CellTruth], exact_truths: Sequence[CellTruth]
) -> dict[str, float]:
    """How well registration-based truth matches the exact one, over accepted images.

    Cells pooled over the images whose data truth was accepted: ``precision``, ``recall``,
    ``iou`` and ``f1`` of ``data.changed`` against ``exact.changed``; ``chance_precision`` =
    the exact positive rate among cells occupied in either truth (the precision of random flags
    on occupied cells), ``chance_f1`` = the F1 of random flags at the data truth's flag rate;
    ``images`` used and ``images_rejected``.

    Raises:
        ValueError: different lengths or grids.
    """
    if len(data_truths) != len(exact_truths):
        raise ValueError(f"{len(data_truths)} data truths but {len(exact_truths)} exact truths")
    tp = fp = fn = occupied = exact_pos = data_pos = used = 0
    for d, e in zip(data_truths, exact_truths):
        if d.changed.shape != e.changed.shape:
            raise ValueError(f"grids differ: {d.changed.shape} vs {e.changed.shape}")
        if not (d.accepted and e.accepted):
            continue
        used += 1
        tp += int((d.changed & e.changed).sum())
        fp += int((d.changed & ~e.changed).sum())
        fn += int((~d.changed & e.changed).sum())
        occupied += int((d.occupied | e.occupied).sum())
        exact_pos += int(e.changed.sum())
        data_pos += int(d.changed.sum())

    def ratio(a: float, b: float) -> float:
        return a / b if b else float("nan")

    p_exact, p_data = ratio(exact_pos, occupied), ratio(data_pos, occupied)
    return {
        "precision": ratio(tp, tp + fp),
        "recall": ratio(tp, tp + fn),
        "iou": ratio(tp, tp + fp + fn),
        "f1": ratio(2 * tp, 2 * tp + fp + fn),
        "chance_precision": p_exact,
        "chance_f1": ratio(2 * p_exact * p_data, p_exact + p_data),
        "images": float(used),
        "images_rejected": float(len(data_truths) - used),
    }


# ----------------------------------------------------------------------------- baselines
def oracle_scores(truth: CellTruth) -> np.ndarray:
    """The geometric oracle: float32 ``[G, G]`` height difference after registration.

    ``|live - map|`` MNTH under the truth's own comparison rule (tolerance, visibility;
    :func:`toolkit.truth.groundtruth.change_magnitude`), so ``truth.changed == oracle > TH`` for data
    truth. It needs the fine registered map that the masked-query method avoids: the upper
    reference beside every result (DESIGN "Ground truth and scoring", baselines); score it
    against exact truth where there is one.
    """
    return change_magnitude(
        truth.live_height,
        truth.map_height,
        truth.live_occupied,
        truth.map_occupied,
        truth.tolerance_cells,
        truth.live_seen,
        truth.map_seen,
    )


def random_scores(shape: tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
    """The random baseline: float64 uniform ``[0, 1)`` scores of ``shape`` from ``rng``."""
    return rng.random(shape)


# ----------------------------------------------------------------------------- rendering
def render(result: CellScores | RegionScores | PointScores) -> str:
    """One line per result, every AP beside its random baseline: ``AP x (random y)``."""
    if isinstance(result, CellScores):
        return (
            f"cell mAP {result.mean_ap:.3f} (random {result.mean_positive_rate:.3f}), "
            f"51-point mAP {result.mean_interp_ap:.3f} (random {result.mean_positive_rate:.3f}) "
            f"over {result.images_scored} images ({result.cells} cells; "
            f"{result.images_without_change} without change, {result.images_rejected} rejected)"
        )
    if isinstance(result, RegionScores):
        return (
            f"region AP {result.ap:.3f} (random {result.positive_rate:.3f}), 51-point AP "
            f"{result.interp_ap:.3f} (random {result.positive_rate:.3f}) over {result.windows} "
            f"windows ({result.positives} changed at CR {result.cr_percent:g} %)"
        )
    q = result.flagged_fraction
    return (
        f"changed points found {result.changed_found:.3f} (random {q:.3f}), static points kept "
        f"{result.static_kept:.3f} (random {1 - q:.3f}); {result.changed_points} changed, "
        f"{result.static_points} static points"
    )
