"""The map twin of a live image: the map's own image of the same place, in the live frame.

A masked query fails mostly because its window holds little static structure, changed or not
(issue 10's study: the failure of a live window and of the same window on the nearest map
image correlate at ~0.9). What tells change from non-distinctiveness is a *reference for the
same region*, and the localizer holds one: the map images it was built from (the classifier's
training images, the retrieval database). The twin of a live image is the map image whose pose
is nearest the live pose, moved into the live image's frame by the relative pose (both poses
are the dataset's, GPS grade: this is no fine registration). Windows then cover the same world
region on both, and any evidence can contrast the live answer with the twin's.

Warping uses the BEV convention of :mod:`toolkit.image.bev` (row ``floor(H/2 - x/res)``, column
``floor(W/2 - y/res)``, levelled sensor frame) and only yaw and xy (the images are levelled).
Each live pixel centre takes the twin pixel it falls in (nearest); pixels outside the twin's
window are 0 (seen as empty, as the live image shows what it did not reach).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from toolkit.core.errors import ConfigError
from toolkit.core.geometry import yaw_of

if TYPE_CHECKING:
    from toolkit.image.stacks import ImageStack


@dataclass
class Twins:
    """Map twins of ``B`` live images, the ``K`` nearest map images of each (nearest first).

    Attributes:
        views: float32 ``[B, K, C, H, W]`` the twins warped into the live frames, in ``[0, 1]``.
        map_ids: int64 ``[B, K]`` index of each twin in the map stack.
        distance_m: float64 ``[B, K]`` live-to-twin distance [m].
        free: bool ``[B, K, H, W]`` what each twin's own sensor saw free, warped into the live
            frames like ``views`` (:func:`diagnosis.evidence.visibility.stack_twins_free`), or
            None when it was not asked for (``stack_twins(..., free=True)``).
    """

    views: torch.Tensor
    map_ids: np.ndarray
    distance_m: np.ndarray
    free: torch.Tensor | None = None

    @property
    def images(self) -> torch.Tensor:
        """float32 ``[B, C, H, W]``: the nearest twin of each live image."""
        return self.views[:, 0]


def nearest_images(
    live_poses: np.ndarray, map_poses: np.ndarray, k: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """For each live pose ``[B, 4, 4]`` the ``k`` nearest map poses ``[N, 4, 4]`` in xy.

    Returns ``(indices int64 [B, k], distances float64 [B, k])``, nearest first; ties go to
    the lower index. ``k`` above ``N`` is an error.
    """
    live, ref = np.asarray(live_poses)[:, :2, 3], np.asarray(map_poses)[:, :2, 3]
    if not len(ref):
        raise ConfigError("the map holds no image to take a twin from")
    if not 1 <= k <= len(ref):  # a user's setting against a small map, not a bug
        raise ConfigError(
            f"cannot take {k} twins from a map of {len(ref)} images: give a map session with "
            f"more images or fewer twins (--wfm-evidence-twins / --dsl-evidence-twins)"
        )
    d = np.linalg.norm(live[:, None, :] - ref[None, :, :], axis=2)
    idx = np.argsort(d, axis=1, kind="stable")[:, :k]
    return idx.astype(np.int64), np.take_along_axis(d, idx, axis=1)


def warp_to_live(
    images: torch.Tensor,
    image_poses: np.ndarray,
    live_poses: np.ndarray,
    resolution_m: float,
) -> torch.Tensor:
    """BEV images ``[B, C, H, W]`` taken at ``image_poses`` re-drawn in the frames of
    ``live_poses`` (both ``[B, 4, 4]`` world-from-sensor), nearest sampling (module docstring).
    """
    b, _, h, w = images.shape
    if len(image_poses) != b or len(live_poses) != b:
        raise ValueError(
            f"{b} images need {b} poses each, got {len(image_poses)}, {len(live_poses)}"
        )
    yaw_live, yaw_map = yaw_of(np.asarray(live_poses)), yaw_of(np.asarray(image_poses))
    rel = yaw_live - yaw_map
    shift = np.asarray(live_poses)[:, :2, 3] - np.asarray(image_poses)[:, :2, 3]
    cm, sm = np.cos(-yaw_map), np.sin(-yaw_map)
    # the live sensor's origin in the map sensor's frame
    tx = cm * shift[:, 0] - sm * shift[:, 1]
    ty = sm * shift[:, 0] + cm * shift[:, 1]
    x = (h / 2 - (torch.arange(h, dtype=torch.float64) + 0.5)) * resolution_m
    y = (w / 2 - (torch.arange(w, dtype=torch.float64) + 0.5)) * resolution_m
    xx, yy = x[:, None].expand(h, w), y[None, :].expand(h, w)
    c = torch.as_tensor(np.cos(rel))[:, None, None]
    s = torch.as_tensor(np.sin(rel))[:, None, None]
    xm = c * xx - s * yy + torch.as_tensor(tx)[:, None, None]
    ym = s * xx + c * yy + torch.as_tensor(ty)[:, None, None]
    rows = torch.floor(h / 2 - xm / resolution_m).long()
    cols = torch.floor(w / 2 - ym / resolution_m).long()
    inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
    flat = (rows.clamp(0, h - 1) * w + cols.clamp(0, w - 1)).reshape(b, 1, h * w)
    src = images.reshape(b, images.shape[1], h * w)
    out = src.gather(2, flat.expand(-1, images.shape[1], -1)).reshape(images.shape)
    return out * inside[:, None].to(out.dtype)


def twin_candidates(
    traversals: np.ndarray, places: np.ndarray, test_traversals: int = 1
) -> np.ndarray:
    """Indices of the map images a localizer is built from: in a place class, and not in the
    last ``test_traversals`` traversals held out from training (when others remain), as the
    classifier's training split and the retrieval database (:mod:`toolkit.learn.splits`) leave them.
    """
    traversals, places = np.asarray(traversals), np.asarray(places)
    ids = np.unique(traversals)
    held = ids[len(ids) - test_traversals :] if 0 < test_traversals < len(ids) else ids[:0]
    return np.flatnonzero((places >= 0) & ~np.isin(traversals, held))


def map_twins(
    live_images: torch.Tensor,
    live_poses: np.ndarray,
    map_images: np.ndarray,
    map_poses: np.ndarray,
    resolution_m: float,
    candidates: np.ndarray | None = None,
    count: int = 1,
) -> Twins:
    """The ``count`` twins of live images ``[B, C, H, W]`` at ``live_poses`` from a map of
    ``N`` images.

    Args:
        map_images: uint8 or float ``[N, C, H, W]`` (e.g. the map stack's memory map); only
            the twins are read.
        map_poses: ``[N, 4, 4]`` their poses.
        candidates: the map indices a twin may be taken from (default: all).
        count: twins per live image (the nearest first).
    Returns:
        :class:`Twins`, ``map_ids`` indexing ``map_images``.
    """
    pool = np.arange(len(map_poses)) if candidates is None else np.asarray(candidates, np.int64)
    near, dist = nearest_images(live_poses, np.asarray(map_poses)[pool], count)
    idx = pool[near]  # [B, K]
    wanted = np.unique(idx)
    picked = torch.as_tensor(np.asarray(map_images[wanted]))
    picked = picked.float() / 255.0 if picked.dtype == torch.uint8 else picked.float()
    if tuple(picked.shape[1:]) != tuple(live_images.shape[1:]):
        raise ValueError(
            f"map images {list(picked.shape[1:])} differ from live {list(live_images.shape[1:])}"
        )
    views = []
    for k in range(idx.shape[1]):
        rows = torch.as_tensor(np.searchsorted(wanted, idx[:, k]))
        poses = np.asarray(map_poses)[idx[:, k]]
        views.append(warp_to_live(picked[rows], poses, np.asarray(live_poses), resolution_m))
    return Twins(torch.stack(views, dim=1), idx, dist)


def stack_twins(
    live_images: torch.Tensor,
    live_poses: np.ndarray,
    map_stack: ImageStack,
    count: int = 1,
    free: bool = False,
) -> Twins:
    """The ``count`` twins of live images from a map stack: among the images its localizer is
    built from (:func:`twin_candidates`), at the stack's pixel size. ``free``: also ray cast
    each twin's own free space into the live frames (``Twins.free``, the added side of the
    seen-through evidence; the visibility module's default ray-casting settings)."""
    if map_stack.bev is None:
        raise ValueError(f"{map_stack.path}: not a BEV stack; its images have no map twins")
    cand = twin_candidates(map_stack.traversals, map_stack.places)
    twins = map_twins(
        live_images, live_poses, map_stack.images, map_stack.poses, map_stack.bev.resolution_m,
        cand, count,
    )  # fmt: skip
    if free:
        from diagnosis.evidence.visibility import stack_twins_free

        twins.free = stack_twins_free(twins, map_stack, np.asarray(live_poses))
    return twins


def twin_difference(live: torch.Tensor, twins: torch.Tensor, tolerance_px: int = 1) -> torch.Tensor:
    """float32 ``[B, H, W]``: 1 where one image holds a point and the other none within
    ``tolerance_px`` pixels, else 0 (images ``[B, C, H, W]``).

    The map twin used as a background image, with no localizer at all: a reference beside the
    evidence kinds (what comparing through the localizer's features adds over comparing the
    raw images), not a method of the project, which keeps no background images.
    """
    if live.shape != twins.shape:
        raise ValueError(f"live {list(live.shape)} and twins {list(twins.shape)} differ")
    a = (live.amax(1, keepdim=True) > 0).float()
    b = (twins.amax(1, keepdim=True) > 0).float()
    k = 2 * tolerance_px + 1
    near_a = torch.nn.functional.max_pool2d(a, k, stride=1, padding=tolerance_px)
    near_b = torch.nn.functional.max_pool2d(b, k, stride=1, padding=tolerance_px)
    return torch.maximum(a * (1 - near_b), b * (1 - near_a))[:, 0]
