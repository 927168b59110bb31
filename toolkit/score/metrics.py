"""Scoring change maps against change ground truth: average precision at the cell and region
level, the truths' agreement and the baselines, each with the random baseline beside it (DESIGN "Ground truth and scoring").

Changed cells are a small fraction of an image (about 1% for parked cars in a 77 m window), so
an AP means little without its positive rate: every result here carries it, and :func:`render`
prints ``AP x (random y)``. The positive rate is what random scores are expected to reach in
all-point AP (up to a small-sample upward bias).

The ranking measures (all-point and 51-point AP, PR curves) are :mod:`toolkit.score.ap`;
point-level rates (live points back-projected to their cells) are :mod:`toolkit.score.points`.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from toolkit.score.ap import (
    average_precision,
    interpolated_ap,
    precision_recall_curve,
    ranked_aps,
)
from toolkit.score.cell_ranking import cells_descending, resample
from toolkit.truth.cells import CellTruth, change_magnitude

if TYPE_CHECKING:
    from toolkit.score.points import PointScores

log = logging.getLogger(__name__)

MaskMode = Literal["keep", "erase"]


# ----------------------------------------------------------------------------- cell level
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


def check_maps(change_maps: np.ndarray, n: int) -> np.ndarray:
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
    return cell_levels(change_maps, truths, [(cells, side)], n_points, max_recall)[0]


def cell_levels(
    change_maps: np.ndarray,
    truths: Sequence[CellTruth],
    variants: Sequence[tuple[Literal["all", "occupied"], ChangeSide]],
    n_points: int = 51,
    max_recall: float = 0.5,
) -> list[CellScores]:
    """:func:`cell_level` for each ``(cells, side)`` of ``variants``, each image's cells sorted
    once for all of them: the cells any variant ranks, in one order, each variant taking its
    own in that order (never more sorting than the variants one by one)."""
    maps = check_maps(change_maps, len(truths))
    b, k = len(truths), len(variants)
    ap, iap, rate = np.full((3, k, b), np.nan)
    rejected, without = 0, np.zeros(k, dtype=np.int64)
    for i, truth in enumerate(truths):
        if not truth.accepted:
            rejected += 1
            continue
        size = truth.changed.shape[0]
        scores = resample(maps[i], size).ravel()
        kept = [tuple(m.ravel() for m in scored_cells(truth, c, s)) for c, s in variants]
        scored = []
        for v, (keep, positives) in enumerate(kept):
            labels = positives[keep]
            rate[v, i] = labels.mean() if len(labels) else 0.0
            if labels.any():
                scored.append(v)
            else:
                without[v] += 1
        if not scored:
            continue
        wanted = np.logical_or.reduce([kept[v][0] for v in scored])  # any variant ranks it
        order = cells_descending(maps[i], size)
        order = order[wanted[order]]
        for v in scored:
            keep, positives = kept[v]
            ranked = order[keep[order]]
            ap[v, i], iap[v, i] = ranked_aps(
                scores[ranked], positives[ranked], n_points, max_recall
            )
    return [
        _cell_scores(ap[v], iap[v], rate[v], int(without[v]), rejected, cells)
        for v, (cells, _) in enumerate(variants)
    ]


def _cell_scores(
    ap: np.ndarray,
    iap: np.ndarray,
    rate: np.ndarray,
    without: int,
    rejected: int,
    cells: Literal["all", "occupied"],
) -> CellScores:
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
    maps = check_maps(change_maps, len(truths))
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
    scored: np.ndarray


def region_level(
    window_scores: np.ndarray,
    windows: np.ndarray,
    mode: MaskMode,
    image_size: int | tuple[int, int],
    truths: Sequence[CellTruth],
    cr_percent: float = 30.0,
    active: np.ndarray | None = None,
) -> RegionScores:
    """AP over masked windows, labelled changed when their evidence region's ratio of changed
    to occupied cells exceeds ``cr_percent`` (seed 001's CR, default 30 %).

    Args:
        window_scores: float ``[B, M]`` (higher = the localizer failed more = change).
        windows: int ``[B, M, 4]`` or ``[M, 4]`` image pixels; mode: ``keep`` / ``erase``.
        image_size: the live image's ``H`` or ``(H, W)``; truths: ``B`` :class:`CellTruth`.
        active: bool ``[B, M]``, the windows to score (e.g. the queries a detection made);
            default every window. Windows of rejected truths are never scored.
    Returns:
        :class:`RegionScores`; ``labels`` / ``ratios`` ``[B, M]`` for every window, ``scored``
        bool ``[B, M]`` the windows the AP ranks (in row-major order).
    """
    scores = np.asarray(window_scores, dtype=np.float64)
    if scores.ndim != 2 or len(scores) != len(truths):
        raise ValueError(f"window scores must be [B={len(truths)}, M], got {scores.shape}")
    ratios = region_ratios(truths, windows, mode, image_size)
    if ratios.shape != scores.shape:
        raise ValueError(f"window scores {scores.shape} do not match windows {ratios.shape}")
    labels = ratios > cr_percent / 100.0
    accepted = np.array([t.accepted for t in truths], dtype=bool)
    use = accepted[:, None] & (np.ones_like(labels) if active is None else np.asarray(active))
    s, y = scores[use], labels[use]
    return RegionScores(
        ap=average_precision(s, y),
        interp_ap=interpolated_ap(s, y),
        positive_rate=float(y.mean()) if len(y) else float("nan"),
        windows=len(y),
        positives=int(y.sum()),
        windows_rejected=int((~accepted).sum()) * scores.shape[1],
        labels=labels,
        ratios=ratios,
        cr_percent=float(cr_percent),
        scored=use,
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
    :func:`toolkit.truth.cells.change_magnitude`), so ``truth.changed == oracle > TH`` for data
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
