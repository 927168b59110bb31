"""A change objective learned from the map season alone: per-cell features that move with
change and stay put under nuisance.

The localizer is trained to be *invariant* to what differs between visits, changes included,
so its features compare a live image with its map twins about as well untrained as trained
(issue 19). Here a network is trained for the comparison itself, with no query season and no
truth: the map season's several traversals of every place give the real nuisance (offsets,
sensor noise, pedestrians, occlusion), and objects moved between map images
(:mod:`diagnosis.evidence.bev_paste`) give the changes.

Per step, an anchor map image ``A`` and its partner ``B`` (the nearest image of *another*
traversal, warped into ``A``'s frame as a map twin is; ``pairs="self"``: ``A`` itself, the
ablation without the cross-traversal pull), ``A`` with objects pasted in and cut out, either
side with seasonal nuisance (:mod:`diagnosis.evidence.nuisance`). With unit features
``f`` per cell and ``d`` their squared distance matched within ``tolerance_m`` (the evidence's
own :func:`~diagnosis.evidence.registry.feature_distance`):

    L = mean_{unchanged occupied cells} d  +  mean_{changed cells} max(0, margin - d)

(the pull, the push; the pasted objects' shadows count as neither). The network is its own
small CNN (``backbone="own"``, stride 2: 1.2 m cells at the cpu preset) or a head on the
localizer's feature maps at ``level`` (``backbone="head"``, the localizer frozen).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from diagnosis.evidence.bev_paste import BEVPasteConfig, object_crops, paste_bev_changes
from diagnosis.evidence.nuisance import NuisanceConfig, seasonal_nuisance
from diagnosis.evidence.registry import feature_distance
from diagnosis.evidence.twin import twin_candidates, warp_to_live
from diagnosis.localizer.protocol import FeatureLocalizer
from toolkit.core.config import check_fields, param, to_dict
from toolkit.core.errors import ConfigError
from toolkit.core.runfolder import Overwrite, open_run
from toolkit.image.stacks import ImageStack
from toolkit.learn.checkpoint import load_checkpoint, save_checkpoint
from toolkit.learn.runtime import set_seed

log = logging.getLogger(__name__)

CHANGE_NET_KIND = "change-net"
WEIGHTS = "change.safetensors"


@dataclass(frozen=True)
class ChangeNetConfig:
    backbone: Literal["own", "head"] = param(
        "own", "own (a small CNN on the BEV image) or head (on the localizer's feature maps)"
    )
    level: int = param(0, "head: the localizer's feature map it reads", ">= 0")
    channels: int = param(16, "hidden channels (own: doubled after the first layer)", ">= 1")
    dim: int = param(16, "feature channels compared per cell", ">= 1")
    pairs: Literal["cross", "self"] = param(
        "cross", "partner of an anchor: another traversal's image (cross) or itself (self)"
    )
    push: bool = param(True, "push pasted and cut objects' cells apart")
    nuisance: bool = param(True, "seasonal nuisance on either side of a pair")
    margin: float = param(1.0, "push margin of the squared unit distance (in [0, 4])", "> 0")
    tolerance_m: float = param(
        0.0, "shift a feature is matched within in training [m] (0: the same cell; faster)", ">= 0"
    )
    max_pair_m: float = param(3.0, "farthest partner from an anchor [m]", "> 0")
    steps: int = param(150, "optimiser steps", ">= 1")
    batch: int = param(8, "pairs per step", ">= 1")
    lr: float = param(2e-3, "Adam learning rate", "> 0")
    donors: int = param(200, "map images objects are taken from", ">= 1")
    seed: int = param(0, "seed of the pairs, pastes, nuisance and weights", ">= 0")
    paste: BEVPasteConfig = field(default_factory=BEVPasteConfig)
    season: NuisanceConfig = field(default_factory=NuisanceConfig)

    def __post_init__(self) -> None:
        check_fields(self)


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
        if config.backbone == "own":  # stride 2 first: 1.2 m cells at the cpu preset
            layers = [*_block(in_channels, c, stride=2), *_block(c, 2 * c),
                      *_block(2 * c, 2 * c, padding=2, dilation=2)]  # fmt: skip
            self.body = nn.Sequential(*layers, nn.Conv2d(2 * c, d, 1))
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


def training_pairs(stack: ImageStack, config: ChangeNetConfig) -> tuple[np.ndarray, np.ndarray]:
    """``(anchors, partners)`` int64 ``[N]``: map images the localizer is built from
    (:func:`~diagnosis.evidence.twin.twin_candidates`), each with the nearest image of another
    traversal within ``max_pair_m`` (``pairs="self"``: itself)."""
    cand = twin_candidates(stack.traversals, stack.places)
    if config.pairs == "self":
        return cand, cand.copy()
    xy, trav = stack.xy[cand], stack.traversals[cand]
    anchors, partners = [], []
    for i, p in enumerate(cand):
        d = np.linalg.norm(xy - xy[i], axis=1)
        d[trav == trav[i]] = np.inf
        j = int(np.argmin(d))
        if d[j] <= config.max_pair_m:
            anchors.append(p)
            partners.append(cand[j])
    if not anchors:
        raise ConfigError(
            f"{stack.path}: no two traversals pass within {config.max_pair_m} m of each other: "
            "the change objective needs a map season driven more than once"
        )
    return np.asarray(anchors, np.int64), np.asarray(partners, np.int64)


def _batch(
    stack: ImageStack, anchors: np.ndarray, partners: np.ndarray, crops: list[np.ndarray],
    config: ChangeNetConfig, rng: np.random.Generator,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:  # fmt: skip
    """A, B ``[n, C, H, W]``, changed and ignored pixels bool ``[n, H, W]``."""
    a = stack.float_images(anchors)
    b = warp_to_live(
        torch.from_numpy(stack.float_images(partners)), stack.poses[partners],
        stack.poses[anchors], stack.bev.resolution_m if stack.bev else 1.0,
    ).numpy()  # fmt: skip
    changed = np.zeros((len(a), *a.shape[2:]), dtype=bool)
    ignore = np.zeros_like(changed)
    for k in range(len(a)):
        if config.push:
            pasted = paste_bev_changes(a[k], crops, config.paste, rng)
            a[k], changed[k], ignore[k] = pasted.image, pasted.changed, pasted.ignore
        if config.nuisance:
            if rng.random() < 0.5:
                a[k] = seasonal_nuisance(a[k], config.season, rng)
            if rng.random() < 0.5:
                b[k] = seasonal_nuisance(b[k], config.season, rng)
    t = torch.from_numpy
    return t(a), t(b), t(changed), t(ignore)


def change_loss(
    fa: torch.Tensor, fb: torch.Tensor, occupied: torch.Tensor, changed: torch.Tensor,
    ignore: torch.Tensor, margin: float, tolerance: int,
) -> tuple[torch.Tensor, dict[str, float]]:  # fmt: skip
    """The objective (module docstring) for features ``[n, D, h, w]`` and pixel masks
    ``[n, H, W]`` (pooled to the feature cells: a cell is changed if any pixel is)."""
    s = occupied.shape[-1] // fa.shape[-1]

    def pool(m: torch.Tensor) -> torch.Tensor:
        return F.max_pool2d(m[:, None].float(), s)[:, 0] > 0

    ch, ig, occ = pool(changed), pool(ignore), pool(occupied)
    keep = occ & ~ch & ~ig
    d = feature_distance(fa, fb, tolerance)
    pull = d[keep].mean() if keep.any() else d.sum() * 0
    push = F.relu(margin - d[ch]).mean() if ch.any() else d.sum() * 0
    stats = {"pull": float(pull.detach()), "push": float(push.detach()),
             "gap": float((d[ch].mean() - d[keep].mean()).detach()) if ch.any() and keep.any() else 0.0}  # fmt: skip
    return pull + push, stats


def train_change_net(
    stack: ImageStack, config: ChangeNetConfig, out: str | Path, *, localizer: Any = None,
    overwrite: Overwrite = "stale", progress: bool = False,
) -> Path:  # fmt: skip
    """Train a change network on a map season's image stack; returns its weights file
    (``out/change.safetensors``, a run folder keyed by the configuration, the stack's
    content and, for a head, the localizer). A run of the same key is reused."""
    from diagnosis.change.detect import localizer_identity

    out = Path(out)
    if stack.bev is None:
        raise ConfigError(f"{stack.path}: not a BEV stack; the change objective pastes BEV objects")
    key: dict[str, Any] = {"config": to_dict(config), "map": stack.content}
    if config.backbone == "head":
        key["localizer"] = localizer_identity(localizer)
    with open_run(out, CHANGE_NET_KIND, key, overwrite=overwrite, reads=[stack.path]) as run:
        if run.done:
            return out / WEIGHTS
        run.begin()
        net, stats = _train(stack, config, localizer, progress)
        header = {"config": to_dict(config), "in_channels": net.in_channels,
                  "map_session": stack.session, "final": stats}  # fmt: skip
        save_checkpoint(out / WEIGHTS, {"model": net.state_dict()}, header)
        run.commit()
    return out / WEIGHTS


def _train(
    stack: ImageStack, config: ChangeNetConfig, localizer: Any, progress: bool
) -> tuple[ChangeNet, dict[str, float]]:
    from tqdm.auto import tqdm

    set_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    anchors, partners = training_pairs(stack, config)
    donors = np.sort(rng.choice(anchors, min(config.donors, len(anchors)), replace=False))
    crops = object_crops(stack.float_images(donors), config.paste, rng)
    probe = torch.from_numpy(stack.float_images(anchors[:1]))
    channels = stack.shape[0]
    if config.backbone == "head":
        if not isinstance(localizer, FeatureLocalizer):
            raise ConfigError("a head change network reads a localizer's feature maps: give one")
        channels = int(localizer.feature_maps(probe)[config.level].shape[1])
    net = ChangeNet(config, channels)
    res = stack.bev.resolution_m if stack.bev else 1.0
    with torch.no_grad():
        cell_m = res * probe.shape[-1] / net(probe, localizer).shape[-1]
    tolerance = int(config.tolerance_m // cell_m + 1e-9)
    opt = torch.optim.Adam(net.parameters(), lr=config.lr)
    net.train()
    start, stats = time.perf_counter(), dict[str, float]()
    for _ in tqdm(range(config.steps), desc="change net", disable=not progress):
        pick = rng.integers(len(anchors), size=config.batch)
        a, b, changed, ignore = _batch(stack, anchors[pick], partners[pick], crops, config, rng)
        occupied = (a.amax(1) > 0) | (b.amax(1) > 0)
        loss, stats = change_loss(
            net(a, localizer), net(b, localizer), occupied, changed, ignore, config.margin,
            tolerance,
        )  # fmt: skip
        opt.zero_grad()
        loss.backward()
        opt.step()
    net.eval()
    log.info("change net: %d steps in %.1f s, last %s", config.steps,
             time.perf_counter() - start, stats)  # fmt: skip
    return net, stats


def load_change_net(path: str | Path) -> ChangeNet:
    """A change network from :func:`train_change_net`'s weights file (no pickle), eval mode."""
    from toolkit.core.config import from_dict

    states, header = load_checkpoint(path)
    config = from_dict(ChangeNetConfig, header["config"])
    net = ChangeNet(config, int(header["in_channels"]))
    net.load_state_dict(states["model"])
    return net.eval()
