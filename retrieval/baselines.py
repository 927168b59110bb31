"""Non-learned retrieval baselines, evaluated by the same recall code as the learned descriptor.

* **Scan Context** (Kim & Kim 2018, the C++ reference's two stages): ring keys of the map
  scans in an L2 index (the reference's kd-tree), the ``candidates`` nearest ring keys
  (``NUM_CANDIDATES_FROM_TREE = 10``), then the column-shift-searched Scan Context distance;
  the best candidate is the answer. For recall@N with N above ``candidates``, the top
  ``max(candidates, N)`` ring-key neighbours are re-ranked by Scan Context distance (recall@1
  is exactly the reference's answer). The reference's exclusion of the 50 most recent scans
  (it detects loops in one session) is the recall protocol's exclusion window here.
* **Raw BEV**: the stack images area-downsampled (default 32 x 32), flattened, L1 search in
  the same :class:`DescriptorIndex`: what the learned descriptor must beat to be worth it.
  It is an ``embed`` like G's, so a :class:`RetrievalLocalizer` built on it is also a
  (weak) localizer for the diagnosis.

Every method becomes a :data:`Ranker`: query item positions (into the query stack) ->
ranked database positions ``[B, n]``; :func:`rank_all` runs one over all queries.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from retrieval.index import DescriptorIndex, IndexConfig, build_index
from retrieval.index_map import embed_stack_images
from retrieval.localizer import Embed, RetrievalLocalizer
from toolkit.core.config import param
from toolkit.core.errors import DatasetError
from toolkit.datasets.scan import Session
from toolkit.image.places import PlaceTable
from toolkit.image.scancontext import ScanContextConfig, distance_batch, ring_key, scan_context
from toolkit.image.stacks import ImageStack, level_points

log = logging.getLogger(__name__)

#: query item positions ``[B]`` -> ranked database positions int64 ``[B, n]`` (-1 = none).
Ranker = Callable[[np.ndarray], np.ndarray]
#: images ``[B, C, H, W]``, n -> ``(distances [B, n], database positions [B, n])``.
Neighbours = Callable[[torch.Tensor, int], tuple[np.ndarray, np.ndarray]]


def rank_all(
    ranker: Ranker, items: np.ndarray, batch_size: int = 64, progress: bool = False
) -> np.ndarray:
    """``ranker`` over all query ``items`` ``[Q]`` in batches -> int64 ``[Q, n]``."""
    from tqdm.auto import tqdm

    items = np.asarray(items, dtype=np.int64)
    out = [
        ranker(items[s : s + batch_size])
        for s in tqdm(range(0, len(items), batch_size), desc="rank", disable=not progress)
    ]
    if not out:
        raise DatasetError("no query items to rank")
    return np.concatenate(out).astype(np.int64)


def image_ranker(neighbours: Neighbours, stack: ImageStack, n: int) -> Ranker:
    """A :data:`Ranker` over ``stack`` images for any image-based method.

    ``neighbours`` is :meth:`RetrievalLocalizer.neighbours` (the learned descriptor, or the
    raw-BEV one of :func:`raw_bev_localizer`), or any function of the same form.
    """

    def rank(items: np.ndarray) -> np.ndarray:
        images = torch.from_numpy(stack.float_images(np.asarray(items)))
        return neighbours(images, n)[1]

    return rank


@dataclass(frozen=True)
class RawBEVConfig:
    size: int = param(32, "images are area-downsampled to size x size pixels, then flattened")

    def __post_init__(self) -> None:
        if self.size < 1:
            raise ValueError(f"size must be >= 1, got {self.size}")


def raw_bev_embed(size: int = 32) -> Embed:
    """``embed``: images ``[B, C, H, W]`` -> float32 ``[B, C * size * size]``.

    Area downsampling (the mean over each output pixel's footprint; ``adaptive_avg_pool2d``,
    exact block means when ``size`` divides ``H`` and ``W``) keeps every occupied cell's
    contribution, where nearest-neighbour subsampling would drop most of a sparse BEV image.
    """

    def embed(images: torch.Tensor) -> torch.Tensor:
        return F.adaptive_avg_pool2d(images.float(), size).flatten(1)

    return embed


def build_raw_bev_index(
    stack: ImageStack,
    indices: np.ndarray,
    config: RawBEVConfig | None = None,
    index_config: IndexConfig | None = None,
    *,
    batch_size: int = 256,
) -> DescriptorIndex:
    """Index the downsampled images ``indices`` of ``stack`` (default: exact L1, seed 002's)."""
    config = config or RawBEVConfig()
    indices = np.asarray(indices, dtype=np.int64)
    z = embed_stack_images(raw_bev_embed(config.size), stack, indices, batch_size=batch_size)
    return build_index(
        z,
        stack.poses[indices],
        stack.places[indices],
        index_config or IndexConfig(kind="flat"),
        session=stack.session,
        image_index=indices,
        stamps=stack.stamps[indices],
        traversals=stack.traversals[indices],
        header={"descriptor": {"raw_bev": {"size": config.size}}},
    )


def raw_bev_localizer(
    stack: ImageStack,
    indices: np.ndarray,
    place_table: PlaceTable,
    config: RawBEVConfig | None = None,
    **kwargs: Any,
) -> RetrievalLocalizer:
    """The raw-BEV baseline as a localizer over ``stack`` images ``indices`` (the database).

    ``kwargs`` go to :class:`RetrievalLocalizer` (k, temperature, margin, batch_size).
    """
    config = config or RawBEVConfig()
    index = build_raw_bev_index(stack, indices, config)
    return RetrievalLocalizer(raw_bev_embed(config.size), index, place_table, stack.shape, **kwargs)


def stack_clouds(
    session: Session, stack: ImageStack, items: Sequence[int] | np.ndarray, level: bool = True
) -> Iterator[np.ndarray]:
    """Point clouds float32 ``[N, 4]`` (sensor frame) of stack images ``items``.

    The stack's ``scan_index`` names each image's scan in ``session``. ``level``: rotate by the
    pose's roll and pitch first, as the BEV images were (heights above ground, not along a
    tilted sensor axis).
    """
    if session.name != stack.session:
        raise DatasetError(f"session {session.name} is not the source of stack {stack.path}")
    for i in np.asarray(items, dtype=np.int64):
        scan = session.read(int(stack.scan_index[i]), labels=False)
        yield level_points(scan.points, scan.pose) if level else scan.points


class ScanContextDatabase:
    """Scan Contexts + ring keys of ``D`` map scans, searched in the reference's two stages.

    Args:
        descriptors: float32 ``[D, rings, sectors]``.
        poses: float64 ``[D, 4, 4]``; the other per-item arrays are as in DescriptorIndex.
        config: Scan Context layout and yaw search.
        candidates: ring-key neighbours re-ranked by Scan Context distance (C++: 10).
    """

    def __init__(
        self,
        descriptors: np.ndarray,
        poses: np.ndarray,
        config: ScanContextConfig | None = None,
        *,
        places: np.ndarray | None = None,
        candidates: int = 10,
    ) -> None:
        self.config = config or ScanContextConfig()
        self.descriptors = np.asarray(descriptors, dtype=np.float32)
        shape = (self.config.rings, self.config.sectors)
        if self.descriptors.ndim != 3 or self.descriptors.shape[1:] != shape:
            raise ValueError(
                f"descriptors must be [D, {shape[0]}, {shape[1]}], got {self.descriptors.shape}"
            )
        if candidates < 1:
            raise ValueError(f"candidates must be >= 1, got {candidates}")
        self.candidates = candidates
        n = len(self.descriptors)
        keys = ring_key(self.descriptors, self.config)
        self.ring_keys = build_index(
            keys,
            poses,
            np.full(n, -1) if places is None else places,
            IndexConfig(metric="l2", kind="flat"),
        )

    def __len__(self) -> int:
        return len(self.descriptors)

    @property
    def xy(self) -> np.ndarray:
        return self.ring_keys.xy

    @classmethod
    def from_clouds(
        cls,
        clouds: Sequence[np.ndarray] | Iterator[np.ndarray],
        poses: np.ndarray,
        config: ScanContextConfig | None = None,
        **kwargs: object,
    ) -> ScanContextDatabase:
        """From point clouds ``[N, 3|4]`` (sensor frame), one per pose."""
        config = config or ScanContextConfig()
        descs = [scan_context(c, config) for c in clouds]
        if not descs:
            raise DatasetError("no clouds to build a Scan Context database from")
        return cls(np.stack(descs), poses, config, **kwargs)  # type: ignore[arg-type]

    @classmethod
    def from_stack(
        cls,
        session: Session,
        stack: ImageStack,
        indices: np.ndarray,
        config: ScanContextConfig | None = None,
        candidates: int = 10,
    ) -> ScanContextDatabase:
        """The map scans behind stack images ``indices`` (database position i = indices[i])."""
        indices = np.asarray(indices, dtype=np.int64)
        clouds = stack_clouds(session, stack, indices)
        return cls.from_clouds(
            clouds,
            stack.poses[indices],
            config,
            places=stack.places[indices],
            candidates=candidates,
        )

    def search(self, descriptors: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Top-``n`` database scans of each query Scan Context ``[B, rings, sectors]``.

        Returns:
            ``(Scan Context distances float64 [B, n], database positions int64 [B, n])``,
            best first; slots beyond the database hold ``inf`` / ``-1``.
        """
        q = np.asarray(descriptors, dtype=np.float32)
        if q.ndim != 3 or q.shape[1:] != self.descriptors.shape[1:]:
            raise ValueError(
                f"queries must be [B, {self.config.rings}, {self.config.sectors}], got {q.shape}"
            )
        k = max(self.candidates, n)
        _, cands = self.ring_keys.search(ring_key(q, self.config), k)  # stage 1, batched
        dist = np.full((len(q), n), np.inf)
        idx = np.full((len(q), n), -1, dtype=np.int64)
        for b in range(len(q)):  # stage 2: one vectorised call per query over its candidates
            c = cands[b][cands[b] >= 0]
            d, _ = distance_batch(q[b], self.descriptors[c], self.config)
            order = np.argsort(d, kind="stable")[:n]  # ties keep the ring-key order
            dist[b, : len(order)] = d[order]
            idx[b, : len(order)] = c[order]
        return dist, idx


def scan_context_ranker(
    database: ScanContextDatabase, session: Session, stack: ImageStack, n: int
) -> Ranker:
    """A :data:`Ranker` over ``stack`` items whose clouds come from ``session``."""

    def rank(items: np.ndarray) -> np.ndarray:
        descs = np.stack(
            [scan_context(c, database.config) for c in stack_clouds(session, stack, items)]
        )
        return database.search(descs, n)[1]

    return rank
