"""Training augmentation shared by both localizers: diagnosis-style masks, shifts and yaw.

Why masks: diagnosis queries a localizer with masked images, and a localizer never trained on
them fails on *every* masked query, so its failures say nothing about change (seed 001 relies
on the DCN's robustness to erasing). Why small shifts and rotations: the BEV images are
heading-aligned and ego-centric, and a traversal of the same road repeats its heading up to a
few degrees. Why an optional *arbitrary* yaw (``yaw_probability``): a traversal driven in
reverse, or a junction entered from another road, sees the place rotated by up to 180 deg;
BEVPlace++ rotates every training image by a uniform 0-360 deg for that reason. Flips stay
out: a mirrored street is not a place the sensor can see.

Random parameters are drawn for the *global* batch from the epoch's generator and then sliced
per rank, so one process and N ``torchrun`` processes augment the same samples identically.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import kornia
import torch

from toolkit.core.config import FieldError, check_fields, param
from toolkit.image.masks import MASK_MODES, MaskMode, window_masks


@dataclass(frozen=True)
class AugmentConfig:
    mask_probability: float = param(0.6, "chance that a training image is masked", "[0, 1]")
    mask_sides: tuple[int, ...] = param(
        (32, 50, 64, 100), "window sides [px] to mask with (the diagnosis' own sizes)", ">= 1"
    )
    mask_modes: tuple[str, ...] = param(MASK_MODES, "mask modes to train with: keep, erase")
    shift_px: float = param(3.0, "largest random translation [px] (lateral offsets)", ">= 0")
    rotate_deg: float = param(3.0, "largest random rotation [deg] (heading jitter)", "[0, 180]")
    yaw_probability: float = param(
        0.0,
        "chance that a training image is also turned by a uniform random yaw in [0, 360) deg "
        "about the sensor (reversed traversals; 0 = off)",
        "[0, 1]",
    )
    occlusion_probability: float = param(
        0.0,
        "chance that a training image loses a random sector of azimuth about the sensor "
        "(a passing bus, a parked truck: LoGG3D-Net's occlusion; 0 = off)",
        "[0, 1]",
    )
    occlusion_deg: float = param(
        90.0, "widest occluded sector [deg] (its width is uniform up to this)", "[0, 360]"
    )

    def __post_init__(self) -> None:
        check_fields(self)
        bad = [m for m in self.mask_modes if m not in MASK_MODES]
        if bad:
            raise ValueError(f"unknown mask mode(s) {bad}; use {MASK_MODES}")
        if not self.mask_sides:
            raise FieldError("AugmentConfig", "mask_sides", "needs at least one window side")


@dataclass(frozen=True)
class AugmentParams:
    """Per-sample random draws (CPU tensors, first dimension = samples)."""

    masked: torch.Tensor  # bool [n]
    erase: torch.Tensor  # bool [n]
    windows: torch.Tensor  # int64 [n, 4]
    shift: torch.Tensor  # float32 [n, 2] (dx, dy) pixels
    angle: torch.Tensor  # float32 [n] degrees
    occlusion: torch.Tensor | None = None  # float32 [n, 2] sector start, width [deg]; None

    def __getitem__(self, index: slice | torch.Tensor) -> AugmentParams:
        return AugmentParams(
            self.masked[index],
            self.erase[index],
            self.windows[index],
            self.shift[index],
            self.angle[index],
            None if self.occlusion is None else self.occlusion[index],
        )


def draw(
    config: AugmentConfig, n: int, height: int, width: int, generator: torch.Generator
) -> AugmentParams:
    """Draw augmentation parameters for ``n`` samples of ``height x width`` images."""
    sides = torch.tensor(config.mask_sides, dtype=torch.int64)
    side = sides[torch.randint(0, len(sides), (n,), generator=generator)].clamp(
        max=min(height, width)
    )
    top = (torch.rand(n, generator=generator) * (height - side + 1)).long()
    left = (torch.rand(n, generator=generator) * (width - side + 1)).long()
    modes: tuple[MaskMode, ...] = tuple(config.mask_modes)  # type: ignore[arg-type]
    erase_of_mode = torch.tensor([m == "erase" for m in modes])
    erase = erase_of_mode[torch.randint(0, len(modes), (n,), generator=generator)]
    masked = torch.rand(n, generator=generator) < config.mask_probability
    shift = (torch.rand(n, 2, generator=generator) * 2 - 1) * config.shift_px
    angle = (torch.rand(n, generator=generator) * 2 - 1) * config.rotate_deg
    if config.yaw_probability > 0:  # drawn last: configurations without yaw draw as before
        yawed = torch.rand(n, generator=generator) < config.yaw_probability
        angle = angle + torch.where(yawed, torch.rand(n, generator=generator) * 360.0, 0.0)
    occlusion = None
    if config.occlusion_probability > 0:
        hit = torch.rand(n, generator=generator) < config.occlusion_probability
        start = torch.rand(n, generator=generator) * 360.0
        span = torch.rand(n, generator=generator) * config.occlusion_deg * hit
        occlusion = torch.stack([start, span], 1)
    windows = torch.stack([top, left, side, side], 1)
    return AugmentParams(masked, erase, windows, shift, angle, occlusion)


def sector_masks(occlusion: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """bool ``[n, H, W]``: pixels whose azimuth about the image centre lies in each sector.

    ``occlusion`` float ``[n, 2]``: start and width [deg], counter-clockwise on screen from
    straight up (the sensor's forward); width 0 = an empty sector.
    """
    rows = torch.arange(height, dtype=torch.float32) - (height - 1) / 2
    cols = torch.arange(width, dtype=torch.float32) - (width - 1) / 2
    # azimuth on screen: 0 = up (forward), growing counter-clockwise (toward the left = +y)
    azimuth = torch.rad2deg(torch.atan2(-cols[None, :], -rows[:, None])) % 360.0
    start, span = occlusion[:, 0, None, None], occlusion[:, 1, None, None]
    return ((azimuth[None] - start) % 360.0) < span


def apply(images: torch.Tensor, params: AugmentParams) -> torch.Tensor:
    """Shift/rotate (kornia, about the image centre = the sensor) then mask ``[B, C, H, W]``."""
    b, _, h, w = images.shape
    if b == 0:
        return images
    out = images
    if params.shift.abs().max() > 0 or params.angle.abs().max() > 0:
        center = torch.tensor([[(w - 1) / 2, (h - 1) / 2]]).repeat(b, 1)
        matrix = kornia.geometry.transform.get_rotation_matrix2d(
            center, params.angle.float(), torch.ones(b, 2)
        )
        matrix[:, :, 2] += params.shift.float()
        out = kornia.geometry.transform.warp_affine(
            images, matrix.to(images.device, images.dtype), (h, w), mode="nearest"
        )
    inside = window_masks(params.windows, h, w, images.device)
    keep = torch.where(params.erase.to(images.device)[:, None, None], ~inside, inside)
    keep |= ~params.masked.to(images.device)[:, None, None]
    if params.occlusion is not None:
        keep &= ~sector_masks(params.occlusion, h, w).to(images.device)
    return out * keep[:, None].to(out.dtype)


def rotate_yaw(images: torch.Tensor, yaw_rad: torch.Tensor | float) -> torch.Tensor:
    """The BEV images ``[B, C, H, W]`` the sensor would see after turning by ``yaw_rad``.

    ``yaw_rad`` (a float or ``[B]``) is the sensor's turn about z, counter-clockwise (to the
    left) positive; the image (row = forward, up; column = left, toward the left, see
    ``toolkit.image.bev``) turns the other way about its centre, the sensor. Nearest-neighbour
    resampling keeps cell values; what turns in from outside the image (the corners) is 0.
    """
    if images.ndim != 4:
        raise ValueError(f"images must be [B, C, H, W], got shape {tuple(images.shape)}")
    b, _, h, w = images.shape
    yaw = torch.as_tensor(yaw_rad, dtype=torch.float32).reshape(-1).expand(b)
    if b == 0:
        return images
    # kornia's positive angle turns the image counter-clockwise on screen; a left turn of the
    # sensor turns the world clockwise on screen, so the image angle is minus the yaw.
    center = torch.tensor([[(w - 1) / 2, (h - 1) / 2]]).repeat(b, 1)
    matrix = kornia.geometry.transform.get_rotation_matrix2d(
        center, -torch.rad2deg(yaw), torch.ones(b, 2)
    )
    return kornia.geometry.transform.warp_affine(
        images, matrix.to(images.device, images.dtype), (h, w), mode="nearest"
    )


def scaled_sides(sides_at_256: tuple[int, ...], size: int) -> tuple[int, ...]:
    """Window sides given at the papers' 256 px, rescaled to a ``size`` px image."""
    return tuple(max(1, math.floor(s * size / 256 + 0.5)) for s in sides_at_256)
