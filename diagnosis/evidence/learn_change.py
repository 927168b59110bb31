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

``compare="joint"`` learns the comparison itself instead of features to compare. One network
reads the anchor together with its partners (the nearest image of each of ``views`` other
traversals, summarised as their mean and maximum, so a live image reads its twins the same
way) and, with ``visibility``, what the anchor's sensor and the partners' own sensors saw free
(:mod:`diagnosis.evidence.visibility`); it scores each cell, trained with binary cross-entropy
on the same pasted changes (changed and unchanged occupied cells weighted equally). A feature
distance cannot tell an object the map never saw (occluded, out of range) from one that was
not there; the free space can, and a joint network can weigh it against the images.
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

from diagnosis.evidence.bev_paste import BEVPasteConfig, object_crops, paste_bev_changes
from diagnosis.evidence.change_net import ChangeNet, joint_inputs
from diagnosis.evidence.nuisance import NuisanceConfig, seasonal_nuisance
from diagnosis.evidence.registry import feature_distance
from diagnosis.evidence.twin import twin_candidates, warp_to_live
from diagnosis.evidence.visibility import seen_free, twin_seen_free
from diagnosis.localizer.protocol import FeatureLocalizer
from toolkit.core.config import check_fields, key_dict, param, to_dict
from toolkit.core.errors import ConfigError
from toolkit.core.runfolder import Overwrite, open_run
from toolkit.image.stacks import ImageStack
from toolkit.learn.checkpoint import load_checkpoint, save_checkpoint
from toolkit.learn.runtime import set_seed

log = logging.getLogger(__name__)

CHANGE_NET_KIND = "change-net"

#: fields added after change networks were first trained: left out of the run key at their
#: defaults, so networks trained before them still resume (toolkit.core.config.key_dict)
LATE_FIELDS = ("compare", "visibility", "views", "jitter_m", "jitter_deg")
WEIGHTS = "change.safetensors"


@dataclass(frozen=True)
class ChangeNetConfig:
    backbone: Literal["own", "head"] = param(
        "own", "own (a small CNN on the BEV image) or head (on the localizer's feature maps)"
    )
    level: int = param(0, "head: the localizer's feature map it reads", ">= 0")
    compare: Literal["features", "joint"] = param(
        "features",
        "features (each image's, compared by distance: the contrastive objective) "
        "or joint (one network reads a live image and a twin together and scores each cell)",
    )
    visibility: bool = param(
        True, "joint: also reads what the live sensor and the map views' own sensors saw free"
    )
    views: int = param(
        1, "map views a pair holds (joint: read at once; features: 1, the nearest)", ">= 1"
    )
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
    jitter_m: float = param(
        0.0, "a partner is warped from its pose moved by up to this [m] (registration error)",
        ">= 0",
    )  # fmt: skip
    jitter_deg: float = param(0.0, "... and turned by up to this [deg]", ">= 0")
    steps: int = param(150, "optimiser steps", ">= 1")
    batch: int = param(8, "pairs per step", ">= 1")
    lr: float = param(2e-3, "Adam learning rate", "> 0")
    donors: int = param(200, "map images objects are taken from", ">= 1")
    seed: int = param(0, "seed of the pairs, pastes, nuisance and weights", ">= 0")
    paste: BEVPasteConfig = field(default_factory=BEVPasteConfig)
    season: NuisanceConfig = field(default_factory=NuisanceConfig)

    def __post_init__(self) -> None:
        check_fields(self)
        if self.compare == "joint" and self.backbone != "own":
            raise ConfigError("a joint change network reads the BEV images: backbone own")
        if self.compare == "features" and self.views != 1:
            raise ConfigError("a features change network compares one map view a pair: views 1")


#: named settings (``mapdiag train-change --preset``): the contrastive features network, and the
#: joint network (4 views, up to 6 objects pasted in and 6 cut out, 1200 steps: seed 0 WI->SP,
#: cell mAP 0.705 / 0.732 / 0.746 at 2 / 4 / 6 objects each and 600 / 600 / 1200 steps, 0.732 at
#: 8 objects, 0.736 at 2400 steps; the features network 0.665)
CHANGE_NET_PRESETS: dict[str, dict[str, Any]] = {
    "features": {},
    "joint": {"compare": "joint", "views": 4, "steps": 1200, "paste": {"added": 6, "removed": 6}},
}


def preset_config(name: str, **overrides: Any) -> ChangeNetConfig:
    """The :data:`CHANGE_NET_PRESETS` entry ``name`` as a config, ``overrides`` on top."""
    from toolkit.core.config import from_dict

    return from_dict(ChangeNetConfig, {**CHANGE_NET_PRESETS[name], **overrides})


def training_pairs(stack: ImageStack, config: ChangeNetConfig) -> tuple[np.ndarray, np.ndarray]:
    """``(anchors [N], partners [N, V])`` int64: map images the localizer is built from
    (:func:`~diagnosis.evidence.twin.twin_candidates`) with their :func:`traversal_partners`
    (``V = config.views``; ``pairs="self"``: each image itself)."""
    cand = twin_candidates(stack.traversals, stack.places)
    if config.pairs == "self":
        return cand, cand[:, None].copy()
    rows = traversal_partners(
        stack.xy[cand], stack.traversals[cand], config.views, config.max_pair_m
    )
    keep = rows[:, 0] >= 0
    if not keep.any():
        raise ConfigError(
            f"{stack.path}: no two traversals pass within {config.max_pair_m} m of each other: "
            "the change objective needs a map season driven more than once"
        )
    return cand[keep], np.where(rows[keep] >= 0, cand[rows[keep]], -1)


def traversal_partners(
    xy: np.ndarray, traversals: np.ndarray, views: int, max_m: float
) -> np.ndarray:
    """int64 ``[N, views]``: for each of ``N`` images (positions ``xy [N, 2]``), the nearest
    image of each of its ``views`` nearest *other* traversals within ``max_m``, nearest first
    (row indices; -1 where fewer traversals pass by)."""
    out = np.full((len(xy), views), -1, dtype=np.int64)
    for i in range(len(xy)):
        d = np.linalg.norm(xy - xy[i], axis=1)
        d[traversals == traversals[i]] = np.inf
        seen: set[int] = set()
        for j in np.argsort(d, kind="stable").tolist():
            if d[j] > max_m or len(seen) == views:
                break
            if int(traversals[j]) not in seen:
                out[i, len(seen)] = j
                seen.add(int(traversals[j]))
    return out


@dataclass
class Batch:
    """One training step's pairs: anchors ``a`` ``[n, C, H, W]`` (objects pasted in and cut
    out), their partners ``b`` ``[n, V, C, H, W]`` in the anchors' frames (zeros where
    ``valid`` ``[n, V]`` is False), changed and ignored (shadow) pixels bool ``[n, H, W]``."""

    a: torch.Tensor
    b: torch.Tensor
    valid: torch.Tensor
    changed: torch.Tensor
    ignore: torch.Tensor
    poses: np.ndarray  # [n, V, 4, 4]: the poses the partners were warped from (jittered)
    #: joint with visibility: what the anchors' sensors ``[n, H, W]`` and the partners' own
    #: sensors (warped into the anchors' frames, ``[n, V, H, W]``) saw free, as the evidence
    #: reads them
    free: tuple[torch.Tensor, torch.Tensor] | None = None


def _batch(
    stack: ImageStack, anchors: np.ndarray, partners: np.ndarray, crops: list[np.ndarray],
    config: ChangeNetConfig, rng: np.random.Generator,
) -> Batch:  # fmt: skip
    """The :class:`Batch` of ``anchors [n]`` and ``partners [n, V]``."""
    res = stack.bev.resolution_m if stack.bev else 1.0
    a = stack.float_images(anchors)
    valid = partners >= 0
    poses = np.asarray(stack.poses)[np.where(valid, partners, anchors[:, None])]
    if config.jitter_m > 0 or config.jitter_deg > 0:
        poses = poses @ _jitter(poses.shape[:2], config.jitter_m, config.jitter_deg, rng)
    b = np.zeros((*partners.shape, *a.shape[1:]), dtype=a.dtype)
    reads_free = config.compare == "joint" and config.visibility
    views_free = torch.zeros((*partners.shape, *a.shape[2:]), dtype=torch.bool)
    for v in range(partners.shape[1]):
        ok = valid[:, v]
        if ok.any():
            raw = torch.from_numpy(stack.float_images(partners[ok, v]))
            b[ok, v] = warp_to_live(raw, poses[ok, v], stack.poses[anchors[ok]], res).numpy()
            if reads_free:
                views_free[torch.from_numpy(ok), v] = twin_seen_free(
                    raw, poses[ok, v], stack.poses[anchors[ok]], res
                )
    changed = np.zeros((len(a), *a.shape[2:]), dtype=bool)
    ignore = np.zeros_like(changed)
    for k in range(len(a)):
        if config.push:
            pasted = paste_bev_changes(a[k], crops, config.paste, rng)
            a[k], changed[k], ignore[k] = pasted.image, pasted.changed, pasted.ignore
        if config.nuisance:
            if rng.random() < 0.5:
                a[k] = seasonal_nuisance(a[k], config.season, rng)
            for v in np.flatnonzero(valid[k]).tolist():
                if rng.random() < 0.5:
                    b[k, v] = seasonal_nuisance(b[k, v], config.season, rng)
    t = torch.from_numpy
    free = (seen_free(t(a), res), views_free) if reads_free else None
    return Batch(t(a), t(b), t(valid), t(changed), t(ignore), poses, free)


def _jitter(
    shape: tuple[int, ...], max_m: float, max_deg: float, rng: np.random.Generator
) -> np.ndarray:
    """float64 ``[*shape, 4, 4]``: rigid motions in the sensor's plane, a shift of up to
    ``max_m`` along each axis and a turn of up to ``max_deg``, uniform."""
    shift = rng.uniform(-max_m, max_m, (*shape, 2))
    yaw = np.deg2rad(rng.uniform(-max_deg, max_deg, shape))
    out = np.broadcast_to(np.eye(4), (*shape, 4, 4)).copy()
    out[..., 0, 0], out[..., 0, 1] = np.cos(yaw), -np.sin(yaw)
    out[..., 1, 0], out[..., 1, 1] = np.sin(yaw), np.cos(yaw)
    out[..., :2, 3] = shift
    return out


def _cells(
    cells: int, occupied: torch.Tensor, changed: torch.Tensor, ignore: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixel masks ``[n, H, W]`` pooled to ``cells`` feature cells a side (a cell is changed if
    any pixel is): ``(changed, unchanged occupied)`` cells, shadows in neither."""
    s = occupied.shape[-1] // cells

    def pool(m: torch.Tensor) -> torch.Tensor:
        return F.max_pool2d(m[:, None].float(), s)[:, 0] > 0

    ch, ig, occ = pool(changed), pool(ignore), pool(occupied)
    return ch, occ & ~ch & ~ig


def joint_loss(
    logits: torch.Tensor, occupied: torch.Tensor, changed: torch.Tensor, ignore: torch.Tensor
) -> tuple[torch.Tensor, dict[str, float]]:
    """``compare="joint"``: binary cross-entropy of cell logits ``[n, h, w]``, the changed and
    the unchanged occupied cells weighted equally (changes are rare)."""
    ch, keep = _cells(logits.shape[-1], occupied, changed, ignore)
    bce = F.binary_cross_entropy_with_logits(logits, ch.float(), reduction="none")
    pull = bce[keep].mean() if keep.any() else logits.sum() * 0
    push = bce[ch].mean() if ch.any() else logits.sum() * 0
    stats = {"pull": float(pull.detach()), "push": float(push.detach()),
             "gap": float((logits[ch].mean() - logits[keep].mean()).detach()) if ch.any() and keep.any() else 0.0}  # fmt: skip
    return pull + push, stats


def change_loss(
    fa: torch.Tensor, fb: torch.Tensor, occupied: torch.Tensor, changed: torch.Tensor,
    ignore: torch.Tensor, margin: float, tolerance: int,
) -> tuple[torch.Tensor, dict[str, float]]:  # fmt: skip
    """The objective (module docstring) for features ``[n, D, h, w]`` and pixel masks
    ``[n, H, W]`` (pooled to the feature cells: a cell is changed if any pixel is)."""
    ch, keep = _cells(fa.shape[-1], occupied, changed, ignore)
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
    key: dict[str, Any] = {"config": key_dict(config, LATE_FIELDS), "map": stack.content}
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
    joint = config.compare == "joint"
    res = stack.bev.resolution_m if stack.bev else 1.0
    with torch.no_grad():
        if joint:
            none = torch.zeros((1, 1, *probe.shape[2:]), dtype=torch.bool)
            free = (none[:, 0], none) if config.visibility else None
            probe_out = net.joint_logits(joint_inputs(probe, probe[:, None], free))
        else:
            probe_out = net(probe, localizer)
        cell_m = res * probe.shape[-1] / probe_out.shape[-1]
    tolerance = int(config.tolerance_m // cell_m + 1e-9)
    opt = torch.optim.Adam(net.parameters(), lr=config.lr)
    net.train()
    start, stats = time.perf_counter(), dict[str, float]()
    for _ in tqdm(range(config.steps), desc="change net", disable=not progress):
        pick = rng.integers(len(anchors), size=config.batch)
        x = _batch(stack, anchors[pick], partners[pick], crops, config, rng)
        occupied = (x.a.amax(1) > 0) | (x.b.amax(dim=(1, 2)) > 0)
        if joint:
            inputs = joint_inputs(x.a, x.b, x.free, x.valid)
            loss, stats = joint_loss(net.joint_logits(inputs), occupied, x.changed, x.ignore)
        else:
            loss, stats = change_loss(
                net(x.a, localizer), net(x.b[:, 0], localizer), occupied, x.changed, x.ignore,
                config.margin, tolerance,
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
