"""The change network's architecture and what it reads (:mod:`diagnosis.evidence.learn_change`
trains it): a small CNN of its own on the BEV images, or a head on a localizer's feature maps;
``compare="joint"``, one network reading a live image with its map views and their free space.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import torch
from torch import nn

from diagnosis.localizer.protocol import FeatureLocalizer
from toolkit.core.errors import ConfigError

if TYPE_CHECKING:
    from diagnosis.evidence.learn_change import ChangeNetConfig


def _block(a: int, b: int, **conv: Any) -> list[nn.Module]:
    return [nn.Conv2d(a, b, 3, padding=conv.pop("padding", 1), **conv), nn.GroupNorm(4, b),
            nn.ReLU(inplace=True)]  # fmt: skip


class ChangeNet(nn.Module):
    """Per-cell change features ``[B, dim, h, w]`` of BEV images ``[B, C, H, W]``."""

    def __init__(self, config: ChangeNetConfig, in_channels: int) -> None:
        super().__init__()
        self.config = config
        self.in_channels = in_channels
        c, d = config.channels, config.dim
        joint = config.compare == "joint"  # reads the live image and a twin stacked
        reads = in_channels * (3 if joint else 1) + (2 if joint and config.visibility else 0)
        if config.backbone == "own":  # stride 2 first: 1.2 m cells at the cpu preset
            layers = [*_block(reads, c, stride=2), *_block(c, 2 * c),
                      *_block(2 * c, 2 * c, padding=2, dilation=2)]  # fmt: skip
            self.body = nn.Sequential(*layers, nn.Conv2d(2 * c, 1 if joint else d, 1))
        else:
            self.body = nn.Sequential(
                nn.Conv2d(in_channels, c, 1), nn.GroupNorm(4, c), nn.ReLU(inplace=True),
                *_block(c, c), nn.Conv2d(c, d, 1),
            )  # fmt: skip

    def inputs(self, images: torch.Tensor, localizer: Any = None) -> torch.Tensor:
        """What the body reads: the images (own) or the localizer's features (head)."""
        if self.config.backbone == "own":
            return images
        if not isinstance(localizer, FeatureLocalizer):
            raise ConfigError("a head change network reads a localizer's feature maps: give one")
        with torch.no_grad():
            x = localizer.feature_maps(images)[self.config.level]
        if x.shape[1] != self.in_channels:
            raise ConfigError(
                f"this change head was trained on {self.in_channels}-channel features; the "
                f"localizer's level {self.config.level} has {x.shape[1]}: not its localizer"
            )
        return x

    def forward(self, images: torch.Tensor, localizer: Any = None) -> torch.Tensor:
        return self.body(self.inputs(images, localizer).float())

    def joint_logits(self, inputs: torch.Tensor) -> torch.Tensor:
        """``compare="joint"``: change logits ``[B, h, w]`` of :func:`joint_inputs`."""
        return self.body(inputs)[:, 0]


def joint_inputs(
    live: torch.Tensor, views: torch.Tensor, free: tuple[torch.Tensor, torch.Tensor] | None,
    valid: torch.Tensor | None = None,
) -> torch.Tensor:  # fmt: skip
    """What a joint change network reads, ``[B, 3C (+ 2), H, W]``: the live images ``[B, C, H,
    W]``, the mean and the maximum of their map views ``[B, K, C, H, W]`` (in the live frames;
    ``valid`` bool ``[B, K]``: the views there are, default all), and with ``free`` what the
    live sensor saw free (bool ``[B, H, W]``) and the share of the views' own sensors that did
    (bool ``[B, K, H, W]``). Summaries, so any number of views reads the same way."""
    w = torch.ones(views.shape[:2]) if valid is None else valid.float()
    n = w.sum(1).clamp_min(1)[:, None, None, None]
    wv = w[:, :, None, None, None]
    views = views.float()
    parts = [live.float(), (views * wv).sum(1) / n, (views * wv).amax(1)]  # images are >= 0
    if free is not None:
        live_free, views_free = free
        share = (views_free.float() * w[:, :, None, None]).sum(1, keepdim=True) / n
        parts += [live_free[:, None].float(), share]
    return torch.cat(parts, dim=1)
