"""The classifier localizer (seeds 000/001): a CNN place classifier over the place grid.

Backbones by name in :data:`BACKBONES` (``small`` for CPU, ``resnet18``, ``vgg16`` as in the
papers), all taking single- or multi-channel images of any size. Weights come only from a
local file (``weights=PATH``); nothing is ever downloaded.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import torchvision
from torch import nn

from diagnosis.localizer.protocol import check_images
from toolkit.core.config import check_fields, from_dict, param
from toolkit.core.runfolder import file_digest
from toolkit.image.places import PlaceTable
from toolkit.learn.augment import AugmentConfig, rotate_yaw
from toolkit.learn.checkpoint import CheckpointError, load_checkpoint, load_weights_file
from toolkit.learn.inputs import header_inputs, places_record
from toolkit.learn.runtime import INFERENCE_BATCH
from toolkit.learn.splits import SplitConfig
from toolkit.learn.training import TrainConfig, check_trained, resolve_device


@dataclass(frozen=True)
class ClassifierConfig:
    backbone: Literal["small", "resnet18", "vgg16"] = param(
        "small", "network: small (CPU default), resnet18, vgg16 (the papers')"
    )
    width: int = param(32, "small CNN: channels of the first block (doubles per block)", ">= 1")
    norm: Literal["group", "batch"] = param(
        "batch",
        "small CNN normalisation: batch trains ~2x faster per epoch and converges in half the "
        "epochs; group makes N-process CPU training bit-identical to 1 process",
    )
    dropout: float = param(0.3, "dropout probability before the classifier layers", "[0, 1)")
    optimizer: Literal["sgd", "adam"] = param("sgd", "optimizer (the papers: SGD)")
    lr: float = param(1e-2, "learning rate (the papers fine-tune pretrained VGG16 at 1e-4)", "> 0")
    momentum: float = param(0.9, "SGD momentum (the papers: 0.9)", "[0, 1)")
    weight_decay: float = param(5e-4, "L2 weight decay", ">= 0")
    lr_step_epochs: int = param(
        0, "halve the learning rate every N epochs (0: cosine decay)", ">= 0"
    )
    weights: str | None = param(None, "local weights file to start from (never downloaded)")
    train: TrainConfig = field(default_factory=lambda: TrainConfig(epochs=12, batch_size=32))
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    split: SplitConfig = field(default_factory=SplitConfig)

    def __post_init__(self) -> None:
        check_fields(self)


def _norm(kind: str, channels: int) -> nn.Module:
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    return nn.GroupNorm(min(8, channels), channels)


class SmallCNN(nn.Module):
    """A light CPU classifier: a stride-2 5x5 stem, four 3x3 conv blocks, a two-layer head.

    Every block is conv, norm, ReLU and (but the last) 2x2 max pooling; at 128 px the
    features are 4 x 4 x ``8 * width`` (about 55 M multiply-adds per image at width 32). The
    head pools to 4 x 4 before the linear layers, keeping the coarse layout that tells places
    apart (a global average would discard it), whatever the input size.
    """

    def __init__(
        self,
        in_channels: int,
        num_classes: int,
        width: int = 32,
        norm: str = "batch",
        dropout: float = 0.3,
    ) -> None:
        super().__init__()
        layers: list[nn.Module] = [
            nn.Conv2d(in_channels, width, 5, stride=2, padding=2, bias=False),
            _norm(norm, width),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(2),
        ]
        chans = [width, 2 * width, 4 * width, 4 * width, 8 * width]
        for k, (c_in, c_out) in enumerate(itertools.pairwise(chans)):
            layers += [
                nn.Conv2d(c_in, c_out, 3, padding=1, bias=False),
                _norm(norm, c_out),
                nn.ReLU(inplace=True),
            ]
            if k < len(chans) - 2:
                layers.append(nn.MaxPool2d(2))
        self.features = nn.Sequential(*layers)
        self.head = nn.Sequential(
            nn.AdaptiveAvgPool2d(4),
            nn.Flatten(),
            nn.Dropout(dropout),
            nn.Linear(chans[-1] * 16, 256),
            nn.ReLU(inplace=True),
            nn.Dropout(dropout),
            nn.Linear(256, num_classes),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(x))


def _resnet18(in_channels: int, num_classes: int, config: ClassifierConfig) -> nn.Module:
    net = torchvision.models.resnet18(weights=None, num_classes=num_classes)
    net.conv1 = nn.Conv2d(in_channels, 64, 7, stride=2, padding=3, bias=False)
    return net


def _vgg16(in_channels: int, num_classes: int, config: ClassifierConfig) -> nn.Module:
    net = torchvision.models.vgg16(weights=None, num_classes=num_classes)
    net.features[0] = nn.Conv2d(in_channels, 64, 3, padding=1)
    return net


def _small(in_channels: int, num_classes: int, config: ClassifierConfig) -> nn.Module:
    return SmallCNN(in_channels, num_classes, config.width, config.norm, config.dropout)


#: backbone name -> builder(in_channels, num_classes, config).
BACKBONES: dict[str, Callable[[int, int, ClassifierConfig], nn.Module]] = {
    "small": _small,
    "resnet18": _resnet18,
    "vgg16": _vgg16,
}


def state_digest(model: nn.Module) -> str:
    """sha256 of a network's weights and buffers (what identifies an in-memory model)."""
    import hashlib

    digest = hashlib.sha256()
    for name, tensor in sorted(model.state_dict().items()):
        digest.update(name.encode())
        flat = tensor.detach().cpu().contiguous().reshape(-1)
        digest.update(flat.view(torch.uint8).numpy().tobytes())  # any dtype, bf16 included
    return digest.hexdigest()


def build_model(config: ClassifierConfig, in_channels: int, num_classes: int) -> nn.Module:
    """The classifier network, optionally initialised from a local weights file.

    Layers whose shapes differ from the file (first conv for 1-channel input, the classifier
    for a new place list) keep their fresh initialisation; the rest is loaded.
    """
    model = BACKBONES[config.backbone](in_channels, num_classes, config)
    if config.weights:
        loaded = load_weights_file(config.weights)
        own = model.state_dict()
        fitting = {k: v for k, v in loaded.items() if k in own and own[k].shape == v.shape}
        if not fitting:
            raise CheckpointError(f"{config.weights}: no tensor fits the {config.backbone} model")
        model.load_state_dict(fitting, strict=False)
    return model


class ClassifierLocalizer:
    """A trained place classifier behind the localizer protocol.

    Args:
        model: network mapping ``[B, C, H, W]`` to logits ``[B, P]``.
        place_table: the place classes (column ``k`` of the PDV is class ``k``).
        input_shape: ``(C, H, W)``.
        device: where to run.
        batch_size: images per forward pass (bounds memory).
        inputs: what its images must match (:mod:`toolkit.learn.inputs`; default: the shape and
            the place grid).
        source: what identifies it (default: a digest of the weights).
        turns: average the PDV over the image turned by ``k * 360 / turns`` deg, ``k = 0 ..
            turns - 1`` (test-time turns; 2: a traversal driven the other way is localized
            too, issue 17; 1: off). Costs ``turns`` forward passes.
    """

    def __init__(
        self,
        model: nn.Module,
        place_table: PlaceTable,
        input_shape: tuple[int, int, int],
        device: torch.device | str = "cpu",
        batch_size: int = INFERENCE_BATCH,
        *,
        inputs: dict[str, Any] | None = None,
        source: dict[str, Any] | None = None,
        turns: int = 1,
    ) -> None:
        if turns < 1:
            raise ValueError(f"turns must be >= 1, got {turns}")
        self.turns = int(turns)
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.place_table = place_table
        self._input_shape = tuple(int(s) for s in input_shape)
        self.batch_size = batch_size
        default = {"shape": list(self._input_shape), "places": places_record(place_table)}
        self.inputs: dict[str, Any] = inputs or default
        self.source: dict[str, Any] = source or {"weights": state_digest(self.model)}
        if self.turns > 1:  # another localizer: caches keyed on the source must tell
            self.source = {**self.source, "turns": self.turns}

    @property
    def places(self) -> np.ndarray:
        return self.place_table.ids

    @property
    def input_shape(self) -> tuple[int, int, int]:
        return self._input_shape  # type: ignore[return-value]

    @torch.no_grad()
    def logits(self, images: torch.Tensor) -> torch.Tensor:
        check_images(images, self.input_shape)
        outs = [
            self.model(images[i : i + self.batch_size].to(self.device, torch.float32))
            for i in range(0, len(images), self.batch_size)
        ]
        return torch.cat(outs) if outs else torch.zeros(0, len(self.places))

    def predict(self, images: torch.Tensor) -> torch.Tensor:
        """PDV ``[B, P]``: softmax of the logits (the mean over ``turns`` turns)."""
        pdv = torch.softmax(self.logits(images).float(), dim=1).cpu()
        for k in range(1, self.turns):
            turned = rotate_yaw(images, 2 * math.pi * k / self.turns)
            pdv = pdv + torch.softmax(self.logits(turned).float(), dim=1).cpu()
        return pdv / self.turns

    @torch.no_grad()
    def feature_maps(self, images: torch.Tensor) -> list[torch.Tensor]:
        """The convolutional features, finest first (CPU): after each pooling stage and the
        last layer (``small``, ``vgg16``); after the stem and layers 1-4 (``resnet18``)."""
        check_images(images, self.input_shape)
        x = images.to(self.device, torch.float32)
        out: list[torch.Tensor] = []
        if isinstance(self.model, torchvision.models.ResNet):
            m = self.model
            x = m.maxpool(m.relu(m.bn1(m.conv1(x))))
            out.append(x)
            for layer in (m.layer1, m.layer2, m.layer3, m.layer4):
                x = layer(x)
                out.append(x)
            return [t.float().cpu() for t in out]
        layers = list(self.model.features)  # type: ignore[union-attr, arg-type]
        for k, layer in enumerate(layers):
            x = layer(x)
            if isinstance(layer, nn.MaxPool2d) or k == len(layers) - 1:
                out.append(x)
        return [t.float().cpu() for t in out]

    @classmethod
    def load(cls, path: str | Path, device: str = "auto", turns: int = 1) -> ClassifierLocalizer:
        """Rebuild from a checkpoint written by training (``best.safetensors``); refuses one
        of an unfinished or mixed run folder (``turns``: test-time turns, see the class)."""
        check_trained(path)
        states, header = load_checkpoint(path)
        if header.get("kind") != "classifier":
            raise CheckpointError(f"{path}: not a classifier checkpoint ({header.get('kind')})")
        config = from_dict(ClassifierConfig, {**header["config"], "weights": None})
        table = PlaceTable.from_header(header)
        shape = tuple(header["input_shape"])
        model = build_model(config, shape[0], len(table))
        model.load_state_dict(states["model"])
        source = {"checkpoint": str(Path(path).resolve()), "sha256": file_digest(path)}
        return cls(
            model,
            table,
            shape,  # type: ignore[arg-type]
            resolve_device(device),
            inputs={**header_inputs(header), "places": places_record(table)},
            source=source,
            turns=turns,
        )
