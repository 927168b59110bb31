"""The ``learned`` evidence kind: live images against their map twins through a change network.

The comparison is ``twin-features``' (:func:`diagnosis.evidence.registry.twin_distance`: the
smallest distance over the ``twins`` nearest map views, matched within ``tolerance_m``), but
the features are those of a network trained on the map season to move with change and stay
put under nuisance (:mod:`diagnosis.evidence.learn_change`), read from the weights file
``EvidenceConfig.model``, and a feature is matched within the shift the network was trained
with (its ``tolerance_m``, not the evidence's). A ``head`` network reads the diagnosed localizer's feature maps, an
``own`` one the BEV images. A ``joint`` network (``compare="joint"``) scores each cell itself
from the live image, its map views and what each sensor saw free (:func:`joint_change`); its
change probability takes the distance's place, the seen-through fusion and the window values
unchanged.
"""

from __future__ import annotations

from pathlib import Path

import torch

from diagnosis.change.fusion import FusionConfig
from diagnosis.evidence.learn_change import ChangeNet, joint_inputs, load_change_net
from diagnosis.evidence.registry import (
    Evidence,
    EvidenceConfig,
    EvidenceInputs,
    _free,
    twin_distance,
    twin_scores,
    twin_views,
)
from toolkit.core.config import replace
from toolkit.core.errors import ConfigError

_LOADED: dict[tuple[str, int, int], ChangeNet] = {}


def change_net(path: str | Path) -> ChangeNet:
    """The change network of a weights file, loaded once per file content (size, mtime)."""
    p = Path(path)
    if not str(path):
        raise ConfigError(
            "evidence 'learned' needs the change network: give --wfm-evidence-model "
            "(a change.safetensors trained on the map season)"
        )
    if not p.is_file():
        raise ConfigError(f"{p}: no change network weights file here")
    stat = p.stat()
    key = (str(p.resolve()), stat.st_size, stat.st_mtime_ns)
    if key not in _LOADED:
        _LOADED.clear()
        _LOADED[key] = load_change_net(p)
    return _LOADED[key]


def learned_evidence(x: EvidenceInputs, config: EvidenceConfig, fusion: FusionConfig) -> Evidence:
    """The ``learned`` kind (module docstring): maps ``[B, H, W]``, window values ``[B, M]``."""
    net = change_net(config.model)
    if net.config.backbone == "own" and x.images.shape[1] != net.in_channels:
        raise ConfigError(
            f"{config.model}: trained on {net.in_channels}-channel images, "
            f"these have {x.images.shape[1]}"
        )

    if net.config.compare == "joint":
        return twin_scores(x, config, joint_change(net, x, config))

    def features(images: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return net(images, x.localizer)

    # matched within the shift the network was trained to tell apart (measured on seed 0:
    # the twin-features tolerance of 1.2 m on a network trained at 0 m loses 6% cell mAP)
    return twin_distance(x, replace(config, tolerance_m=net.config.tolerance_m), features)


def joint_change(net: ChangeNet, x: EvidenceInputs, config: EvidenceConfig) -> torch.Tensor:
    """A joint network's change probability per cell ``[B, h, w]``: the live images against
    their ``config.twins`` map views read at once (``views`` > 1), or against each alone, the
    smallest kept (what any of the map's views shows is no change)."""
    views = twin_views(x, config)
    free = None
    if net.config.visibility:
        from diagnosis.evidence.visibility import seen_free

        free = (seen_free(x.images, x.resolution_m), _free(x, config))

    def prob(k: slice) -> torch.Tensor:
        f = None if free is None else (free[0], free[1][:, k])
        with torch.no_grad():
            return torch.sigmoid(net.joint_logits(joint_inputs(x.images, views[:, k], f)))

    if net.config.views > 1:
        return prob(slice(None))
    return torch.stack([prob(slice(k, k + 1)) for k in range(views.shape[1])]).amin(0)
