"""What the live sensor saw through: free space from a BEV image alone, and removed-object evidence.

A removed object is empty space in the live image, but so is everything the live sensor did
not reach (occlusion, range, another viewpoint), so a feature distance cannot tell "not there
any more" from "not seen". The image itself says which: the MNTH image (:mod:`toolkit.image.bev`)
holds the points of the height band, the sensor at the image centre, and along every azimuth
the live rays passed through the band up to the first occupied pixel. 2D ray casting on the
image:

* the azimuth is cut into ``sectors`` equal sectors about the sensor; an occupied pixel blocks
  every sector its footprint spans (its half-width seen from the sensor is ``0.5 px / range``,
  so a wall leaves no gap between sectors), and a sector's *hit* is its nearest blocking pixel;
* a pixel is *seen free* when every sector its footprint spans was hit farther than the pixel's
  range plus ``margin_m`` (the margin keeps the pixels just before a hit, where pose noise and
  the pixel grid put the same surface, out); a sector with no hit is unknown, not free (a ray
  that returned nothing in the band may have left it upwards), unless ``reach_m`` > 0 says how
  far such a ray is trusted to have passed;
* a pixel the map twins show occupied (the share of the ``K`` twins that do) and that the live
  sensor saw free is evidence of a **removed** object (:func:`removed_evidence`).

The added side is the same test from the twin's own sensor (its free space in its own frame,
warped into the live frame like the twin image: :func:`twin_seen_free`); a live-occupied pixel
there is evidence of an added object. The feature evidence is fused with these maps by the
evidence kinds (``EvidenceConfig.seen_through`` for the removed side, ``seen_added`` for the
added side, its free space carried from :func:`diagnosis.evidence.twin.stack_twins` as
``Twins.free``; :func:`fuse_seen_through`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import torch

if TYPE_CHECKING:
    from diagnosis.evidence.twin import Twins
    from toolkit.image.stacks import ImageStack

__all__ = [
    "added_evidence", "fuse_seen_through", "removed_evidence", "seen_free", "stack_twins_free",
    "twin_seen_free",
]  # fmt: skip

#: ray-casting settings chosen on seed 0 (small plain world, WI->SP, removed-object cell mAP
#: of the seen-through map alone: 360 / 720 / 1440 sectors 0.097 / 0.103 / 0.108 at a 0.6 m
#: margin; margins 0.3 / 0.6 / 1.2 m 0.103 / 0.108 / 0.105 at 1440 sectors)
SECTORS = 1440
MARGIN_M = 0.6
#: live_seen_free: the nearby live scans read, at least this far apart [m], within this [m]
LIVE_SPACING_M, LIVE_MAX_M = 3.0, 20.0


def _polar(h: int, w: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Range [px] ``[1, H, W]`` and azimuth [rad] of every pixel centre about the image
    centre (the sensor)."""
    dr = (torch.arange(h, dtype=torch.float64) + 0.5 - h / 2)[None, :, None]
    dc = (torch.arange(w, dtype=torch.float64) + 0.5 - w / 2)[None, None, :]
    dr, dc = torch.broadcast_tensors(dr, dc)
    return torch.hypot(dr, dc), torch.atan2(dc, dr)


def _spans(rng: torch.Tensor, az: torch.Tensor, sectors: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Per pixel its centre sector ``[..]`` (int64) and how many sectors its footprint reaches
    either side (int64: enough to cover a half-width of ``atan(0.5 px / range)`` from anywhere in
    its centre sector, at most a quarter turn)."""
    step = 2 * math.pi / sectors
    centre = torch.floor((az + math.pi) / step).long() % sectors
    half = torch.atan(0.5 / rng.clamp_min(1e-9))
    reach = torch.ceil(half / step - 1e-9).clamp(0, sectors // 4).long()
    return centre, reach


def seen_free(
    images: torch.Tensor,
    resolution_m: float,
    sectors: int = SECTORS,
    margin_m: float = MARGIN_M,
    reach_m: float = 0.0,
) -> torch.Tensor:
    """bool ``[B, H, W]``: the pixels of BEV images ``[B, C, H, W]`` (occupied where any
    channel is above 0) that the sensor saw free (module docstring).

    Args:
        resolution_m: pixel side [m].
        sectors: azimuth sectors of the ray casting (>= 4).
        margin_m: a pixel within this distance before its rays' hit is not free [m] (>= 0).
        reach_m: how far a ray with no hit in the band is trusted to have passed [m]; 0: such
            a ray says nothing (unknown).

    The sensor is at the image centre (the BEV convention).
    """
    if images.ndim != 4:
        raise ValueError(f"images must be [B, C, H, W], got {list(images.shape)}")
    if sectors < 4 or margin_m < 0 or reach_m < 0 or resolution_m <= 0:
        raise ValueError(
            f"need sectors >= 4, margin_m >= 0, reach_m >= 0, resolution_m > 0 (got {sectors}, "
            f"{margin_m}, {reach_m}, {resolution_m})"
        )
    b, _, h, w = images.shape
    rng, az = _polar(h, w)
    rng, az = rng.expand(b, h, w), az.expand(b, h, w)
    centre, reach = _spans(rng, az, sectors)
    occupied = images.amax(1) > 0
    none = reach_m / resolution_m if reach_m > 0 else 0.0
    hit = torch.full((b, sectors), float("inf"), dtype=torch.float64)
    bi = torch.arange(b)[:, None, None].expand(b, h, w)
    ob, oc, orng, oreach = bi[occupied], centre[occupied], rng[occupied], reach[occupied]
    most = int(oreach.max()) if oreach.numel() else 0
    for d in range(-most, most + 1):
        keep = oreach >= abs(d)
        idx = ob[keep] * sectors + (oc[keep] + d) % sectors
        hit.view(-1).scatter_reduce_(0, idx, orng[keep], "amin")
    hit = torch.where(torch.isinf(hit), torch.full_like(hit, none), hit)
    # the nearest hit over the sectors each pixel's footprint spans: near[r] is the nearest
    # hit within r sectors either side of each sector
    near = [hit]
    for r in range(1, int(reach.max()) + 1):
        near.append(torch.minimum(near[-1], torch.minimum(hit.roll(r, 1), hit.roll(-r, 1))))
    table = torch.stack(near).view(-1)  # [R + 1, B, S] flat
    seen = table[(reach * b + bi) * sectors + centre]
    return (rng + margin_m / resolution_m < seen) & ~occupied


def twin_seen_free(
    map_images: torch.Tensor,
    map_poses: np.ndarray,
    live_poses: np.ndarray,
    resolution_m: float,
    **cast: float,
) -> torch.Tensor:
    """bool ``[B, H, W]``: what the map twins' own sensors saw free (ray cast in each twin's
    frame, its sensor at its image centre), warped into the live frames like the twin images
    (:func:`diagnosis.evidence.twin.warp_to_live`); ``map_images [B, C, H, W]`` unwarped, poses
    ``[B, 4, 4]`` world-from-sensor; ``cast`` the :func:`seen_free` settings."""
    from diagnosis.evidence.twin import warp_to_live

    free = seen_free(map_images, resolution_m, **cast)  # type: ignore[arg-type]
    warped = warp_to_live(free[:, None].float(), map_poses, live_poses, resolution_m)
    return warped[:, 0] > 0.5


def stack_twins_free(
    twins: Twins, map_stack: ImageStack, live_poses: np.ndarray, **cast: float
) -> torch.Tensor:
    """bool ``[B, K, H, W]``: what each of the ``K`` map twins' own sensors saw free
    (:func:`twin_seen_free` on the twin images of ``map_stack`` at ``twins.map_ids``), in the
    frames of ``live_poses [B, 4, 4]``."""
    if map_stack.bev is None:
        raise ValueError(f"{map_stack.path}: not a BEV stack; its images have no free space")
    out = []
    for k in range(twins.map_ids.shape[1]):
        ids = twins.map_ids[:, k]
        raw = torch.from_numpy(np.asarray(map_stack.images[ids])).float()
        poses = np.asarray(map_stack.poses)[ids]
        out.append(twin_seen_free(raw, poses, live_poses, map_stack.bev.resolution_m, **cast))
    return torch.stack(out, 1)


def live_seen_free(
    live_stack: ImageStack, ids: np.ndarray, count: int, reach_m: float = 0.0,
    spacing_m: float = LIVE_SPACING_M, max_m: float = LIVE_MAX_M,
) -> torch.Tensor:  # fmt: skip
    """bool ``[B, H, W]``: what the live images ``ids`` of ``live_stack`` saw free, or up to
    ``count`` other scans of the session near each (within ``max_m``, each ``spacing_m`` or
    more from the image and from one another, nearest first) saw free where the image itself
    is not occupied, warped into its frame: a removed object one scan did not see past is seen
    through from another, as a map cleaner integrating the session's scans sees it."""
    if live_stack.bev is None:
        raise ValueError(f"{live_stack.path}: not a BEV stack; its images have no free space")
    ids = np.asarray(ids, dtype=np.int64)
    res, poses = live_stack.bev.resolution_m, np.asarray(live_stack.poses)
    xy = poses[:, :2, 3]
    images = torch.from_numpy(live_stack.float_images(ids))
    free = seen_free(images, res, reach_m=reach_m)
    hit = images.amax(1) > 0  # what this scan saw occupied is not free, whatever another saw
    for b, i in enumerate(ids.tolist()):
        picked = [i]
        d = np.linalg.norm(xy - xy[i], axis=1)
        for j in np.argsort(d, kind="stable").tolist():
            if d[j] > max_m or len(picked) > count:
                break
            if np.linalg.norm(xy[picked] - xy[j], axis=1).min() >= spacing_m:
                picked.append(j)
        near = np.asarray(picked[1:], dtype=np.int64)
        if len(near):
            raw = torch.from_numpy(live_stack.float_images(near))
            to = np.repeat(poses[i][None], len(near), axis=0)
            free[b] |= twin_seen_free(raw, poses[near], to, res, reach_m=reach_m).any(0) & ~hit[b]
    return free


def added_evidence(images: torch.Tensor, twin_free: torch.Tensor) -> torch.Tensor:
    """float32 ``[B, H, W]`` in ``[0, 1]``: where the live images ``[B, C, H, W]`` are
    occupied, the share of the map twins whose own sensor saw the pixel free (``twin_free``
    bool ``[B, K, H, W]``, :func:`stack_twins_free`): an object added since the map."""
    if twin_free.ndim != 4 or twin_free.shape[0] != images.shape[0]:
        raise ValueError(f"twin free space {list(twin_free.shape)} must be [B, K, H, W]")
    return (twin_free.float().mean(1) * (images.amax(1) > 0)).float()


def removed_evidence(
    images: torch.Tensor,
    twins: torch.Tensor,
    resolution_m: float,
    sectors: int = SECTORS,
    margin_m: float = MARGIN_M,
    reach_m: float = 0.0,
    free: torch.Tensor | None = None,
) -> torch.Tensor:
    """float32 ``[B, H, W]`` in ``[0, 1]``: where the live images ``[B, C, H, W]`` saw free
    space (or ``free`` bool ``[B, H, W]`` says the live sensors did: :func:`live_seen_free`),
    the share of the map twins ``[B, K, C, H, W]`` (warped into the live frame) that show the
    pixel occupied; 0 elsewhere."""
    if twins.ndim != 5 or twins.shape[:1] + twins.shape[2:] != images.shape:
        raise ValueError(f"twins {list(twins.shape)} do not match images {list(images.shape)}")
    if free is None:
        free = seen_free(images, resolution_m, sectors, margin_m, reach_m)
    elif free.shape != images.shape[:1] + images.shape[2:]:
        raise ValueError(f"live free space {list(free.shape)} does not match images")
    share = (twins.amax(2) > 0).float().mean(1)
    return (share * free).float()


def fuse_seen_through(maps: torch.Tensor, removed: torch.Tensor, weight: float) -> torch.Tensor:
    """The feature evidence ``[B, H, W]`` plus ``weight`` times the removed (or added)
    evidence (a pixel seen through where the map stood, or occupied where the map's sensors saw
    through, is change whatever the features say)."""
    return maps + weight * removed.to(maps.dtype)
