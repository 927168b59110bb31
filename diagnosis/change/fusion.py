"""Per-pixel fusion of masked-query answers into a change map.

Every query speaks about the pixels of its *evidence region* (the window in ``keep`` mode,
its complement in ``erase`` mode). A pixel's change score fuses the queries that cover it:

* ``rank`` evidence, ``mean`` fusion (seed 000's averaged inverse rank):
  ``r_bar = 1 / mean_i(1 / r_i)``; ``sum`` fusion (seed 001): ``r_bar = 1 / sum_i(1 / r_i)``.
  A high ``r_bar`` means the localizer fails there: change.
* ``continuous`` evidence (this project's option): ``-log p(ground-truth place)`` fused by the
  mean. Ranks tie at 1 for most successful queries and discard how close a query came to
  failing; the probability keeps it.

Entropy policies (``E`` = PDV entropy, threshold 1.0 nat in both seeds):

* ``ignore`` (seed 000): queries with confidence ``1/E < 1`` (``E > 1``) are left out.
* ``bonus`` (seed 001 II-D): a high-entropy query counts as failure evidence. The paper writes
  ``s_i -> s_i + 1`` with ``s_i = 1/r_i``, which would *lower* the fused rank and contradict
  its own statement that high entropy signals change; we apply the step to the rank
  (``r_i -> r_i + 1``; ``+1`` nat for continuous evidence), which does what the text says.
* ``none``: entropy is not used.

Sums over windows use 2-D difference arrays (one scatter per window corner, then two cumulative
sums), so fusing ``M`` windows costs ``O(M + H W)`` per image, not ``O(M H W)``.
Pixels no query covers get the *prior*: the score of a query that localized perfectly
(``r_bar = 1`` / ``-log p = 0``) — no evidence of change.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch

from diagnosis.evidence.engine import QueryResults
from toolkit.core.config import check_fields, param
from toolkit.image.masks import MaskMode, check_mode


@dataclass(frozen=True)
class FusionConfig:
    evidence: Literal["rank", "continuous"] = param(
        "continuous", "per-query evidence: rank of the true place, or -log p(true place)"
    )
    rank_fusion: Literal["mean", "sum"] = param(
        "mean", "rank evidence: 1/mean(1/r) (seed 000) or 1/sum(1/r) (seed 001)"
    )
    entropy_policy: Literal["bonus", "ignore", "none"] = param(
        "bonus", "high-entropy queries: count as failure (seed 001), leave out (seed 000)"
    )
    entropy_threshold: float = param(1.0, "entropy [nats] above which a query is uncertain", ">= 0")

    def __post_init__(self) -> None:
        check_fields(self)


def query_values(
    results: QueryResults, config: FusionConfig, active: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-query failure value and fusion weight, both float32 ``[B, M]``.

    The value is what the query says about change (higher = more change): the effective rank
    (``rank`` evidence) or ``-log p`` (``continuous``), after the entropy policy; the weight is
    0 for queries the ``ignore`` policy leaves out and for queries not ``active`` (not made,
    in relevance feedback), else 1.
    """
    uncertain = results.entropy > config.entropy_threshold
    if config.evidence == "rank":
        value = results.ranks.float()
    else:
        value = -torch.log(results.target_prob.clamp_min(1e-12))
    weight = torch.ones_like(value)
    if config.entropy_policy == "bonus":
        value = value + uncertain.float()
    elif config.entropy_policy == "ignore":
        weight = (~uncertain).float()
    if active is not None:
        weight = weight * active.float()
    return value, weight


def window_sums(
    windows: torch.Tensor, amounts: torch.Tensor, height: int, width: int
) -> torch.Tensor:
    """``out[b] = sum_m amounts[b, m] * inside(windows[b, m])`` as float64 ``[B, H, W]``."""
    b, m, _ = windows.shape
    diff = torch.zeros(b, height + 1, width + 1, dtype=torch.float64)
    top, left, h, w = (windows[..., k].clamp(min=0) for k in range(4))
    bottom = (top + h).clamp(max=height)
    right = (left + w).clamp(max=width)
    batch = torch.arange(b)[:, None].expand(b, m)
    a = amounts.to(torch.float64)
    for rows, cols, sign in (
        (top, left, 1),
        (top, right, -1),
        (bottom, left, -1),
        (bottom, right, 1),
    ):
        diff.index_put_((batch, rows, cols), sign * a, accumulate=True)
    return diff.cumsum(1).cumsum(2)[:, :height, :width]


def coverage_sums(
    windows: torch.Tensor, amounts: torch.Tensor, mode: MaskMode, height: int, width: int
) -> torch.Tensor:
    """Like :func:`window_sums` over each query's evidence region (window or complement)."""
    inside = window_sums(windows, amounts, height, width)
    if check_mode(mode) == "keep":
        return inside
    return amounts.to(torch.float64).sum(1)[:, None, None] - inside


def mean_fusion(
    windows: torch.Tensor,
    values: torch.Tensor,
    weight: torch.Tensor,
    mode: MaskMode,
    height: int,
    width: int,
) -> torch.Tensor:
    """float32 ``[B, H, W]``: per pixel, the ``weight``-ed mean of the ``values [B, M]`` of the
    queries whose evidence region covers it; 0 (no evidence) where none does."""
    cover = coverage_sums(windows, weight, mode, height, width)
    total = coverage_sums(windows, weight * values, mode, height, width)
    covered = cover > 1e-9
    return torch.where(covered, total / cover.clamp_min(1e-12), torch.zeros_like(total)).float()


def region_means(maps: torch.Tensor, windows: torch.Tensor, mode: MaskMode) -> torch.Tensor:
    """float32 ``[B, M]``: the mean of each map ``[B, H, W]`` over each window's evidence
    region (windows ``[B, M, 4]``), from an integral image; 0 for an empty region."""
    b, h, w = maps.shape
    integral = torch.zeros(b, h + 1, w + 1, dtype=torch.float64)
    integral[:, 1:, 1:] = maps.to(torch.float64).cumsum(1).cumsum(2)
    top, left = windows[..., 0].clamp(0, h), windows[..., 1].clamp(0, w)
    bottom = (windows[..., 0] + windows[..., 2]).clamp(0, h)
    right = (windows[..., 1] + windows[..., 3]).clamp(0, w)
    rows = torch.arange(b)[:, None].expand_as(top)

    def at(r: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        return integral[rows, r, c]

    inside = at(bottom, right) - at(top, right) - at(bottom, left) + at(top, left)
    area = ((bottom - top) * (right - left)).to(torch.float64)
    if check_mode(mode) == "erase":
        inside = integral[:, h, w][:, None] - inside
        area = h * w - area
    return torch.where(area > 0, inside / area.clamp_min(1.0), torch.zeros_like(inside)).float()


def fuse(
    results: QueryResults,
    height: int,
    width: int,
    config: FusionConfig,
    active: torch.Tensor | None = None,
) -> torch.Tensor:
    """Change maps float32 ``[B, H, W]`` from ``B x M`` query results (higher = change).

    ``active`` (bool ``[B, M]``) marks the queries actually made; the others are ignored.
    """
    value, weight = query_values(results, config, active)
    if config.evidence == "continuous":
        return mean_fusion(results.windows, value, weight, results.mode, height, width)
    cover = coverage_sums(results.windows, weight, results.mode, height, width)
    covered = cover > 0.5  # weights are 0 or 1; robust to float round-off in the sums
    inverse = coverage_sums(results.windows, weight / value, results.mode, height, width)
    denom = cover if config.rank_fusion == "mean" else torch.ones_like(cover)
    fused = torch.where(covered, denom / inverse.clamp_min(1e-12), torch.ones_like(inverse))
    return fused.float()
