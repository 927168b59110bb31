"""Occlusion sensitivity of the descriptor (seed 002, Fig. 6 and IV-C).

Slide a ``patch_px`` square occluder (seed 002: 16 x 16) over the image with ``stride_px``,
embed every occluded copy and record how far the descriptor moves: ``1 - cos(Z, Z_occluded)``
(default; our descriptors are unit vectors, so this is half the squared L2 shift) or the L2
norm of the difference. The coarse map ``[H' x W']`` has one value per occluder position;
the image-size map gives each pixel the mean shift of the occluder positions that covered it,
so a region the descriptor relies on lights up where it is, at any stride.

All occluded copies are embedded in chunks of ``batch_size`` (one forward per chunk).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
import torch.nn.functional as F

from retrieval.descriptor import Descriptor
from retrieval.embed import as_device
from toolkit.core.config import param
from toolkit.image.masks import window_masks


@dataclass(frozen=True)
class OcclusionConfig:
    patch_px: int = param(16, "side of the square occluder [px] (seed 002: 16)")
    stride_px: int = param(8, "step between occluder positions [px]")
    fill: float = param(0.0, "value written under the occluder (0 = empty BEV cell)")
    metric: Literal["cosine", "l2"] = param("cosine", "descriptor shift: 1 - cosine, or L2")
    batch_size: int = param(64, "occluded copies per forward pass")

    def __post_init__(self) -> None:
        if self.patch_px < 1 or self.stride_px < 1 or self.batch_size < 1:
            raise ValueError("patch_px, stride_px and batch_size must be >= 1")
        if self.metric not in ("cosine", "l2"):
            raise ValueError(f"unknown metric {self.metric!r}; use cosine or l2")


@dataclass(frozen=True)
class OcclusionMap:
    """Attributes:
    coarse: float32 ``[H' x W']`` shift per occluder position (row = top offset).
    heatmap: float32 ``[H x W]`` mean shift of the positions covering each pixel.
    tops, lefts: int64 ``[H']``, ``[W']`` occluder offsets [px].
    """

    coarse: np.ndarray
    heatmap: np.ndarray
    tops: np.ndarray
    lefts: np.ndarray


def occluder_offsets(size: int, patch: int, stride: int) -> np.ndarray:
    """Offsets ``0, stride, ...`` and one flush with the border: every pixel is covered."""
    if patch >= size:
        return np.zeros(1, dtype=np.int64)
    offsets = np.arange(0, size - patch + 1, stride, dtype=np.int64)
    if offsets[-1] != size - patch:
        offsets = np.append(offsets, size - patch)
    return offsets


@torch.no_grad()
def occlusion_map(
    model: Descriptor,
    image: torch.Tensor | np.ndarray,
    config: OcclusionConfig | None = None,
    *,
    device: str | torch.device = "cpu",
) -> OcclusionMap:
    """Occlusion sensitivity of ``model``'s descriptor for one image.

    Args:
        model: ``G`` (any module whose ``embed`` maps ``[B x C x H x W]`` to ``[B x D]``).
        image: float ``[C x H x W]`` in ``[0, 1]`` (or uint8).
        config: occluder size, stride, fill, metric, chunk size.
    Returns:
        :class:`OcclusionMap` (coarse ``[H' x W']`` and image-size ``[H x W]``).
    """
    config = config or OcclusionConfig()
    device = as_device(device)
    x = torch.as_tensor(np.asarray(image) if not isinstance(image, torch.Tensor) else image)
    if x.ndim != 3:
        raise ValueError(f"expected one image [C, H, W], got {list(x.shape)}")
    x = (x.float() / 255.0 if x.dtype == torch.uint8 else x.float()).to(device)
    _, h, w = x.shape
    tops = occluder_offsets(h, config.patch_px, config.stride_px)
    lefts = occluder_offsets(w, config.patch_px, config.stride_px)
    ph, pw = min(config.patch_px, h), min(config.patch_px, w)
    grid = np.stack(np.meshgrid(tops, lefts, indexing="ij"), -1).reshape(-1, 2)
    windows = torch.from_numpy(
        np.concatenate([grid, np.tile([[ph, pw]], (len(grid), 1))], axis=1)
    ).long()
    was_training = model.training
    model.eval().to(device)
    z0 = model.embed(x[None])
    shifts = []
    for s in range(0, len(windows), config.batch_size):
        inside = window_masks(windows[s : s + config.batch_size], h, w, device)[:, None]
        copies = torch.where(inside, torch.full_like(x, config.fill)[None], x[None])
        z = model.embed(copies)
        if config.metric == "cosine":
            shifts.append((1.0 - F.cosine_similarity(z, z0, dim=1)).clamp(min=0.0))
        else:
            shifts.append((z - z0).norm(dim=1))
    model.train(was_training)
    shift = torch.cat(shifts).float().cpu().numpy()
    coarse = shift.reshape(len(tops), len(lefts))
    total = np.zeros((h, w), dtype=np.float64)
    count = np.zeros((h, w), dtype=np.float64)
    for (top, left), value in zip(grid, shift):  # bookkeeping only: one slice add per position
        total[top : top + ph, left : left + pw] += value
        count[top : top + ph, left : left + pw] += 1
    heat = (total / np.maximum(count, 1)).astype(np.float32)
    return OcclusionMap(coarse.astype(np.float32), heat, tops, lefts)


def occlusion_heatmap(
    model: Descriptor,
    image: torch.Tensor | np.ndarray,
    config: OcclusionConfig | None = None,
    *,
    device: str | torch.device = "cpu",
) -> np.ndarray:
    """The image-size heatmap float32 ``[H x W]`` of :func:`occlusion_map`."""
    return occlusion_map(model, image, config, device=device).heatmap


def plot_occlusion(
    image: np.ndarray | torch.Tensor,
    heatmap: np.ndarray,
    ax: Any = None,
    *,
    alpha: float = 0.5,
    title: str | None = None,
) -> Any:
    """Draw ``image`` (``[C x H x W]`` or ``[H x W]``) with ``heatmap`` ``[H x W]`` over it.

    Returns the matplotlib ``Figure`` (a new one when ``ax`` is None; no pyplot state is
    touched, so it works headless and in notebooks alike).
    """
    from matplotlib.figure import Figure

    img = np.asarray(image.cpu() if isinstance(image, torch.Tensor) else image, dtype=np.float32)
    if img.ndim == 3:
        img = img[0] if img.shape[0] == 1 else np.moveaxis(img, 0, -1)
    if img.shape[:2] != heatmap.shape:
        raise ValueError(f"image {img.shape[:2]} and heatmap {heatmap.shape} differ in size")
    if ax is None:
        fig = Figure(figsize=(4, 4))
        ax = fig.add_subplot()
    fig = ax.figure
    ax.imshow(img, cmap="gray" if img.ndim == 2 else None)
    shown = ax.imshow(heatmap, cmap="inferno", alpha=alpha)
    fig.colorbar(shown, ax=ax, fraction=0.046, pad=0.04, label="descriptor shift")
    ax.set_axis_off()
    if title:
        ax.set_title(title)
    return fig
