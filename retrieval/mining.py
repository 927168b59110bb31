"""Hard-negative mining from a feature cache of the training images, refreshed every epoch.

BEVPlace++ (zjuluolun/BEVPlace2) mines, for every query, the 10 hardest negatives (farther
than 7 m) from a cache of the current network's features rebuilt at each epoch, and trains a
triplet loss on them. Here the same mined negatives decide the *batches*: an anchor's batch
holds its hardest negatives (each with its own candidate match), so the contrastive loss over
the batch (:func:`retrieval.losses.contrastive_loss`, several negatives per anchor, the worst
weighted most by the temperature) sees the places the descriptor confuses instead of random
ones, at no extra forward pass per step. The cache is one forward pass over the training
anchors per epoch (no augmentation).

:func:`hardest_negatives` ranks the negatives; :func:`mined_order` turns them into one epoch's
order of anchors (cut into global batches by the trainer), deterministic from a generator, so
every ``torchrun`` rank builds the same batches.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from toolkit.core.config import check_fields, param


@dataclass(frozen=True)
class MiningConfig:
    hard_negatives: int = param(
        0,
        "hardest negatives per anchor put in its batch, mined from a feature cache refreshed "
        "every epoch (BEVPlace++: 10); 0 = random batches",
        ">= 0",
    )
    negative_radius_m: float = param(
        7.0, "mined negatives lie farther than this [m] from the anchor (BEVPlace++: 7 m)", "> 0"
    )

    def __post_init__(self) -> None:
        check_fields(self)
        if self.hard_negatives < 0 or not self.negative_radius_m > 0:
            raise ValueError("hard_negatives must be >= 0 and negative_radius_m > 0")

    @property
    def active(self) -> bool:
        return self.hard_negatives > 0


def hardest_negatives(
    z: np.ndarray, xy: np.ndarray, k: int, radius_m: float, chunk: int = 2048
) -> np.ndarray:
    """For each item, the ``k`` items nearest in descriptor space among those farther than
    ``radius_m`` in the world.

    Args:
        z: float ``[M, D]`` descriptors (unit norm: nearest = largest cosine).
        xy: float ``[M, 2]`` positions [m].
    Returns:
        int64 ``[M, k]`` item positions, hardest first; -1 where fewer than ``k`` qualify.
    """
    z_t = torch.as_tensor(np.asarray(z, dtype=np.float32))
    xy_t = torch.as_tensor(np.asarray(xy, dtype=np.float64))
    m = len(z_t)
    if xy_t.shape != (m, 2) or z_t.ndim != 2:
        raise ValueError(
            f"z [M, D] and xy [M, 2] disagree: {tuple(z_t.shape)}, {tuple(xy_t.shape)}"
        )
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    out = np.full((m, k), -1, dtype=np.int64)
    kk = min(k, m)
    for s in range(0, m, chunk):
        sim = z_t[s : s + chunk] @ z_t.T  # [c, M]
        near = torch.cdist(xy_t[s : s + chunk], xy_t) <= radius_m  # itself included
        sim = sim.masked_fill(near, -torch.inf)
        val, idx = sim.topk(kk, dim=1)
        out[s : s + chunk, :kk] = torch.where(torch.isinf(val), -1, idx).numpy()
    return out


def mined_order(hard: np.ndarray, generator: torch.Generator) -> np.ndarray:
    """One epoch's order of the ``M`` anchors: each (in random order) followed by its hardest
    negatives not placed yet.

    Args:
        hard: int64 ``[M, k]`` from :func:`hardest_negatives` (-1 = none).
    Returns:
        int64 ``[M]``, a permutation of ``0..M-1``; cut it into consecutive batches.
    """
    m = len(hard)
    placed = np.zeros(m, dtype=bool)
    order: list[int] = []
    for a in torch.randperm(m, generator=generator).tolist():
        if placed[a]:
            continue
        placed[a] = True
        order.append(a)
        for h in hard[a]:
            if h >= 0 and not placed[h]:
                placed[h] = True
                order.append(int(h))
    return np.asarray(order, dtype=np.int64)
