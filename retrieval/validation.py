"""How a training run validates its descriptor: recall@1 of L1 nearest-neighbour retrieval.

:func:`validate` (what :meth:`retrieval.train.DescriptorTraining.validate` runs after every
epoch) chooses the checkpoint on it (seed 002 IV-C: recall@1 at 5 m) over the map season's
validation split only; the protocol is :func:`retrieval.evaluate.recall_at_n`'s. With
``monitor_every`` it also logs, for information only and never for selection, recall@1 of
every k-th image of the map season's held-out traversal and of each query season against the
same database (the learning curves of the demo's report).
"""

from __future__ import annotations

import logging

import numpy as np
import torch

from retrieval.descriptor import Descriptor
from retrieval.embed import embed_stack
from retrieval.evaluate import Exclusion, recall_at_n
from retrieval.train_config import DescriptorTrainConfig
from retrieval.training_data import DescriptorData
from toolkit.core.errors import DatasetError

log = logging.getLogger(__name__)

SELECT_METRIC = "val_recall1"


def recall_at_1(
    query_z: np.ndarray,
    query_xy: np.ndarray,
    db_z: np.ndarray,
    db_xy: np.ndarray,
    radius_m: float,
    query_groups: np.ndarray | None = None,
    db_groups: np.ndarray | None = None,
    chunk: int = 1024,
) -> tuple[float, int]:
    """Recall@1 of L1 nearest-neighbour retrieval (seed 002 IV-A: L1 distance).

    Protocol (:func:`retrieval.evaluate.recall_at_n`): a query is right when its nearest
    database descriptor was taken within ``radius_m`` of it; queries with no database image
    within ``radius_m`` are left out of the denominator; with groups (e.g. traversals),
    database images of the query's own group are left out entirely. Returns
    ``(recall, counted queries)``.

    Args:
        query_z, db_z: float ``[Q x D]``, ``[N x D]`` descriptors.
        query_xy, db_xy: float ``[Q x 2]``, ``[N x 2]`` positions [m].
        query_groups, db_groups: int ``[Q]``, ``[N]`` or None (no exclusion).
    """
    if len(db_z) == 0:
        raise DatasetError("recall@1: the database is empty")
    if (query_groups is None) != (db_groups is None):
        raise ValueError("give both query_groups and db_groups, or neither")
    exclusion = Exclusion()
    if query_groups is not None and db_groups is not None:
        exclusion = Exclusion.same_traversal(query_groups, db_groups)
    qz, dz = torch.from_numpy(np.asarray(query_z)), torch.from_numpy(np.asarray(db_z))
    nearest = []
    for s in range(0, len(qz), chunk):
        d = torch.cdist(qz[s : s + chunk], dz, p=1)
        rows = np.arange(s, s + len(d))
        items = np.broadcast_to(np.arange(len(dz)), d.shape)
        d = d.masked_fill(torch.from_numpy(exclusion.excluded(rows, items)), torch.inf)
        best = d.argmin(dim=1)
        nearest.append(torch.where(torch.isinf(d.min(dim=1).values), -1, best).numpy())
    retrieved = np.concatenate(nearest or [np.zeros(0, dtype=np.int64)])[:, None]
    result = recall_at_n(
        query_xy, retrieved, db_xy, radii_m=(radius_m,), n_max=1, exclusion=exclusion
    )
    counted = result.protocol.queries - result.protocol.without_positive[0]
    return (result.at(radius_m, 1) if counted else 0.0), counted


def validate(
    g: Descriptor, data: DescriptorData, config: DescriptorTrainConfig, device: torch.device
) -> dict[str, float]:
    """Recall@1 at ``val_radius_m`` of the validation images against the training images of
    the *other* traversals (``val_other_traversals``), plus the monitor's ``r1 <set>``.

    Why other traversals: a validation image's own traversal holds its neighbours 2 m
    away, which any descriptor retrieves (on the tiny world recall saturated at 20 of 21
    after two epochs and stopped telling checkpoints apart), while the held-out traversal
    and the query seasons are always another drive. Every rank computes it (same
    weights, same answer), so all ranks agree on ``best``.
    """
    stack, val, db = data.stack, data.splits.val, data.database
    xy = np.asarray(stack.xy, dtype=np.float64)
    kw = {"batch_size": config.embed_batch_size, "device": device}
    zq = embed_stack(g, stack, val, **kw)  # type: ignore[arg-type]
    zd = embed_stack(g, stack, db, **kw)  # type: ignore[arg-type]
    groups = (
        (stack.traversals[val], stack.traversals[db])
        if config.val_other_traversals
        else (None, None)
    )
    recall, counted = recall_at_1(zq, xy[val], zd, xy[db], config.val_radius_m, *groups)
    if counted == 0:
        log.warning(
            "validation: no validation image has a database image within %.1f m",
            config.val_radius_m,
        )
    out = {SELECT_METRIC: recall, "val_queries": float(counted)}
    for name, (query_stack, items) in data.monitor.items():
        zm = embed_stack(g, query_stack, items, **kw)  # type: ignore[arg-type]
        r, _ = recall_at_1(zm, query_stack.xy[items], zd, xy[db], config.val_radius_m)
        out[f"r1 {name}"] = r
    return out
