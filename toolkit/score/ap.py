"""Average precision and precision-recall curves of a ranking: the one definition every
score uses (cell, region and point levels in :mod:`toolkit.score.metrics`, the protocol's
ratios in :mod:`toolkit.score.bootstrap`, the multi-map diagnosis).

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

import numpy as np


def _ranked(scores: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    scores, labels = np.asarray(scores, dtype=np.float64), np.asarray(labels)
    if scores.ndim != 1 or labels.shape != scores.shape:
        raise ValueError(
            f"scores and labels must be 1-D of one length, got {scores.shape}, {labels.shape}"
        )
    order = descending(scores)
    return scores[order], labels[order]


def descending(scores: np.ndarray) -> np.ndarray:
    """int ``[N]``: the order of ``scores`` from the highest. The order inside a tie block does
    not matter (scores are taken per block of equal scores), so the unstable sort, ~5x faster
    than the stable one, is exact; and any subset of items taken in this order is ranked too,
    which lets one sort serve several scorings of one image (``ranked_aps``)."""
    return np.argsort(-np.asarray(scores, dtype=np.float64))


def _checked(s: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if not np.isfinite(s).all():
        raise ValueError(f"{int((~np.isfinite(s)).sum())} scores are NaN or infinite")
    if y.dtype != bool and not np.isin(y, (0, 1)).all():
        raise ValueError("labels must be boolean (or 0/1)")
    return s, y.astype(bool)


def _blocks(scores: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per tie block, highest scores first: cumulative true positives, items flagged (both
    float64 counts) and the block's score."""
    return _sorted_blocks(*_checked(*_ranked(scores, labels)))


def _sorted_blocks(s: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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


def both_aps(
    scores: np.ndarray, labels: np.ndarray, n_points: int = 51, max_recall: float = 0.5
) -> tuple[float, float]:
    """``(average_precision, interpolated_ap)`` of one ranking, sorted once."""
    return ranked_aps(*_ranked(scores, labels), n_points, max_recall)


def ranked_aps(
    ranked_scores: np.ndarray,
    ranked_labels: np.ndarray,
    n_points: int = 51,
    max_recall: float = 0.5,
) -> tuple[float, float]:
    """:func:`both_aps` of items already in :func:`descending` order (scores float64 ``[N]``,
    labels bool ``[N]``), without sorting them again."""
    tp, flagged, _ = _sorted_blocks(*_checked(ranked_scores, ranked_labels))
    return _all_point_ap(tp, flagged), _interpolated_ap(tp, flagged, n_points, max_recall)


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
