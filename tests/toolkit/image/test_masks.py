"""Masked queries' windows and masks: the RoI layout, window masks, keep/erase."""

from __future__ import annotations

import pytest
import torch

from toolkit.image.masks import (
    apply_masks,
    check_mode,
    evidence_masks,
    random_windows,
    roi_layout,
    window_masks,
)


def test_roi_layout_of_a_256_image() -> None:
    rois = roi_layout(256, 256)
    assert rois.shape == (24, 4) and rois.dtype == torch.int64
    # 16 tiles of 64 px, row by row ...
    assert rois[0].tolist() == [0, 0, 64, 64] and rois[15].tolist() == [192, 192, 64, 64]
    assert set(rois[:16, 2].tolist()) == {64}
    # ... then 8 half-size windows at offsets 0, 1/4, 1/2, the centred one left out.
    halves = [tuple(r) for r in rois[16:, :2].tolist()]
    assert halves == [
        (0, 0),
        (0, 64),
        (0, 128),
        (64, 0),
        (64, 128),
        (128, 0),
        (128, 64),
        (128, 128),
    ]
    assert (rois[16:, 2:] == 128).all()


def test_window_masks_cover_exactly_their_windows() -> None:
    windows = torch.tensor([[1, 2, 3, 4], [0, 0, 8, 8], [7, 7, 1, 1]])
    masks = window_masks(windows, 8, 8)
    assert masks.shape == (3, 8, 8) and masks.dtype == torch.bool
    assert masks.sum(dim=(1, 2)).tolist() == [12, 64, 1]
    assert masks[0, 1:4, 2:6].all() and masks[2, 7, 7]


def test_keep_and_erase_split_an_image_in_two() -> None:
    images = torch.rand(2, 3, 8, 8) + 0.5
    inside = window_masks(torch.tensor([[2, 2, 4, 4]]), 8, 8)
    keep, erase = apply_masks(images, inside, "keep"), apply_masks(images, inside, "erase")
    assert keep.shape == (2, 1, 3, 8, 8)
    torch.testing.assert_close(keep + erase, images[:, None])
    assert int((keep[0, 0, 0] > 0).sum()) == 16
    assert (evidence_masks(inside, "erase") == ~inside).all()


def test_bad_modes_and_windows_are_refused() -> None:
    with pytest.raises(
        ValueError, match=r"unknown mask mode 'blur'; use one of \('keep', 'erase'\)"
    ):
        check_mode("blur")
    g = torch.Generator().manual_seed(0)
    with pytest.raises(ValueError, match="window side must be >= 1 px, got 0"):
        random_windows(3, 8, 8, 0, g)
    # A side larger than the image is clipped to it.
    assert random_windows(2, 8, 6, 100, g).tolist() == [[0, 0, 8, 6], [0, 0, 8, 6]]
