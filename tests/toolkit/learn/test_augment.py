"""Training augmentation: drawn parameters, masks and the identity, scaled window sides."""

from __future__ import annotations

import pytest
import torch

from toolkit.learn.augment import AugmentConfig, apply, draw, scaled_sides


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
