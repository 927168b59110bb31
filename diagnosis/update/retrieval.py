"""Updating the retrieval localizer: the selected new images join its database.

For retrieval the database *is* the map (:mod:`diagnosis.localizer.maps`), so re-surveying a place
means embedding the new images taken there and adding them, with their poses and places, to
the faiss database; the descriptor itself is not retrained. With ``drop_stale`` the map's
own items within ``drop_radius_m`` of a re-surveyed image go (they describe the place as it
was). The index keeps its calibrated temperature, ``k`` and margin.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from retrieval.index import DescriptorIndex, build_index
from retrieval.index_map import embed_stack_images
from retrieval.localizer import RetrievalLocalizer
from toolkit.core.config import check_fields, param
from toolkit.image.stacks import ImageStack


@dataclass(frozen=True)
class IndexUpdateConfig:
    drop_stale: bool = param(False, "remove map items near a re-surveyed image")
    drop_radius_m: float = param(
        5.0, "drop_stale: map items this close to a new image go [m]", "> 0"
    )

    def __post_init__(self) -> None:
        check_fields(self)


def updated_index(
    index: DescriptorIndex,
    descriptors: np.ndarray,
    stack: ImageStack,
    selected: np.ndarray,
    config: IndexUpdateConfig | None = None,
    *,
    vectors: np.ndarray | None = None,
    record: Mapping[str, Any] | None = None,
) -> DescriptorIndex:
    """``index`` plus the new images ``selected`` of ``stack`` (descriptors ``[S, dim]``).

    Args:
        vectors: the index's own descriptors if already read (:meth:`DescriptorIndex.vectors`).
        record: more of the header's ``update`` record (what the map was made from).
    """
    config = config or IndexUpdateConfig()
    selected = np.asarray(selected, dtype=np.int64)
    if len(descriptors) != len(selected):
        raise ValueError(f"{len(descriptors)} descriptors for {len(selected)} selected images")
    old = index.vectors() if vectors is None else vectors
    keep = np.ones(len(index), dtype=bool)
    if config.drop_stale and len(selected):
        gap = np.linalg.norm(index.xy[:, None, :] - stack.xy[selected][None, :, :], axis=2)
        keep = gap.min(axis=1) > config.drop_radius_m
    sessions = np.concatenate([index.item_sessions[keep], np.full(len(selected), stack.session)])
    grown = build_index(
        np.concatenate([old[keep], descriptors]),
        np.concatenate([index.poses[keep], stack.poses[selected]]),
        np.concatenate([index.places[keep], stack.places[selected]]),
        index.config,
        session=[str(s) for s in sessions],
        image_index=np.concatenate([index.image_index[keep], selected]),
        stamps=np.concatenate([index.stamps[keep], stack.stamps[selected]]),
        traversals=np.concatenate([index.traversals[keep], stack.traversals[selected]]),
        header={
            **index.header,
            "update": {
                "new_session": stack.session,
                "added": len(selected),
                "dropped": int((~keep).sum()),
                **(record or {}),
            },
        },
    )
    return grown


def update_retrieval(
    localizer: RetrievalLocalizer,
    stack: ImageStack,
    selected: np.ndarray,
    out: str | Path | None = None,
    config: IndexUpdateConfig | None = None,
    *,
    vectors: np.ndarray | None = None,
    descriptors: np.ndarray | None = None,
    record: Mapping[str, Any] | None = None,
) -> RetrievalLocalizer:
    """The retrieval localizer over the updated database (saved to ``out`` when given).

    Args:
        descriptors: ``[N, dim]`` of every image of ``stack`` if already embedded (the
            experiment embeds the update half once for all selections).
        record: more of the header's ``update`` record (:func:`updated_index`).
    """
    selected = np.asarray(selected, dtype=np.int64)
    z = (
        descriptors[selected]
        if descriptors is not None
        else embed_stack_images(localizer.embed, stack, selected, batch_size=localizer.batch_size)
    )
    index = updated_index(
        localizer.index, z, stack, selected, config, vectors=vectors, record=record
    )
    if out is not None:
        index.save(out)
    return RetrievalLocalizer(
        localizer.embed,
        index,
        localizer.place_table,
        localizer.input_shape,
        k=localizer.k,
        temperature=localizer.temperature,
        margin=localizer.margin,
        batch_size=localizer.batch_size,
    )
