"""Masked queries' windows and masks, generated on the device (torch).

A window is ``(top, left, height, width)`` in pixels. Two mask modes (DESIGN "Masked queries"):

* ``keep`` (seed 000's RoI; seed 001's narrower-FoV weak feature map): everything outside the
  window is zeroed; the window is the *evidence region*.
* ``erase`` (seed 001 literal): the window is zeroed; its complement is the evidence region.

The same windows train the localizers (:mod:`toolkit.learn.augment`) and query them in diagnosis,
so an unchanged masked region still localizes. This module sits in ``toolkit`` because both
``retrieval`` and ``diagnosis`` use it.
"""

from __future__ import annotations

from typing import Literal

import torch

MaskMode = Literal["keep", "erase"]
MASK_MODES: tuple[MaskMode, ...] = ("keep", "erase")


def check_mode(mode: str) -> MaskMode:
    if mode not in MASK_MODES:
        raise ValueError(f"unknown mask mode {mode!r}; use one of {MASK_MODES}")
    return mode  # type: ignore[return-value]


def random_windows(
    n: int, height: int, width: int, side: int, generator: torch.Generator
) -> torch.Tensor:
    """``n`` square windows of ``side`` px placed uniformly inside an ``height x width`` image.

    Returns:
        int64 ``[n, 4]`` (top, left, height, width); ``side`` is clipped to the image.
    """
    if side < 1:
        raise ValueError(f"window side must be >= 1 px, got {side}")
    h, w = min(side, height), min(side, width)
    top = torch.randint(0, height - h + 1, (n,), generator=generator)
    left = torch.randint(0, width - w + 1, (n,), generator=generator)
    return torch.stack([top, left, torch.full_like(top, h), torch.full_like(left, w)], dim=1)


def roi_layout(height: int, width: int) -> torch.Tensor:
    """The 24 fixed RoI candidates of domain-shift localization (seed 000, Fig. 5).

    Our documented layout: the 16 tiles of a 4 x 4 grid, then 8 half-size windows placed at
    offsets ``{0, 1/4, 1/2}`` of the image in each axis, leaving out the centred one (it holds
    the sensor's own blind spot). Returns int64 ``[24, 4]`` (top, left, height, width).
    """
    th, tw = height // 4, width // 4
    tiles = [(r * th, c * tw, th, tw) for r in range(4) for c in range(4)]
    hh, hw = height // 2, width // 2
    offsets = [(r, c) for r in range(3) for c in range(3) if (r, c) != (1, 1)]
    halves = [(r * th, c * tw, hh, hw) for r, c in offsets]
    return torch.tensor(tiles + halves, dtype=torch.int64)


def window_masks(
    windows: torch.Tensor, height: int, width: int, device: torch.device | str | None = None
) -> torch.Tensor:
    """bool ``[M, H, W]``: True inside each window (built by broadcasting, no loops)."""
    windows = windows.to(device)
    rows = torch.arange(height, device=windows.device)
    cols = torch.arange(width, device=windows.device)
    top, left, h, w = (windows[:, k] for k in range(4))
    in_rows = (rows[None] >= top[:, None]) & (rows[None] < (top + h)[:, None])
    in_cols = (cols[None] >= left[:, None]) & (cols[None] < (left + w)[:, None])
    return in_rows[:, :, None] & in_cols[:, None, :]


def evidence_masks(inside: torch.Tensor, mode: MaskMode) -> torch.Tensor:
    """bool ``[M, H, W]``: the pixels a query's answer speaks about (see module docstring)."""
    return inside if check_mode(mode) == "keep" else ~inside


def apply_masks(images: torch.Tensor, inside: torch.Tensor, mode: MaskMode) -> torch.Tensor:
    """Masked copies: images ``[B, C, H, W]`` x masks ``[M, H, W]`` -> ``[B, M, C, H, W]``."""
    keep = evidence_masks(inside, mode).to(images.dtype)
    return images[:, None] * keep[None, :, None]
