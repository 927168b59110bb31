"""Paired bootstrap intervals over images, for ratios of detection scores.

A change map's score is a mean over images (cell mAP) or a pool over the windows of images
(region AP), and the images of one season pair differ a lot (some hold no change near the
sensor, some a whole car park), so a ratio such as ``mAP / random`` means little without its
spread. Both scores of a ratio are recomputed on the *same* resampled images (paired), so what
the interval measures is how much the comparison, not each score, depends on which images
were drawn. Percentile intervals, a seeded generator: the same inputs give the same interval.

The same resampling compares two runs on the same images (:func:`mean_difference`: the map
update's gain of one selection method over another, per evaluation image).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from toolkit.score.ap import descending


@dataclass(frozen=True)
class Interval:
    """A statistic on all images and its bootstrap percentile interval."""

    value: float
    low: float
    high: float
    resamples: int

    def __str__(self) -> str:
        return format_interval(self.to_dict())

    def to_dict(self) -> dict[str, float]:
        return {"value": self.value, "low": self.low, "high": self.high}

    def as_tuple(self) -> tuple[float, float, float]:
        """``(value, low, high)``."""
        return self.value, self.low, self.high


def format_interval(d: Mapping[str, float] | None) -> str:
    """``value [low, high]`` of an :meth:`Interval.to_dict`, or ``n/a`` for none or NaN."""
    if not d or not np.isfinite(d.get("value", np.nan)):
        return "n/a"
    return f"{d['value']:.2f} [{d['low']:.2f}, {d['high']:.2f}]"


def paired_bootstrap(
    statistic: Callable[[np.ndarray], Any],
    n_images: int,
    *,
    resamples: int = 1000,
    confidence: float = 0.95,
    seed: int = 0,
    batched: bool = False,
) -> Interval:
    """``statistic(image indices)`` on all images and on ``resamples`` resamples of them.

    Args:
        statistic: maps int64 ``[n_images]`` indices (drawn with replacement) to a float; NaN
            results (a resample without any positive) are left out of the interval.
        n_images: how many images there are.
        batched: ``statistic`` maps int64 ``[R, n_images]`` indices to ``[R]`` floats instead,
            and every resample is drawn in one call (``[1, n_images]`` for the value on all
            images). A vectorised statistic is much faster; the draws differ from the
            one-resample-at-a-time ones, so a figure keeps the mode it was made with.
    Returns:
        :class:`Interval` (NaN bounds when fewer than 10 resamples gave a number).
    """
    if n_images < 1 or resamples < 1 or not 0.0 < confidence < 1.0:
        raise ValueError(
            f"need n_images >= 1, resamples >= 1, confidence in (0, 1); got "
            f"{n_images}, {resamples}, {confidence}"
        )
    rng = np.random.default_rng(seed)
    if batched:
        value = float(statistic(np.arange(n_images)[None])[0])
        indices = rng.integers(0, n_images, size=(resamples, n_images))
        draws = np.asarray(statistic(indices), dtype=float)
    else:
        value = float(statistic(np.arange(n_images)))
        draws = np.array(
            [statistic(rng.integers(0, n_images, n_images)) for _ in range(resamples)],
            dtype=float,
        )
    draws = draws[np.isfinite(draws)]
    if len(draws) < 10:
        return Interval(value, float("nan"), float("nan"), len(draws))
    tail = 50.0 * (1.0 - confidence)
    low, high = np.percentile(draws, [tail, 100.0 - tail])
    return Interval(value, float(low), float(high), len(draws))


def mean_difference(
    a: np.ndarray,
    b: np.ndarray,
    *,
    resamples: int = 1000,
    confidence: float = 0.95,
    seed: int = 0,
) -> Interval:
    """``mean(a - b)``: the gain of ``a`` over ``b`` on the same images, with its interval.

    Args:
        a, b: float ``[E]`` per-image values of two runs on the same images (e.g. a map
            update's localization hits, or the mean hits over several random draws).
    Raises:
        ValueError: ``a`` and ``b`` are not equal, non-empty ``[E]`` vectors.
    """
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    if d.ndim != 1 or len(d) == 0:
        raise ValueError(f"need two equal, non-empty [E] vectors, got {np.shape(a)}, {np.shape(b)}")
    return paired_bootstrap(
        lambda idx: d[idx].mean(axis=1),
        len(d),
        resamples=resamples,
        confidence=confidence,
        seed=seed,
        batched=True,
    )


def ratio_of_means(
    numerator: np.ndarray, denominator: np.ndarray, *, resamples: int = 1000, seed: int = 0
) -> Interval:
    """``mean(numerator) / mean(denominator)`` over the images where both are finite.

    Cell level: per-image AP of a method over per-image AP of a baseline (or over the
    per-image positive rate, the random baseline's expected AP).
    """
    a, b = np.asarray(numerator, float), np.asarray(denominator, float)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"numerator and denominator must be [B], got {a.shape}, {b.shape}")
    keep = np.isfinite(a) & np.isfinite(b)
    a, b = a[keep], b[keep]
    if not len(a):
        return Interval(float("nan"), float("nan"), float("nan"), 0)

    def stat(idx: np.ndarray) -> np.ndarray:  # [R, n] draws at once (the same draws)
        den = b[idx].mean(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(den > 0, a[idx].mean(axis=1) / den, np.nan)

    return paired_bootstrap(stat, len(a), resamples=resamples, seed=seed, batched=True)


def pooled_ap_ratio(
    scores: np.ndarray,
    labels: np.ndarray,
    reference: np.ndarray | None = None,
    use: np.ndarray | None = None,
    *,
    resamples: int = 1000,
    seed: int = 0,
) -> Interval:
    """AP of ``scores`` pooled over the windows of the images, over the reference's AP.

    Region level: ``scores``, ``labels`` (and ``reference`` scores, and ``use``) ``[B, M]``;
    the reference defaults to random scores, whose expected AP is the positive rate.
    An image drawn k times enters its resample's pool k times, its windows as k tied copies
    (:class:`_PooledRanking`), so the windows are sorted once, not once per resample.
    """
    s, y = np.asarray(scores, float), np.asarray(labels, bool)
    if s.shape != y.shape or s.ndim != 2:
        raise ValueError(f"scores and labels must be [B, M] alike, got {s.shape}, {y.shape}")
    r = None if reference is None else np.asarray(reference, float)
    if r is not None and r.shape != s.shape:
        raise ValueError(f"reference {r.shape} differs from scores {s.shape}")
    u = np.ones_like(y) if use is None else np.asarray(use, bool)
    image = np.nonzero(u)[0]
    yy = y[u]
    b = len(s)
    ranked = _PooledRanking(s[u], yy, image, b)
    ref = None if r is None else _PooledRanking(r[u], yy, image, b)

    def stat(idx: np.ndarray) -> np.ndarray:
        out = np.empty(len(idx))
        for a in range(0, len(idx), _CHUNK):  # [chunk, blocks] counts at a time
            part = idx[a : a + _CHUNK]
            rows = np.repeat(np.arange(len(part)) * b, part.shape[1])
            draws = np.bincount(rows + part.ravel(), minlength=len(part) * b)
            draws = draws.reshape(len(part), b).astype(np.float64)
            ap = ranked.ap(draws)
            if ref is None:  # random scores: the drawn pool's positive rate
                tp, total = ranked.positives @ draws.T, ranked.items @ draws.T
                den = np.divide(tp, total, out=np.zeros(len(part)), where=total > 0)
            else:
                den = ref.ap(draws)
            with np.errstate(divide="ignore", invalid="ignore"):
                out[a : a + _CHUNK] = np.where(den > 0, ap / den, np.nan)
        return out

    return paired_bootstrap(stat, b, resamples=resamples, seed=seed, batched=True)


#: resamples scored at a time by :func:`pooled_ap_ratio` (bounds its memory)
_CHUNK = 128


class _PooledRanking:
    """Items ``[K]`` of ``B`` images ranked once, for the all-point AP
    (:func:`toolkit.score.ap.average_precision`) of any multiset of the images: per image,
    its positives and items up to each tie block holding a positive (the others add nothing),
    so a draw's true positives and flagged items per block are one product with its image
    counts (whole numbers, exact)."""

    def __init__(self, scores: np.ndarray, labels: np.ndarray, image: np.ndarray, b: int):
        order = descending(scores)
        s = scores[order]
        block = np.concatenate([[0], np.cumsum(np.diff(s) != 0)]) if len(s) else s[:0]
        blocks = int(block[-1]) + 1 if len(s) else 0
        pos, cnt = np.zeros((2, b, blocks))
        np.add.at(cnt, (image[order], block.astype(np.int64)), 1.0)
        np.add.at(pos, (image[order], block.astype(np.int64)), labels[order].astype(float))
        hits = pos.any(axis=0)  # only a block holding a positive adds to the AP
        self.tp, self.flagged = np.cumsum(pos, axis=1)[:, hits], np.cumsum(cnt, axis=1)[:, hits]
        self.positives, self.items = pos.sum(1), cnt.sum(1)

    def ap(self, draws: np.ndarray) -> np.ndarray:
        """``[R]`` APs of the pools with image counts ``draws`` ``[R, B]`` (NaN: no positive)."""
        tp, flagged = draws @ self.tp, draws @ self.flagged
        precision = np.divide(tp, flagged, out=np.zeros_like(tp), where=flagged > 0)
        gain = np.diff(tp, axis=1, prepend=0.0)
        total = tp[:, -1] if tp.shape[1] else np.zeros(len(draws))
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(total > 0, (gain * precision).sum(1) / total, np.nan)
