"""Training augmentation: drawn parameters, masks and the identity, scaled window sides."""

from __future__ import annotations

import math

import pytest
import torch

from toolkit.learn.augment import (
    AugmentConfig,
    apply,
    draw,
    rotate_yaw,
    scaled_sides,
    sector_masks,
)


def test_window_sides_scale_from_256_px() -> None:
    assert scaled_sides((32, 50, 64, 100), 128) == (16, 25, 32, 50)
    assert scaled_sides((32, 50), 512) == (64, 100)
    assert scaled_sides((1,), 64) == (1,)  # never below one pixel


def test_drawn_windows_lie_inside_the_image() -> None:
    cfg = AugmentConfig(mask_sides=(4, 100))
    p = draw(cfg, 200, 16, 24, torch.Generator().manual_seed(0))
    top, left, h, w = p.windows.T
    assert set(h.tolist()) <= {4, 16} and (h == w).all()  # 100 is clipped to the image
    assert (top >= 0).all() and (top + h <= 16).all() and (left + w <= 24).all()
    assert p.shift.abs().max() <= 3.0 and p.angle.abs().max() <= 3.0
    assert p[:5].windows.shape == (5, 4)


def test_masks_only_without_motion_keep_or_erase_their_window() -> None:
    cfg = AugmentConfig(mask_probability=1.0, mask_modes=("erase",), shift_px=0.0, rotate_deg=0.0)
    p = draw(cfg, 3, 8, 8, torch.Generator().manual_seed(1))
    images = torch.ones(3, 1, 8, 8)
    out = apply(images, p)
    sides = p.windows[:, 2]
    assert (out.sum(dim=(1, 2, 3)) == 64 - sides**2).all()
    none = draw(AugmentConfig(mask_probability=0.0, shift_px=0.0, rotate_deg=0.0), 3, 8, 8,
                torch.Generator().manual_seed(1))  # fmt: skip
    torch.testing.assert_close(apply(images, none), images)


def test_unknown_mask_modes_are_refused() -> None:
    with pytest.raises(ValueError, match=r"unknown mask mode\(s\) \['blur'\]"):
        AugmentConfig(mask_modes=("keep", "blur"))
    with pytest.raises(ValueError, match="mask_sides"):
        AugmentConfig(mask_sides=())


def test_yaw_is_drawn_over_the_whole_circle_only_when_asked() -> None:
    gen = torch.Generator().manual_seed(0)
    p = draw(AugmentConfig(yaw_probability=1.0, rotate_deg=0.0), 2000, 16, 16, gen)
    # uniform over [0, 360): every quarter of the circle gets about a quarter of the draws
    quarters = torch.histc(p.angle, bins=4, min=0.0, max=360.0)
    assert p.angle.min() >= 0 and p.angle.max() < 360 and (quarters > 400).all()
    half = draw(AugmentConfig(yaw_probability=0.5, rotate_deg=0.0), 2000, 16, 16, gen)
    assert 0.4 < (half.angle != 0).float().mean() < 0.6
    # without yaw, the draws are those of a configuration that never heard of it
    a = draw(AugmentConfig(), 50, 16, 16, torch.Generator().manual_seed(3))
    b = draw(AugmentConfig(yaw_probability=0.0), 50, 16, 16, torch.Generator().manual_seed(3))
    torch.testing.assert_close(a.angle, b.angle)
    # deterministic from the generator
    c = draw(AugmentConfig(yaw_probability=1.0), 50, 16, 16, torch.Generator().manual_seed(3))
    d = draw(AugmentConfig(yaw_probability=1.0), 50, 16, 16, torch.Generator().manual_seed(3))
    torch.testing.assert_close(c.angle, d.angle)
    with pytest.raises(ValueError, match="yaw_probability"):
        AugmentConfig(yaw_probability=1.5)


def test_a_left_turn_of_the_sensor_moves_what_was_ahead_to_the_right() -> None:
    # 9x9 image, centre (4, 4) = the sensor; a point 3 px ahead sits at row 1, column 4.
    image = torch.zeros(1, 1, 9, 9)
    image[0, 0, 1, 4] = 1.0
    left = rotate_yaw(image, math.pi / 2)  # after a left turn it is 3 px to the right
    assert left[0, 0, 4, 7] == 1.0 and left.sum() == 1.0
    back = rotate_yaw(image, math.pi)  # reversed: behind the sensor
    assert back[0, 0, 7, 4] == 1.0 and back.sum() == 1.0
    torch.testing.assert_close(rotate_yaw(image, 0.0), image)
    with pytest.raises(ValueError, match=r"\[B, C, H, W\]"):
        rotate_yaw(image[0], 0.0)


def test_yaw_augmentation_turns_the_image_about_its_centre() -> None:
    # a disc centred on the sensor is unchanged by any yaw: apply() turns about the centre
    yy, xx = torch.meshgrid(torch.arange(33.0), torch.arange(33.0), indexing="ij")
    radius = ((yy - 16) ** 2 + (xx - 16) ** 2).sqrt()
    disc = (radius <= 10).float()[None, None]
    cfg = AugmentConfig(mask_probability=0.0, shift_px=0.0, rotate_deg=0.0, yaw_probability=1.0)
    p = draw(cfg, 4, 33, 33, torch.Generator().manual_seed(5))
    out = apply(disc.repeat(4, 1, 1, 1), p)
    assert (p.angle > 0).all()
    # nearest resampling moves a few pixels of the rim (~63 px long) by one pixel at most
    assert ((out - disc).abs().sum(dim=(1, 2, 3)) <= 0.1 * disc.sum()).all()
    assert radius[(out > 0).any(dim=0)[0]].max() <= 11


def test_sector_occlusion_removes_its_share_of_azimuth() -> None:
    # sector 0..90 deg from forward (up) toward the left: the upper-left quadrant of the image
    sector = sector_masks(torch.tensor([[0.0, 90.0], [0.0, 0.0], [315.0, 90.0]]), 10, 10)
    assert sector[0, :5, :5].all() and not sector[0, 5:].any() and not sector[0, :, 5:].any()
    assert not sector[1].any()  # width 0: nothing occluded
    assert sector[2, 0, 4] and sector[2, 0, 5] and not sector[2, 9, 4]  # wraps through 0 deg
    cfg = AugmentConfig(mask_probability=0.0, shift_px=0.0, rotate_deg=0.0,
                        occlusion_probability=1.0, occlusion_deg=180.0)  # fmt: skip
    p = draw(cfg, 400, 32, 32, torch.Generator().manual_seed(2))
    assert p.occlusion is not None and p[:3].occlusion is not None
    lost = 1 - apply(torch.ones(400, 1, 32, 32), p).mean(dim=(1, 2, 3))
    # each image loses its sector's share of the circle: width / 360 (square corners aside)
    torch.testing.assert_close(lost, p.occlusion[:, 1] / 360.0, atol=0.04, rtol=0.0)
    assert draw(AugmentConfig(), 3, 8, 8, torch.Generator()).occlusion is None
