"""Pair mining (seed 002, III-A) and the sparse retrieval database.

A *candidate match* of an image is an image of a **different traversal** taken within
``d_lambda_m`` of it with a heading difference of at most ``max_heading_deg``; only images with
at least one candidate train, and each epoch draws one random candidate per image.

Why ``d_lambda_m = 3.5`` m rather than the paper's 0.1-0.5 m: seed 002's robots follow one
sidewalk, so their traversals overlap within decimetres. Ours drive up to +-1.5 m off the
centre line (two traversals up to 3 m apart) with scans every 2.2 m along the route (the
simulator's defaults), so the nearest scan of another traversal can be
``sqrt(3.0^2 + 1.1^2) = 3.2`` m away; 3.5 m gives every image a candidate while staying below
the 5 m at which retrieval counts as correct. Why a heading bound: BEV images are
heading-aligned, so a scan taken driving the other way is the same place rotated by 180
degrees, not a match the descriptor should be pulled onto.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from scipy.spatial import cKDTree

from toolkit.core.config import check_fields, param


@dataclass(frozen=True)
class PairConfig:
    d_lambda_m: float = param(
        3.5, "candidate matches lie within this distance [m] (d_lambda)", "> 0"
    )
    max_heading_deg: float = param(
        30.0, "largest heading difference of a candidate [deg]", "[0, 180]"
    )

    def __post_init__(self) -> None:
        check_fields(self)
        if not self.d_lambda_m > 0:
            raise ValueError(f"d_lambda_m must be positive, got {self.d_lambda_m}")
        if not 0 <= self.max_heading_deg <= 180:
            raise ValueError(f"max_heading_deg must be in [0, 180], got {self.max_heading_deg}")


@dataclass(frozen=True)
class Pairs:
    """Candidate lists in CSR form.

    Attributes:
        anchors: int64 ``[M]`` the images (ids as given to :func:`mine_pairs`) that train.
        offsets: int64 ``[M + 1]``; the candidates of ``anchors[k]`` are
            ``candidates[offsets[k]:offsets[k + 1]]``.
        candidates: int64 ``[K]`` image ids.
        considered: how many images were searched.
    """

    anchors: np.ndarray
    offsets: np.ndarray
    candidates: np.ndarray
    considered: int

    def __len__(self) -> int:
        return len(self.anchors)

    @property
    def counts(self) -> np.ndarray:
        """int64 ``[M]`` candidates per anchor."""
        return np.diff(self.offsets)

    def draw(self, generator: torch.Generator) -> np.ndarray:
        """One uniformly random candidate per anchor, int64 ``[M]`` (vectorised)."""
        u = torch.rand(len(self.anchors), generator=generator, dtype=torch.float64).numpy()
        pick = np.minimum((u * self.counts).astype(np.int64), self.counts - 1)
        return self.candidates[self.offsets[:-1] + pick]

    def summary(self) -> dict[str, float]:
        counts = self.counts
        return {
            "images": self.considered,
            "with_candidates": len(self.anchors),
            "fraction": len(self.anchors) / max(self.considered, 1),
            "mean_candidates": float(counts.mean()) if len(counts) else 0.0,
            "max_candidates": int(counts.max()) if len(counts) else 0,
        }

    def describe(self) -> str:
        s = self.summary()
        return (
            f"{s['with_candidates']} of {s['images']} images ({100 * s['fraction']:.1f}%) have a "
            f"candidate match (mean {s['mean_candidates']:.1f}, max {s['max_candidates']})"
        )


def wrap_angle(rad: np.ndarray) -> np.ndarray:
    """Angles to ``[-pi, pi)``."""
    return (np.asarray(rad) + np.pi) % (2 * np.pi) - np.pi


def mine_pairs(
    xy: np.ndarray,
    yaws: np.ndarray,
    traversals: np.ndarray,
    config: PairConfig | None = None,
    ids: np.ndarray | None = None,
) -> Pairs:
    """Candidate matches among the given images (seed 002, III-A).

    Args:
        xy: float ``[N x 2]`` world positions [m].
        yaws: float ``[N]`` headings [rad].
        traversals: int ``[N]`` traversal of each image.
        config: distance and heading bounds.
        ids: int64 ``[N]`` the ids to report (e.g. stack indices); default ``0..N-1``.
    Returns:
        :class:`Pairs`, anchors sorted by id, each anchor's candidates sorted by id.
    """
    config = config or PairConfig()
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    n = len(xy)
    yaws, traversals = np.asarray(yaws, dtype=np.float64), np.asarray(traversals)
    if yaws.shape != (n,) or traversals.shape != (n,):
        raise ValueError(
            f"xy [N, 2], yaws [N] and traversals [N] disagree: {xy.shape}, {yaws.shape}, "
            f"{traversals.shape}"
        )
    ids = np.arange(n, dtype=np.int64) if ids is None else np.asarray(ids, dtype=np.int64)
    if ids.shape != (n,):
        raise ValueError(f"ids must be [N] = [{n}], got {ids.shape}")
    empty = np.zeros(0, dtype=np.int64)
    if n == 0:
        return Pairs(empty, np.zeros(1, dtype=np.int64), empty, 0)
    ij = cKDTree(xy).query_pairs(config.d_lambda_m, output_type="ndarray").astype(np.int64)
    ij = np.concatenate([ij, ij[:, ::-1]])  # both directions
    i, j = ij[:, 0], ij[:, 1]
    dyaw = np.abs(wrap_angle(yaws[i] - yaws[j]))
    keep = (traversals[i] != traversals[j]) & (dyaw <= math.radians(config.max_heading_deg))
    a, c = ids[i[keep]], ids[j[keep]]
    order = np.lexsort((c, a))
    a, c = a[order], c[order]
    anchors, first = np.unique(a, return_index=True)
    offsets = np.concatenate([first, [len(a)]]).astype(np.int64)
    return Pairs(anchors.astype(np.int64), offsets, c.astype(np.int64), n)


def database_indices(
    xy: np.ndarray,
    spacing_m: float,
    traversals: np.ndarray | None = None,
    mode: Literal["path", "grid"] = "path",
) -> np.ndarray:
    """A sparse sample of mapping images for the retrieval database (seed 002, III-A).

    ``path``: walking each traversal in order, keep the first image of every ``spacing_m`` of
    travelled path (the cumulative distance crosses a multiple of ``spacing_m``), so every
    traversal is covered evenly whatever its speed. ``grid``: one image per ``spacing_m``
    square of world XY, the one nearest the square's centre, so the database holds each spot
    once however often it was driven. ``spacing_m = 0`` keeps every image.

    Args:
        xy: float ``[N x 2]`` positions [m], in acquisition order.
        spacing_m: sampling distance [m] (>= 0).
        traversals: int ``[N]`` traversal ids (path mode restarts at each change), or None.
    Returns:
        int64 ``[M]`` sorted indices into ``xy``.
    """
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    n = len(xy)
    if spacing_m < 0:
        raise ValueError(f"spacing_m must be >= 0, got {spacing_m}")
    if spacing_m == 0 or n == 0:
        return np.arange(n, dtype=np.int64)
    if mode == "grid":
        cells = np.floor(xy / spacing_m).astype(np.int64)
        off_centre = np.linalg.norm(xy - (cells + 0.5) * spacing_m, axis=1)
        order = np.lexsort((np.arange(n), off_centre, cells[:, 1], cells[:, 0]))
        sorted_cells = cells[order]
        first = np.ones(n, dtype=bool)
        first[1:] = np.any(sorted_cells[1:] != sorted_cells[:-1], axis=1)
        return np.sort(order[first]).astype(np.int64)
    if mode != "path":
        raise ValueError(f"unknown database mode {mode!r}; use path or grid")
    if traversals is None:
        starts = np.zeros(n, dtype=bool)
    else:
        traversals = np.asarray(traversals)
        if traversals.shape != (n,):
            raise ValueError(f"traversals must be [N] = [{n}], got {traversals.shape}")
        starts = np.concatenate([[False], traversals[1:] != traversals[:-1]])
    starts[0] = True
    step = np.concatenate([[0.0], np.linalg.norm(np.diff(xy, axis=0), axis=1)])
    step[starts] = 0.0
    travelled = np.cumsum(step)
    segment = np.cumsum(starts) - 1
    travelled -= travelled[np.flatnonzero(starts)][segment]  # restart at each traversal
    bins = np.floor(travelled / spacing_m).astype(np.int64)
    keep = starts.copy()
    keep[1:] |= bins[1:] != bins[:-1]
    return np.flatnonzero(keep).astype(np.int64)
