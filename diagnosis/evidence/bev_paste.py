"""Pasted changes: objects moved between map images, the truth a change objective learns from.

The map season alone holds no change, but it holds objects: connected occupied components of
a BEV image that are object-sized (a parked car, a bench, a bicycle; not a building's wall).
Moving one from another map image into this one makes an *added* object; deleting one of this
image's makes a *removed* one (Chamelion's recipe, url-kaist/chamelion, made on BEV images).
A pasted object hides what lies behind it from the sensor (the image centre), so its
*shadow* is cleared as a real scan would show it; shadow pixels are neither changed nor
unchanged (:func:`paste_bev_changes` returns them as ``ignore``). A removed object leaves empty
space (nothing to inpaint: what it hid was never seen).

Images here are one BEV image ``[C, H, W]`` (numpy float, ``0`` = no point), the sensor at the
centre (:mod:`toolkit.image.bev`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from toolkit.core.config import check_fields, param


@dataclass(frozen=True)
class BEVPasteConfig:
    min_pixels: int = param(4, "smallest component taken as an object [px]", ">= 1")
    max_pixels: int = param(80, "largest component taken as an object [px]", ">= 1")
    max_side_px: int = param(14, "longest bounding-box side of an object [px]", ">= 1")
    added: int = param(2, "objects pasted in per image, at most (uniform 0..added)", ">= 0")
    removed: int = param(2, "objects cut out per image, at most (uniform 0..removed)", ">= 0")
    max_overlap: float = param(
        0.1, "a pasted object may cover at most this share of occupied pixels", "[0, 1]"
    )
    reach: float = param(
        0.85, "objects are pasted within this share of the half image side", "(0, 1]"
    )
    bearing_bins: int = param(720, "bearing bins of the shadow test (0.5 deg)", ">= 8")

    def __post_init__(self) -> None:
        check_fields(self)


def object_labels(image: np.ndarray, config: BEVPasteConfig) -> tuple[np.ndarray, list[int]]:
    """The connected occupied components of ``image`` ``[C, H, W]`` (8-connected) as labels
    ``int32 [H, W]`` (0 = empty) and the ids of those that are object-sized (``config``)."""
    occupied = np.asarray(image).max(axis=0) > 0
    labels, n = ndimage.label(occupied, structure=np.ones((3, 3), dtype=bool))
    if n == 0:
        return labels, []
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    keep = []
    for k, box in enumerate(ndimage.find_objects(labels), start=1):
        if box is None:
            continue
        side = max(box[0].stop - box[0].start, box[1].stop - box[1].start)
        if config.min_pixels <= sizes[k] <= config.max_pixels and side <= config.max_side_px:
            keep.append(k)
    return labels, keep


def shadow(mask: np.ndarray, bins: int = 720) -> np.ndarray:
    """bool ``[H, W]``: the pixels an object ``mask`` ``[H, W]`` hides from a sensor at the
    image centre (further away along a bearing the object covers, in ``bins`` bearing bins),
    the object excluded."""
    h, w = mask.shape
    r = np.arange(h) + 0.5 - h / 2
    c = np.arange(w) + 0.5 - w / 2
    rng = np.hypot(r[:, None], c[None, :])
    bearing = ((np.arctan2(c[None, :], r[:, None]) + np.pi) / (2 * np.pi) * bins).astype(int)
    bearing %= bins
    nearest = np.full(bins, np.inf)
    # a pixel spans an angle: mark its neighbouring bearing bins too (no gaps behind objects)
    rows, cols = np.nonzero(mask)
    for d in (-1, 0, 1):
        np.minimum.at(nearest, (bearing[rows, cols] + d) % bins, rng[rows, cols])
    return (rng > nearest[bearing]) & ~mask.astype(bool)


@dataclass
class Pasted:
    """An image with pasted changes: ``image`` ``[C, H, W]``; ``changed`` bool ``[H, W]`` the
    added and removed objects' pixels; ``ignore`` bool ``[H, W]`` the cleared shadows."""

    image: np.ndarray
    changed: np.ndarray
    ignore: np.ndarray


def cut_object(image: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``image`` ``[C, H, W]`` with the object ``mask`` ``[H, W]`` removed (left empty)."""
    out = np.array(image, copy=True)
    out[:, mask] = 0
    return out


def paste_object(
    image: np.ndarray, values: np.ndarray, at: tuple[int, int], bins: int = 720
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``image`` ``[C, H, W]`` with an object pasted in: ``values`` ``[C, h, w]`` (0 = not the
    object) with its top-left pixel at ``at`` (row, column; it must fit). Returns the new image,
    the object's mask and its cleared shadow (bool ``[H, W]`` each)."""
    _, h, w = image.shape
    r0, c0 = at
    ph, pw = values.shape[1:]
    if not (0 <= r0 <= h - ph and 0 <= c0 <= w - pw):
        raise ValueError(f"an object of {ph} x {pw} px at {at} does not fit {h} x {w} px")
    mask = np.zeros((h, w), dtype=bool)
    mask[r0 : r0 + ph, c0 : c0 + pw] = values.max(axis=0) > 0
    hidden = shadow(mask, bins)
    out = np.array(image, copy=True)
    out[:, hidden] = 0
    window = out[:, r0 : r0 + ph, c0 : c0 + pw]
    inside = mask[r0 : r0 + ph, c0 : c0 + pw]
    window[:, inside] = values[:, inside]
    return out, mask, hidden


def object_crops(
    images: list[np.ndarray] | np.ndarray, config: BEVPasteConfig, rng: np.random.Generator
) -> list[np.ndarray]:
    """The object-sized components of donor images ``[C, H, W]`` as crops ``[C, h, w]``
    (zero outside the object), each turned by a random multiple of 90 degrees."""
    crops = []
    for donor in images:
        donor = np.asarray(donor, dtype=np.float32)
        labels, ids = object_labels(donor, config)
        boxes = ndimage.find_objects(labels)
        for k in ids:
            box = boxes[k - 1]
            assert box is not None
            crop = np.where(labels[box] == k, donor[(slice(None), *box)], 0)
            crops.append(np.rot90(crop, int(rng.integers(4)), axes=(1, 2)).copy())
    return crops


def paste_bev_changes(
    image: np.ndarray, crops: list[np.ndarray], config: BEVPasteConfig, rng: np.random.Generator
) -> Pasted:
    """Up to ``config.removed`` of the image's objects cut out, then up to ``config.added``
    of the object ``crops`` (:func:`object_crops` of other map images) pasted onto free space
    within ``config.reach`` of the sensor. Deterministic given ``rng``."""
    _, h, w = image.shape
    out = np.asarray(image, dtype=np.float32)
    changed = np.zeros((h, w), dtype=bool)
    ignore = np.zeros((h, w), dtype=bool)
    labels, ids = object_labels(out, config)
    n_cut = min(int(rng.integers(config.removed + 1)), len(ids))
    for k in rng.choice(ids, size=n_cut, replace=False) if n_cut else []:
        mask = labels == k
        out = cut_object(out, mask)
        changed |= mask
    n_add = int(rng.integers(config.added + 1))
    occupied = out.max(axis=0) > 0
    half = config.reach * min(h, w) / 2
    for _ in range(n_add if crops else 0):
        obj = crops[int(rng.integers(len(crops)))]
        ph, pw = obj.shape[1:]
        for _try in range(8):
            cr, cc = rng.uniform(-half, half, size=2)
            r0, c0 = int(h / 2 + cr - ph / 2), int(w / 2 + cc - pw / 2)
            if not (0 <= r0 <= h - ph and 0 <= c0 <= w - pw):
                continue
            inside = obj.max(axis=0) > 0
            covered = occupied[r0 : r0 + ph, c0 : c0 + pw][inside].mean()
            if covered <= config.max_overlap:
                out, mask, hidden = paste_object(out, obj, (r0, c0), config.bearing_bins)
                hidden &= occupied  # only cleared points are a difference
                changed = (changed & ~hidden) | mask
                ignore |= hidden
                occupied = out.max(axis=0) > 0
                break
    return Pasted(out, changed, ignore & ~changed)
