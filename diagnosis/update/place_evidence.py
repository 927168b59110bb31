"""The diagnosis, per place, of where a map is stale for a new season.

Three kinds of evidence, each gathered on the new season's *update half* only (the
evaluation half is never looked at; :mod:`diagnosis.update.halves`):

* **failure**: the localizer's own error on each update image, averaged per place. For any
  localizer: the probability it puts on wrong places, ``1 - p(true place)`` (so a place's
  mean is its expected top-1 error); for the retrieval localizer also 1 where its coarse pose
  (the top-1 neighbour's) misses the true position by more than ``radius_m``.
* **multimap**: seed 001's mutual diagnosis (:func:`diagnosis.change.multimap.mutual_diagnosis`):
  the rate at which this map fails at a place where the other maps' localizers succeed.
* **change**: the mass of the WFM / DSL change maps (:class:`diagnosis.change.detect.Detection`) of
  the update images at a place, min-max scaled over places to ``[0, 1]``.

Failures are the most direct evidence that updating a place will pay (they are what the
update fixes), so they weigh most by default; the others break ties and flag places where
the localizer is still right but the map has drifted.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from diagnosis.change.detect import Detection
from diagnosis.change.multimap import mutual_diagnosis
from diagnosis.localizer.protocol import Localizer, place_columns
from retrieval.localizer import RetrievalLocalizer
from toolkit.core.config import param
from toolkit.image.stacks import ImageStack, float_batches


@dataclass(frozen=True)
class EvidenceConfig:
    failure_weight: float = param(1.0, "weight of the localizer's own error rate per place")
    multimap_weight: float = param(0.5, "weight of the multi-map inconsistency per place")
    change_weight: float = param(0.25, "weight of the change maps' mass per place (scaled)")
    radius_m: float = param(5.0, "retrieval: a coarse pose further off than this is a failure")
    batch_size: int = param(128, "images per localizer call")

    def __post_init__(self) -> None:
        weights = (self.failure_weight, self.multimap_weight, self.change_weight)
        if min(weights) < 0 or max(weights) == 0:
            raise ValueError("evidence weights must be >= 0 and not all 0")
        if not self.radius_m > 0 or self.batch_size < 1:
            raise ValueError("radius_m must be positive and batch_size >= 1")


@dataclass
class PlaceEvidence:
    """Evidence per place of the update half.

    Attributes:
        places: int64 ``[P]`` place ids that have update images (ascending).
        counts: int64 ``[P]`` update images per place.
        failure, multimap, change: float64 ``[P]`` in ``[0, 1]`` (0 where a kind is absent).
        image_ids: int64 ``[U]`` the update images (stack indices); image_places ``[U]``.
        image_failure: float64 ``[U]`` the localizer's own error on each of them.
        sources: which kinds of evidence were available.
    """

    places: np.ndarray
    counts: np.ndarray
    failure: np.ndarray
    multimap: np.ndarray
    change: np.ndarray
    image_ids: np.ndarray
    image_places: np.ndarray
    image_failure: np.ndarray
    sources: tuple[str, ...]
    image_xy: np.ndarray | None = None  # float64 [U, 2] world positions of the update images

    def scores(self, config: EvidenceConfig) -> np.ndarray:
        """float64 ``[P]``: the weighted sum of the three kinds of evidence."""
        return (
            config.failure_weight * self.failure
            + config.multimap_weight * self.multimap
            + config.change_weight * self.change
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "places": self.places.tolist(),
            "counts": self.counts.tolist(),
            "failure": self.failure.tolist(),
            "multimap": self.multimap.tolist(),
            "change": self.change.tolist(),
            "sources": list(self.sources),
        }


def image_failures(
    localizer: Localizer,
    stack: ImageStack,
    indices: np.ndarray,
    radius_m: float = 5.0,
    batch_size: int = 128,
) -> np.ndarray:
    """float64 ``[N]``: the localizer's own error on stack images ``indices`` (module doc)."""
    out = []
    for chunk, batch in float_batches(stack, indices, batch_size):
        images = torch.from_numpy(batch)
        columns = place_columns(localizer.places, stack.places[chunk])
        pdv = localizer.predict(images).double().cpu()
        err = 1.0 - pdv.gather(1, columns[:, None])[:, 0].numpy()
        if isinstance(localizer, RetrievalLocalizer):
            pose = localizer.coarse_pose(images)
            miss = np.linalg.norm(pose[:, :2, 3] - stack.xy[chunk], axis=1)
            err = np.where(~(miss <= radius_m), 1.0, err)  # NaN pose (no neighbour): a miss
        out.append(np.clip(err, 0.0, 1.0))
    return np.concatenate(out) if out else np.zeros(0)


def _per_place(values: np.ndarray, inverse: np.ndarray, n: int) -> np.ndarray:
    sums = np.bincount(inverse, weights=values, minlength=n)
    counts = np.bincount(inverse, minlength=n)
    return np.divide(sums, counts, out=np.zeros(n), where=counts > 0)


def _multimap(
    localizer: Localizer,
    others: Mapping[str, Localizer],
    stack: ImageStack,
    ids: np.ndarray,
    places: np.ndarray,
) -> np.ndarray:
    name = "\0map"  # cannot clash with a session name
    images = torch.from_numpy(stack.float_images(ids))
    result = mutual_diagnosis({name: localizer, **others}, images, stack.places[ids])
    rate = dict(zip(result.places.tolist(), result.inconsistency[:, 0].tolist()))
    return np.array([rate.get(int(p), 0.0) for p in places])


def _change(
    detection: Detection, ids: np.ndarray, places: np.ndarray, image_places: np.ndarray
) -> np.ndarray | None:
    keep = np.isin(detection.image_ids, ids)  # images of the evaluation half never count
    if not keep.any():
        return None
    mass = detection.maps[keep].reshape(int(keep.sum()), -1).mean(axis=1).astype(np.float64)
    where = np.searchsorted(ids, detection.image_ids[keep])
    inverse = np.searchsorted(places, image_places[where])
    seen = np.bincount(inverse, minlength=len(places)) > 0
    per = _per_place(mass, inverse, len(places))
    lo, hi = per[seen].min(), per[seen].max()
    scaled = (per - lo) / (hi - lo) if hi > lo else np.zeros(len(places))
    return np.where(seen, scaled, 0.0)


def place_evidence(
    localizer: Localizer,
    stack: ImageStack,
    update: np.ndarray,
    config: EvidenceConfig | None = None,
    *,
    others: Mapping[str, Localizer] | None = None,
    detection: Detection | None = None,
) -> PlaceEvidence:
    """The three kinds of evidence per place of the update images ``update`` (module doc).

    Args:
        localizer: the map's localizer (the one to update).
        stack: the new session's image stack.
        update: int ``[U]`` the update half (:attr:`Halves.update`).
        others: localizers of other maps (multi-map evidence; needs at least one).
        detection: change maps of new-session images (only its update-half images count).
    """
    config = config or EvidenceConfig()
    ids = np.sort(np.asarray(update, dtype=np.int64))
    image_places = stack.places[ids]
    places, inverse, counts = np.unique(image_places, return_inverse=True, return_counts=True)
    failure_i = image_failures(localizer, stack, ids, config.radius_m, config.batch_size)
    zeros = np.zeros(len(places))
    sources = ["failure"]
    multimap = zeros
    if others:
        multimap = _multimap(localizer, others, stack, ids, places)
        sources.append("multimap")
    change = _change(detection, ids, places, image_places) if detection is not None else None
    if change is not None:
        sources.append("change")
    return PlaceEvidence(
        places=places,
        counts=counts,
        failure=_per_place(failure_i, inverse, len(places)),
        multimap=multimap,
        change=zeros if change is None else change,
        image_ids=ids,
        image_places=image_places,
        image_failure=failure_i,
        sources=tuple(sources),
        image_xy=stack.xy[ids],
    )
