"""Seasonal nuisance on BEV images: what differs between visits without being change.

Between seasons a place's porous vegetation (hedges, shrubs, tree crowns) fills in or thins
out, and a scan's returns drop out with range, incidence and weather; none of it is a changed
object. A change objective sees these on cells it must keep close (:mod:`diagnosis.evidence.
learn_change`), so its distance learns to ignore them:

* ``dropout``: each occupied pixel loses its point with probability ``p`` (uniform in
  ``[0, dropout]`` per image);
* ``foliage``: in a few random discs (``patches`` of radius up to ``patch_px``) occupied
  pixels are thinned (removed with probability 1/2) or grown (a point spreads to an empty
  neighbour with probability 1/2, at its own height), and their heights are scaled by a
  factor in ``[1 - height, 1 + height]`` (crowns denser or sparser at the band's edges).

Images are one BEV image ``[C, H, W]`` (numpy float, 0 = no point).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import grey_dilation

from toolkit.core.config import check_fields, param


@dataclass(frozen=True)
class NuisanceConfig:
    dropout: float = param(0.2, "largest share of occupied pixels dropped per image", "[0, 1]")
    patches: int = param(4, "foliage discs per image, at most (uniform 0..patches)", ">= 0")
    patch_px: int = param(12, "largest foliage disc radius [px]", ">= 1")
    height: float = param(0.2, "foliage height scale, +- this share", "[0, 1]")

    def __post_init__(self) -> None:
        check_fields(self)


def drop_points(image: np.ndarray, p: float, rng: np.random.Generator) -> np.ndarray:
    """``image`` ``[C, H, W]`` with each occupied pixel emptied with probability ``p``."""
    keep = rng.random(image.shape[1:]) >= p
    return np.where(keep[None], image, 0).astype(image.dtype, copy=False)


def foliage(
    image: np.ndarray, centre: tuple[float, float], radius: float, grow: bool,
    scale: float, rng: np.random.Generator,
) -> np.ndarray:  # fmt: skip
    """``image`` ``[C, H, W]`` with its points in one disc (``centre`` row/column, ``radius``
    px) thinned (``grow=False``) or grown into empty neighbours (``grow=True``), heights times
    ``scale`` (clipped to ``[0, 1]``)."""
    _, h, w = image.shape
    rr, cc = np.ogrid[:h, :w]
    disc = (rr - centre[0]) ** 2 + (cc - centre[1]) ** 2 <= radius**2
    occupied = image.max(axis=0) > 0
    out = np.array(image, copy=True)
    if grow:
        spread = grey_dilation(image, size=(1, 3, 3))
        new = disc & ~occupied & (spread.max(axis=0) > 0) & (rng.random((h, w)) < 0.5)
        out[:, new] = spread[:, new]
    else:
        out[:, disc & occupied & (rng.random((h, w)) < 0.5)] = 0
    inside = disc & (out.max(axis=0) > 0)
    out[:, inside] = np.clip(out[:, inside] * scale, 1.0 / 255.0, 1.0)
    return out


def seasonal_nuisance(
    image: np.ndarray, config: NuisanceConfig, rng: np.random.Generator
) -> np.ndarray:
    """One random draw of the nuisance (module docstring) on ``image`` ``[C, H, W]``."""
    _, h, w = image.shape
    out = np.asarray(image, dtype=np.float32)
    for _ in range(int(rng.integers(config.patches + 1))):
        centre = (float(rng.uniform(0, h)), float(rng.uniform(0, w)))
        radius = float(rng.uniform(2, max(config.patch_px, 2)))
        scale = float(rng.uniform(1 - config.height, 1 + config.height))
        out = foliage(out, centre, radius, bool(rng.integers(2)), scale, rng)
    return drop_points(out, float(rng.uniform(0, config.dropout)), rng)
