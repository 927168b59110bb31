"""Localization on the evaluation half, per image, so updates compare by paired bootstrap.

The classifier succeeds on an image when its top-1 place is the true place; the retrieval
localizer when its coarse pose (the top-1 database item's) lies within ``radius_m`` of the
true position (R@1 at 5 m by default; every evaluation image counts in the denominator,
with or without a database item that close). Gains between two updates are read from the
same images: :func:`toolkit.score.bootstrap.mean_difference` resamples images, not runs.
"""

from __future__ import annotations

import numpy as np
import torch

from diagnosis.localizer.protocol import Localizer, place_columns
from retrieval.index import DescriptorIndex
from retrieval.localizer import RetrievalLocalizer
from toolkit.image.stacks import ImageStack, float_batches


def metric_name(localizer: Localizer, radius_m: float = 5.0) -> str:
    return f"R@1 {radius_m:g} m" if isinstance(localizer, RetrievalLocalizer) else "top-1"


def retrieval_hits(
    index: DescriptorIndex, descriptors: np.ndarray, xy: np.ndarray, radius_m: float = 5.0
) -> np.ndarray:
    """bool ``[Q]``: the top-1 item of ``index`` for descriptors ``[Q, dim]`` is within
    ``radius_m`` of the true positions ``xy`` ``[Q, 2]``."""
    _, idx = index.search(descriptors, 1)
    top = idx[:, 0]
    gap = np.linalg.norm(index.xy[top.clip(0)] - np.asarray(xy)[:, :2], axis=1)
    return (top >= 0) & (gap <= radius_m)


def localized(
    localizer: Localizer,
    stack: ImageStack,
    indices: np.ndarray,
    radius_m: float = 5.0,
    batch_size: int = 256,
) -> np.ndarray:
    """bool ``[E]``: which stack images ``indices`` the localizer localizes (module doc)."""
    out = []
    for chunk, batch in float_batches(stack, indices, batch_size):
        images = torch.from_numpy(batch)
        if isinstance(localizer, RetrievalLocalizer):
            z = localizer.descriptors(images)
            out.append(retrieval_hits(localizer.index, z, stack.xy[chunk], radius_m))
        else:
            columns = place_columns(localizer.places, stack.places[chunk])
            out.append((localizer.predict(images).argmax(1) == columns).numpy())
    return np.concatenate(out) if out else np.zeros(0, dtype=bool)
