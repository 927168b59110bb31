"""The ConLocGAN-style networks (seed 002, III-B): the Siamese descriptor ``G`` and the feature
discriminator ``D``.

``G`` (eqs. (1)-(2)) maps an image ``[B x C x H x W]`` (any C: 1 for BEV, 3 for camera images;
any H x W) to an L2-normalised global descriptor ``Z`` ``[B x dim]`` and ``n = 3`` intermediate
feature maps ("taps") at strides 4, 8 and 16. The same ``G`` embeds the original and its
candidate match (shared weights = Siamese).

``D`` (eq. (3)) is ``n + 1`` residual-block sequences: ``psi_i`` downsamples tap ``i`` with
``num_blocks_i`` blocks, each followed by 2 x 2 max pooling; with taps at strides 4, 8, 16 and
``num_blocks = (4, 3, 2)`` (seed 002 IV-C; eq. (10): shallow taps get more blocks) every
``psi_i`` output lies at stride 64, so they concatenate along channels; ``psi_{n+1}`` (one
block + pooling), a global average, a linear layer and a sigmoid give ``D(F)`` ``[B]``.

Global pooling: GeM (generalised mean, learnable exponent, Radenovic et al. 2018) by default,
because it is translation invariant (our traversals sit up to +-1.5 m apart laterally and the
training shifts images by a few pixels) and a masked-out region does not own fixed descriptor
slots, so a masked query of an unchanged region still lands near its place; a layout-keeping
``grid`` pooling (``grid x grid`` average cells, flattened) and ``ring`` (GeM per ring about
the sensor, :mod:`retrieval.pooling`) are the named alternatives. The ``polar`` backbone
(:mod:`retrieval.polar`) is yaw invariant by construction: a polar BEV, a CNN with circular
padding along azimuth, pooled along azimuth (``azimuth`` GeM per ring or ``fft`` magnitudes);
its taps are warped back to the Cartesian image frame.

Normalisation: GroupNorm by default (batch independent, so 1- and N-process CPU training give
the same weights; SyncBatchNorm does not run on CPU); ``batch`` is an option for GPUs.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
import torchvision
from torch import nn

from retrieval.pooling import GeM, RingGeM
from toolkit.core.config import check_fields, param
from toolkit.core.errors import ConfigError
from toolkit.learn.checkpoint import CheckpointError, load_weights_file

log = logging.getLogger(__name__)

#: Strides of the three taps every backbone exposes (so D's pooling counts line up, eq. (10)).
TAP_STRIDES: tuple[int, int, int] = (4, 8, 16)


@dataclass(frozen=True)
class DescriptorConfig:
    backbone: str = param("small", "G's backbone: small (CPU default), resnet18, vgg16")
    dim: int = param(256, "global descriptor size", ">= 1")
    width: int = param(32, "small backbone: channels at stride 2 (doubling per stage)", ">= 1")
    norm: Literal["group", "batch"] = param(
        "group", "normalisation in G and D (group: identical 1- and N-process CPU training)"
    )
    pooling: Literal["gem", "grid", "ring", "azimuth", "fft"] = param(
        "gem",
        "global pooling: gem (translation invariant), grid (keeps coarse layout), ring "
        "(GeM per ring about the sensor: turn invariant, keeps distance); polar backbone: "
        "azimuth (GeM along azimuth per ring) or fft (|DFT| along azimuth per ring)",
    )
    rings: int = param(2, "ring pooling: rings of feature cells about the sensor", ">= 1")
    gem_p: float = param(3.0, "initial GeM exponent (learned)", "> 0")
    grid: int = param(2, "grid pooling: cells per side", ">= 1")
    polar_rings: int = param(
        32, "polar backbone: rings of the polar BEV (inscribed circle)", ">= 8"
    )
    polar_sectors: int = param(
        96, "polar backbone: sectors of the polar BEV (multiple of 4)", ">= 4"
    )
    polar_frequencies: int = param(4, "fft pooling: lowest azimuth frequencies kept", ">= 1")
    polar_inner: float = param(
        0.0, "polar backbone: inner radius of the polar grid, a share of the outer", "[0, 1)"
    )
    disc_blocks: tuple[int, ...] = param(
        (4, 3, 2, 1), "residual blocks of psi_1..psi_n and psi_{n+1} (seed 002 IV-C)", ">= 1"
    )
    disc_width: int = param(32, "channels of D's residual blocks", ">= 1")
    weights: str = param("", "local backbone weights file (never downloaded); '' = from scratch")

    def __post_init__(self) -> None:
        check_fields(self)
        if self.backbone not in BACKBONES:
            raise ValueError(f"unknown backbone {self.backbone!r}; choose from {sorted(BACKBONES)}")
        if self.dim < 1 or self.width < 1 or self.disc_width < 1 or self.grid < 1:
            raise ValueError("dim, width, disc_width and grid must be >= 1")
        if len(self.disc_blocks) != len(TAP_STRIDES) + 1 or min(self.disc_blocks) < 1:
            raise ValueError(
                f"disc_blocks needs {len(TAP_STRIDES) + 1} positive counts, got {self.disc_blocks}"
            )
        reach = {s * 2**b for s, b in zip(TAP_STRIDES, self.disc_blocks)}
        if len(reach) != 1:
            raise ValueError(
                f"disc_blocks {self.disc_blocks[:-1]} do not bring the taps at strides "
                f"{TAP_STRIDES} to one resolution (eq. (10)); e.g. (4, 3, 2)"
            )
        if self.gem_p < 1.0:
            raise ValueError(f"gem_p must be >= 1, got {self.gem_p}")
        if (self.backbone == "polar") != (
            self.pooling in ("azimuth", "fft")
        ) and self.pooling != "gem":
            raise ValueError(
                f"pooling {self.pooling!r} does not fit backbone {self.backbone!r}: the polar "
                "backbone pools with gem, azimuth or fft, and only it with azimuth or fft"
            )
        if self.backbone == "polar" and self.polar_sectors % 4:  # rings: the field's bound
            raise ValueError(
                f"the polar backbone needs polar_sectors divisible by 4 (its azimuth stride), "
                f"got {self.polar_sectors}"
            )


def norm_layer(kind: str, channels: int) -> nn.Module:
    """BatchNorm, or GroupNorm with up to 8 groups of at least 4 channels.

    At least 4 channels per group: D's last maps are 1 x 1 at 128 px, and a group holding a
    single value normalises it to 0 (no signal, no gradient).
    """
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    return nn.GroupNorm(math.gcd(8, max(channels // 4, 1)), channels)


def conv_block(c_in: int, c_out: int, stride: int, norm: str) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False),
        norm_layer(norm, c_out),
        nn.ReLU(inplace=True),
    )


class Backbone(nn.Module):
    """What every registered backbone is: taps at :data:`TAP_STRIDES` plus final features."""

    tap_channels: tuple[int, int, int]
    out_channels: int

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        raise NotImplementedError

    def finer_features(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Feature maps finer than the first tap (stride < 4) the backbone has; none here."""
        return []


class SmallBackbone(Backbone):
    """A light CNN for CPU at 128 px: five stride-2 stages of 3 x 3 conv + norm + ReLU.

    Taps after the stride-4, 8 and 16 stages; final features at stride 32 (``8 * width`` ch).
    Stride-2 convolutions with padding 1 give ``ceil(H / s)`` rows, the same rounding as D's
    ``ceil_mode`` pooling, so the taps line up in D for any H x W.
    """

    def __init__(self, in_channels: int, width: int = 32, norm: str = "group") -> None:
        super().__init__()
        w = width
        self.stem = conv_block(in_channels, w, 2, norm)
        self.stages = nn.ModuleList(
            [
                nn.Sequential(conv_block(a, b, 2, norm), conv_block(b, b, 1, norm))
                for a, b in ((w, w), (w, 2 * w), (2 * w, 4 * w), (4 * w, 8 * w))
            ]
        )
        self.tap_channels = (w, 2 * w, 4 * w)
        self.out_channels = 8 * w

    def finer_features(self, x: torch.Tensor) -> list[torch.Tensor]:
        """The stem's output (stride 2)."""
        return [self.stem(x)]

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        return stem_and_stages(self.stem, self.stages, x)


def stem_and_stages(
    stem: nn.Module, stages: nn.ModuleList, x: torch.Tensor
) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """``stem`` then each of ``stages``: the last output and the first three stages' (taps)."""
    x = stem(x)
    taps = []
    for i, stage in enumerate(stages):
        x = stage(x)
        if i < 3:
            taps.append(x)
    return x, taps


class ResNet18Backbone(Backbone):
    """torchvision ResNet-18 (``weights=None``), first conv taking C channels.

    Taps after layer1 / layer2 / layer3 (strides 4, 8, 16), final features after layer4.
    """

    def __init__(self, in_channels: int, norm: str = "group") -> None:
        super().__init__()

        def make_norm(c: int) -> nn.Module:
            return norm_layer(norm, c)

        self.net = torchvision.models.resnet18(weights=None, norm_layer=make_norm)
        self.net.conv1 = nn.Conv2d(in_channels, 64, 7, stride=2, padding=3, bias=False)
        self.net.fc = nn.Identity()
        self.tap_channels = (64, 128, 256)
        self.out_channels = 512

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        n = self.net
        x = n.maxpool(n.relu(n.bn1(n.conv1(x))))
        t1 = n.layer1(x)
        t2 = n.layer2(t1)
        t3 = n.layer3(t2)
        return n.layer4(t3), [t1, t2, t3]


class VGG16Backbone(Backbone):
    """torchvision VGG16 features (``weights=None``; the papers' network), first conv C channels.

    Taps after pool2 / pool3 / pool4 (strides 4, 8, 16; seed 002 taps layers {10, 22, 40} of
    its generator), final features after pool5. Pools use ``ceil_mode`` so odd sizes round
    like D's pooling. ``norm`` is ignored (plain VGG16 has none, as in the papers).
    """

    def __init__(self, in_channels: int, norm: str = "group") -> None:
        super().__init__()
        self.net = torchvision.models.vgg16(weights=None)
        self.net.features[0] = nn.Conv2d(in_channels, 64, 3, padding=1)
        for m in self.net.features:
            if isinstance(m, nn.MaxPool2d):
                m.ceil_mode = True
        self.net.classifier = nn.Identity()
        self.cuts = (10, 17, 24)  # after the 2nd, 3rd, 4th max pool
        self.tap_channels = (128, 256, 512)
        self.out_channels = 512

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        taps = []
        start = 0
        for cut in self.cuts:
            for layer in self.net.features[start:cut]:
                x = layer(x)
            taps.append(x)
            start = cut
        for layer in self.net.features[start:]:
            x = layer(x)
        return x, taps


#: backbone name -> builder(in_channels, config). CLI choices and conformance tests use it.
BACKBONES: dict[str, Callable[[int, DescriptorConfig], Backbone]] = {
    "small": lambda c, cfg: SmallBackbone(c, cfg.width, cfg.norm),
    "resnet18": lambda c, cfg: ResNet18Backbone(c, cfg.norm),
    "vgg16": lambda c, cfg: VGG16Backbone(c, cfg.norm),
    "polar": lambda c, cfg: _polar_backbone(c, cfg),
}


def _polar_backbone(in_channels: int, cfg: DescriptorConfig) -> Backbone:
    """The yaw-invariant design (:mod:`retrieval.polar`, which builds on this module)."""
    from retrieval.polar import PolarBackbone

    return PolarBackbone(
        in_channels,
        cfg.width,
        cfg.polar_rings,
        cfg.polar_sectors,
        lambda c: norm_layer(cfg.norm, c),
        cfg.polar_inner,
    )


class Descriptor(nn.Module):
    """``G``: backbone + global pooling + linear + L2 normalisation (seed 002 eqs. (1)-(2))."""

    def __init__(self, in_channels: int, config: DescriptorConfig) -> None:
        super().__init__()
        self.in_channels = in_channels
        self.config = config
        #: ``(C, H, W)`` the model was trained on, once known (set by training and loading).
        self.input_shape: tuple[int, int, int] | None = None
        self.backbone = BACKBONES[config.backbone](in_channels, config)
        c = self.backbone.out_channels
        if config.pooling == "gem":
            self.pool: nn.Module = GeM(config.gem_p)
            pooled = c
        elif config.pooling == "ring":
            self.pool = RingGeM(config.rings, config.gem_p)
            pooled = c * config.rings
        elif config.pooling in ("azimuth", "fft"):  # over the polar backbone's sector axis
            from retrieval.polar import AzimuthFFT, AzimuthGeM, PolarBackbone

            assert isinstance(self.backbone, PolarBackbone)  # DescriptorConfig checks it
            rings = self.backbone.out_rings
            self.pool = (
                AzimuthGeM(config.gem_p)
                if config.pooling == "azimuth"
                else AzimuthFFT(config.polar_frequencies)
            )
            pooled = c * rings * (1 if config.pooling == "azimuth" else config.polar_frequencies)
        else:
            self.pool = nn.Sequential(nn.AdaptiveAvgPool2d(config.grid), nn.Flatten())
            pooled = c * config.grid**2
        self.head = nn.Linear(pooled, config.dim)

    @property
    def tap_channels(self) -> tuple[int, int, int]:
        return self.backbone.tap_channels

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Descriptor and taps of a batch.

        Args:
            images: float ``[B x C x H x W]`` in ``[0, 1]``.
        Returns:
            ``Z`` float ``[B x dim]`` with unit L2 norm, and the taps ``F^1..F^3``
            (``[B x C_i x ceil(H/s_i) x ceil(W/s_i)]`` for ``s_i`` = 4, 8, 16).
        """
        if images.ndim != 4 or images.shape[1] != self.in_channels:
            raise ValueError(
                f"expected images [B, {self.in_channels}, H, W], got {list(images.shape)}"
            )
        features, taps = self.backbone(images)
        z = self.head(self.pool(features))
        return F.normalize(z, dim=1), taps

    def embed(self, images: torch.Tensor) -> torch.Tensor:
        """``Z`` only (``[B x dim]``), for retrieval."""
        return self.forward(images)[0]

    def feature_maps(self, images: torch.Tensor) -> list[torch.Tensor]:
        """The backbone's feature maps, finest first: its stem (when it has one, stride 2)
        and the taps (strides 4, 8, 16): what change evidence compares between a live image
        and the map's image of the same place (``diagnosis.evidence.registry``)."""
        return self.backbone.finer_features(images) + list(self.backbone(images)[1])


class ResidualBlock(nn.Module):
    """conv-norm-ReLU-conv-norm + (1x1 projected) skip, ReLU, then 2 x 2 max pooling (eq. (3))."""

    def __init__(self, c_in: int, c_out: int, norm: str) -> None:
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(c_in, c_out, 3, padding=1, bias=False),
            norm_layer(norm, c_out),
            nn.ReLU(inplace=True),
            nn.Conv2d(c_out, c_out, 3, padding=1, bias=False),
            norm_layer(norm, c_out),
        )
        self.skip = nn.Identity() if c_in == c_out else nn.Conv2d(c_in, c_out, 1, bias=False)
        # ceil_mode: odd sizes round up, like the stride-2 convolutions of the backbones.
        self.pool = nn.MaxPool2d(2, ceil_mode=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.pool(F.relu(self.body(x) + self.skip(x)))


def block_sequence(c_in: int, width: int, blocks: int, norm: str) -> nn.Sequential:
    return nn.Sequential(
        *(ResidualBlock(c_in if k == 0 else width, width, norm) for k in range(blocks))
    )


class Discriminator(nn.Module):
    """``D`` (eq. (3)): tells the taps of an original from those of its candidate match."""

    def __init__(self, tap_channels: tuple[int, ...], config: DescriptorConfig) -> None:
        super().__init__()
        w, norm = config.disc_width, config.norm
        *tap_blocks, last_blocks = config.disc_blocks
        self.psi = nn.ModuleList(
            [block_sequence(c, w, b, norm) for c, b in zip(tap_channels, tap_blocks)]
        )
        self.psi_last = block_sequence(w * len(tap_channels), w, last_blocks, norm)
        self.head = nn.Linear(w, 1)

    def logits(self, taps: list[torch.Tensor]) -> torch.Tensor:
        """Pre-sigmoid scores ``[B]`` (the losses use these, for numerical stability)."""
        outs = [psi(t) for psi, t in zip(self.psi, taps)]
        if len({tuple(o.shape[2:]) for o in outs}) != 1:
            raise ValueError(
                "D's tap sequences ended at different sizes "
                f"{[tuple(o.shape[2:]) for o in outs]}; the taps must lie at strides {TAP_STRIDES}"
            )
        x = self.psi_last(torch.cat(outs, dim=1))
        return self.head(x.mean(dim=(2, 3))).squeeze(1)

    def forward(self, taps: list[torch.Tensor], return_logits: bool = False) -> torch.Tensor:
        """``D(F)`` ``[B]`` in ``(0, 1)``: probability that taps ``F^1..F^n`` are an original's.

        Args:
            taps: ``[B x C_i x H_i x W_i]`` at strides 4, 8, 16 (``G``'s taps).
            return_logits: return the pre-sigmoid scores instead (stable losses; the keyword
                reaches through DistributedDataParallel, which wraps ``forward`` only).
        """
        logits = self.logits(taps)
        return logits if return_logits else torch.sigmoid(logits)


def adapt_first_conv(weight: torch.Tensor, in_channels: int) -> torch.Tensor:
    """RGB first-conv weights ``[O x 3 x k x k]`` for ``in_channels`` inputs.

    One channel: the sum over RGB, so a grey image gives the response the RGB network gave to
    the same grey image replicated to three channels. Otherwise the mean, repeated.
    """
    if weight.shape[1] == in_channels:
        return weight
    if in_channels == 1:
        return weight.sum(dim=1, keepdim=True)
    mean = weight.mean(dim=1, keepdim=True)
    return mean.repeat(1, in_channels, 1, 1) * (weight.shape[1] / in_channels)


def load_backbone_weights(backbone: Backbone, path: str) -> int:
    """Load a local torchvision-style state dict into a registered backbone; returns #tensors."""
    loaded = load_weights_file(path)
    target = getattr(backbone, "net", backbone)
    own = target.state_dict()
    fitting = {}
    for key, value in loaded.items():
        if key not in own:
            continue
        if own[key].ndim == 4 and value.ndim == 4 and own[key].shape[1] != value.shape[1]:
            value = adapt_first_conv(value, own[key].shape[1])
        if own[key].shape == value.shape:
            fitting[key] = value
    if not fitting:
        raise CheckpointError(f"{path}: no tensor fits the backbone {type(backbone).__name__}")
    target.load_state_dict(fitting, strict=False)
    log.info("%s: loaded %d of %d backbone tensors", path, len(fitting), len(own))
    return len(fitting)


def build_descriptor(config: DescriptorConfig, in_channels: int) -> Descriptor:
    """``G`` for ``in_channels``-channel images, initialised from ``config.weights`` if set."""
    if in_channels < 1:
        raise ConfigError(f"in_channels must be >= 1, got {in_channels}")
    model = Descriptor(in_channels, config)
    if config.weights:
        load_backbone_weights(model.backbone, config.weights)
    return model


def build_discriminator(config: DescriptorConfig, tap_channels: tuple[int, ...]) -> Discriminator:
    """``D`` over taps with ``tap_channels`` channels at :data:`TAP_STRIDES`."""
    return Discriminator(tap_channels, config)
