"""Recall@1 query by query, with bootstrap intervals, and with the query turned by a known yaw.

What the descriptor's done-when bars are judged on (issue 17): recall@1 at 5 m per query set
with a paired-bootstrap interval over its queries beside every localizer's, and the same
recall with every query turned about the sensor by 0..180 deg (a traversal driven the other
way sees its places turned by 180 deg).

* :func:`top1_hits`: per query, whether its first non-excluded answer lies within the radius,
  and whether it counts at all (a database item within the radius exists) -- the protocol of
  :func:`retrieval.evaluate.recall_at_n` at ``N = 1``, query by query;
* :func:`recall_interval`: recall (%) of the counted queries with its bootstrap interval;
  :func:`recall_difference`: the paired interval of one method's recall minus another's on
  the same queries;
* :func:`yawed_image_ranker` / :func:`yawed_scan_context_ranker`: the rankers of
  :mod:`retrieval.baselines` with the query turned first (the BEV image about its centre,
  the cloud about z).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from retrieval.baselines import Neighbours, Ranker, ScanContextDatabase, stack_clouds
from retrieval.evaluate import Exclusion, _compact, _nearest_allowed
from toolkit.datasets.scan import Session
from toolkit.image.scancontext import scan_context
from toolkit.image.stacks import ImageStack
from toolkit.learn.augment import rotate_yaw
from toolkit.score.bootstrap import Interval, paired_bootstrap


def top1_hits(
    query_xy: np.ndarray,
    retrieved: np.ndarray,
    db_xy: np.ndarray,
    radius_m: float = 5.0,
    exclusion: Exclusion | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Per query: right at rank 1, and counted.

    Args:
        query_xy: float ``[Q, 2]`` true positions [m].
        retrieved: int ``[Q, M]`` database positions, best first (-1 = none); excluded items
            are dropped and the rest move up, as in :func:`retrieval.evaluate.recall_at_n`.
        db_xy: float ``[D, 2]`` database positions [m].
    Returns:
        ``(hit, counted)`` bool ``[Q]`` each; recall@1 is ``hit[counted].mean()``.
    """
    query_xy = np.asarray(query_xy, dtype=np.float64).reshape(-1, 2)
    db_xy = np.asarray(db_xy, dtype=np.float64).reshape(-1, 2)
    retrieved = np.asarray(retrieved, dtype=np.int64)
    q = len(query_xy)
    if retrieved.ndim != 2 or len(retrieved) != q or retrieved.shape[1] < 1:
        raise ValueError(f"retrieved must be [{q}, M >= 1], got {retrieved.shape}")
    if not radius_m > 0:
        raise ValueError(f"radius_m must be positive, got {radius_m}")
    exclusion = exclusion or Exclusion()
    first = _compact(retrieved, exclusion.excluded(np.arange(q), retrieved))[:, 0]
    dist = np.linalg.norm(db_xy[first.clip(0)] - query_xy, axis=1)
    hit = (first >= 0) & (dist <= radius_m)
    counted = _nearest_allowed(query_xy, db_xy, exclusion) <= radius_m
    return hit & counted, counted


def recall_interval(hit: np.ndarray, resamples: int = 1000, seed: int = 0) -> Interval:
    """Recall (%) of ``hit`` (bool ``[Q]``, counted queries only) and its 95% interval."""
    hit = np.asarray(hit, dtype=np.float64)
    if hit.ndim != 1 or len(hit) == 0:
        raise ValueError(f"hit must be a non-empty [Q] array, got shape {hit.shape}")
    return paired_bootstrap(
        lambda idx: 100.0 * hit[idx].mean(axis=-1),
        len(hit),
        resamples=resamples,
        seed=seed,
        batched=True,
    )


def recall_difference(
    hit_a: np.ndarray, hit_b: np.ndarray, resamples: int = 1000, seed: int = 0
) -> Interval:
    """Recall of ``a`` minus recall of ``b`` (points), paired over the same queries ``[Q]``."""
    a, b = np.asarray(hit_a, dtype=np.float64), np.asarray(hit_b, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 1 or len(a) == 0:
        raise ValueError(f"hit arrays must be the same non-empty [Q], got {a.shape}, {b.shape}")
    return paired_bootstrap(
        lambda idx: 100.0 * (a[idx].mean(axis=-1) - b[idx].mean(axis=-1)),
        len(a),
        resamples=resamples,
        seed=seed,
        batched=True,
    )


def yawed_image_ranker(
    neighbours: Neighbours, stack: ImageStack, n: int, yaw_rad: float = 0.0
) -> Ranker:
    """:func:`retrieval.baselines.image_ranker` with each query image turned by ``yaw_rad``
    (the sensor's turn, left positive; :func:`toolkit.learn.augment.rotate_yaw`)."""

    def rank(items: np.ndarray) -> np.ndarray:
        images = torch.from_numpy(stack.float_images(np.asarray(items)))
        if yaw_rad:
            images = rotate_yaw(images, yaw_rad)
        return neighbours(images, n)[1]

    return rank


def yaw_cloud(points: np.ndarray, yaw_rad: float) -> np.ndarray:
    """``[N, >=2]`` points as seen after the sensor turned by ``yaw_rad`` about z (left +)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    out = np.array(points, copy=True)
    x, y = points[:, 0], points[:, 1]
    out[:, 0], out[:, 1] = c * x + s * y, -s * x + c * y  # R(yaw)^T p
    return out


def yawed_scan_context_ranker(
    database: ScanContextDatabase, session: Session, stack: ImageStack, n: int, yaw_rad: float
) -> Ranker:
    """:func:`retrieval.baselines.scan_context_ranker` with each query cloud turned first."""

    def rank(items: np.ndarray) -> np.ndarray:
        clouds = stack_clouds(session, stack, items)
        descs = np.stack([scan_context(yaw_cloud(c, yaw_rad), database.config) for c in clouds])
        return database.search(descs, n)[1]

    return rank
