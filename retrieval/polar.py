"""A yaw-invariant descriptor by construction (issue 17): polar BEV, circular CNN, pooling over
azimuth.

A turn of the sensor about z turns its BEV image about the image centre (the sensor, see
``toolkit.image.bev``). Resampled to a polar grid ``[rings x sectors]`` about that centre, the
turn becomes a circular shift along the sector axis (Scan Context's polar bins; RING and
DiSCO's polar BEV). A CNN whose convolutions pad the sector axis circularly is *equivariant*
to that shift (the features shift with the input, exactly for a shift by a multiple of the
network's total stride along azimuth, up to interpolation otherwise), and a pooling that
forgets where along azimuth a feature lies makes the descriptor *invariant*: BEVPlace++'s
recipe, rotation equivariance then pooling over rotations, with the rotation group made a
shift by the polar resampling, so no yaw augmentation is needed and a CPU can afford it.

* :func:`polar_grid` / :class:`PolarResample`: ``[B, C, H, W] -> [B, C, rings, sectors]``
  with ``torch.nn.functional.grid_sample`` (bilinear, batched), each polar cell the maximum
  of ``oversample x oversample`` samples (the BEV is a max-height image: a thin wall must not
  fall between two samples far from the sensor). Ring ``i`` covers radii
  ``r_in + [i, i + 1) * (r_max - r_in) / rings`` (``r_in = inner * r_max``, 0 by default),
  ``r_max`` = half the shorter image side (the inscribed circle: the corners are what a turn
  brings in from outside the image); sector ``j`` is
  centred on azimuth ``2 pi j / sectors``, azimuth 0 = forward (up), growing toward the left
  (counter-clockwise on screen, the convention of ``toolkit.learn.augment.sector_masks``).
  A left turn of the sensor by one sector moves every feature one sector *down* (to ``j - 1``).
* :class:`PolarBackbone`: the resampling, then 3 x 3 convolutions with circular padding along
  azimuth and zero padding along the radius. Its taps (for ``D`` and the change evidence) are
  warped back to the Cartesian image frame at strides 4, 8 and 16 (:func:`to_cartesian`),
  so ``D`` and :meth:`retrieval.descriptor.Descriptor.feature_maps` see what the Cartesian
  backbones give them: maps aligned with the image, ``ceil(H / s) x ceil(W / s)``.
* Poolings over azimuth, invariant to a circular shift of the sector axis:
  :class:`AzimuthGeM` (GeM along azimuth per ring, rings kept: Scan Context's ring key, on
  learned features) and :class:`AzimuthFFT` (the magnitude of the lowest ``k`` frequencies of
  the DFT along azimuth per ring and channel: DiSCO and RING's invariant, which keeps how a
  feature varies around the sensor, not only its mean).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import nn

from retrieval.descriptor import Backbone, stem_and_stages
from retrieval.pooling import GeM

#: Stride (rings, sectors) of the stem and each stage of :class:`PolarBackbone`; the azimuth
#: stride is 4 in all (a turn by a multiple of 4 sectors shifts the final features exactly),
#: the taps are the outputs of stages 1-3.
STAGE_STRIDES: tuple[tuple[int, int], ...] = ((1, 1), (2, 1), (2, 2), (2, 2), (1, 1))


def polar_grid(
    height: int, width: int, rings: int, sectors: int, oversample: int = 1, inner: float = 0.0
) -> torch.Tensor:
    """``grid_sample`` coordinates ``[1, rings * o, sectors * o, 2]`` (x = column, y = row,
    ``align_corners=False``) of the polar samples about the image centre (module doc).

    Fine sample ``(a, b)`` of polar cell ``(i, j)`` (``a, b`` in ``0..o-1``) lies at radius
    ``(i + (a + 0.5) / o) * r_max / rings`` and azimuth ``2 pi (j + (b + 0.5) / o - 0.5) /
    sectors``: the cell's samples are centred on its azimuth ``2 pi j / sectors``.
    """
    if min(height, width, rings, sectors, oversample) < 1:
        raise ValueError(
            f"polar grid needs positive sizes, got image {height} x {width}, "
            f"{rings} rings x {sectors} sectors, oversample {oversample}"
        )
    if not 0.0 <= inner < 1.0:
        raise ValueError(f"inner must be in [0, 1), got {inner}")
    r_max = min(height, width) / 2.0
    r_in, o = inner * r_max, oversample
    radius = (
        r_in + (torch.arange(rings * o, dtype=torch.float64) + 0.5) / o * (r_max - r_in) / rings
    )
    step = torch.arange(sectors * o, dtype=torch.float64)
    azimuth = 2 * math.pi * ((step + 0.5) / o - 0.5) / sectors
    # forward (+x) is up (row decreases), left (+y) is left (column decreases): toolkit.image.bev
    rows = -radius[:, None] * torch.cos(azimuth)[None, :]
    cols = -radius[:, None] * torch.sin(azimuth)[None, :]
    grid = torch.stack([cols / (width / 2.0), rows / (height / 2.0)], dim=-1)
    return grid[None].float()


class PolarResample(nn.Module):
    """Cartesian BEV ``[B, C, H, W]`` -> polar ``[B, C, rings, sectors]`` (module doc)."""

    def __init__(self, rings: int, sectors: int, oversample: int = 2, inner: float = 0.0) -> None:
        super().__init__()
        self.rings, self.sectors, self.oversample, self.inner = rings, sectors, oversample, inner
        self._grids: dict[tuple[int, int, str], torch.Tensor] = {}

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        b, _, h, w = images.shape
        key = (h, w, str(images.device))
        if key not in self._grids:
            grid = polar_grid(h, w, self.rings, self.sectors, self.oversample, self.inner)
            self._grids[key] = grid.to(images.device)
        grid = self._grids[key].to(images.dtype).expand(b, -1, -1, -1)
        fine = F.grid_sample(
            images, grid, mode="bilinear", padding_mode="zeros", align_corners=False
        )
        return F.max_pool2d(fine, self.oversample) if self.oversample > 1 else fine


def to_cartesian(
    polar: torch.Tensor,
    image_hw: tuple[int, int],
    out_hw: tuple[int, int],
    stride: tuple[int, int],
    rings: int,
    sectors: int,
    inner: float = 0.0,
) -> torch.Tensor:
    """A polar feature map ``[B, C, R', S']`` (cell ``(i', j')`` centred on input polar cell
    ``(s_r i', s_a j')``) read at the cell centres of a Cartesian ``out_hw`` map covering the
    ``image_hw`` image; zero outside the polar grid's annulus (``inner * r_max`` to ``r_max``)."""
    h, w = image_hw
    oh, ow = out_hw
    s_r, s_a = stride
    r_max = min(h, w) / 2.0
    r_in, dev = inner * r_max, polar.device
    rows = ((torch.arange(oh, dtype=torch.float64) + 0.5) * h / oh - h / 2.0)[:, None]
    cols = ((torch.arange(ow, dtype=torch.float64) + 0.5) * w / ow - w / 2.0)[None, :]
    rows, cols = torch.broadcast_tensors(rows, cols)
    radius = torch.sqrt(rows**2 + cols**2)
    azimuth = torch.atan2(-cols, -rows) % (2 * math.pi)
    ring = ((radius - r_in) / (r_max - r_in) * rings - 0.5).clamp(
        min=0.0
    ) / s_r  # feature-row coordinate
    sector = azimuth / (2 * math.pi) * sectors / s_a  # feature-column coordinate, [0, S')
    n_r, n_s = polar.shape[2], polar.shape[3]
    padded = F.pad(polar, (1, 1, 0, 0), mode="circular")  # one sector either side
    y = 2 * ring / max(n_r - 1, 1) - 1 if n_r > 1 else torch.zeros_like(ring)
    x = 2 * (sector + 1) / (n_s + 1) - 1
    grid = torch.stack([x, y.clamp(max=1.0)], dim=-1)[None].to(dev, polar.dtype)
    out = F.grid_sample(
        padded, grid.expand(len(polar), -1, -1, -1), mode="bilinear", align_corners=True
    )
    inside = ((radius <= r_max) & (radius >= r_in)).to(dev, polar.dtype)
    return out * inside


def circular_conv_block(
    c_in: int, c_out: int, stride: tuple[int, int], norm: nn.Module
) -> nn.Sequential:
    """3 x 3 conv (circular padding along azimuth, zeros along the radius) + norm + ReLU.

    Along azimuth a stride of 2 is a blur-pool (Zhang 2019, "Making convolutional networks
    shift-invariant again"): the conv at stride 1, then a ``[1, 2, 1] / 4`` circular blur and
    every 2nd column, so a turn by a part of the stride moves the features smoothly instead
    of aliasing them (measured on an untrained network: see tests/retrieval/test_polar.py).
    """
    if stride[1] not in (1, 2):
        raise ValueError(f"azimuth stride must be 1 or 2, got {stride[1]}")
    layers = [
        CircularPad(),
        nn.Conv2d(c_in, c_out, 3, stride=(stride[0], 1), padding=(1, 0), bias=False),
        norm,
        nn.ReLU(inplace=True),
    ]
    return nn.Sequential(*layers, AzimuthBlurPool()) if stride[1] == 2 else nn.Sequential(*layers)


class AzimuthBlurPool(nn.Module):
    """``[1, 2, 1] / 4`` circular blur along the sector (last) axis, then every 2nd column
    (column ``j'`` of the output is centred on input column ``2 j'``)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (0.25 * torch.roll(x, 1, 3) + 0.5 * x + 0.25 * torch.roll(x, -1, 3))[..., ::2]


class CircularPad(nn.Module):
    """One column of circular padding on each side of the sector (last) axis."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.pad(x, (1, 1, 0, 0), mode="circular")


class PolarBackbone(Backbone):
    """Polar resampling + a circular CNN (module doc); taps warped to the Cartesian frame.

    Stages (channels, stride (rings, sectors)): stem ``w`` (1, 1); stage 1 ``w`` (2, 1);
    stage 2 ``2w`` (2, 2); stage 3 ``4w`` (2, 2); stage 4 ``8w`` (1, 1) (:data:`STAGE_STRIDES`),
    each stage a strided block and a stride-1 block. :meth:`forward` returns the final polar
    features ``[B, 8w, ceil(rings / 8), sectors / 4]`` and the taps of stages 1-3 in the
    Cartesian frame ``[B, C_i, ceil(H / s), ceil(W / s)]`` for ``s`` = 4, 8, 16.
    """

    def __init__(
        self,
        in_channels: int,
        width: int,
        rings: int,
        sectors: int,
        norm: Callable[[int], nn.Module],
        inner: float = 0.0,
    ) -> None:
        super().__init__()
        if sectors % 4 or rings < 8:
            raise ValueError(
                f"the polar backbone needs sectors divisible by 4 (its azimuth stride) and at "
                f"least 8 rings, got {rings} rings x {sectors} sectors"
            )
        self.rings, self.sectors, self.inner = rings, sectors, inner
        self.resample = PolarResample(rings, sectors, inner=inner)
        w = width
        chans = (w, w, 2 * w, 4 * w, 8 * w)
        self.stem = circular_conv_block(in_channels, w, STAGE_STRIDES[0], norm(w))
        self.stages = nn.ModuleList(
            [
                nn.Sequential(
                    circular_conv_block(a, b, s, norm(b)),
                    circular_conv_block(b, b, (1, 1), norm(b)),
                )
                for a, b, s in zip(chans[:-1], chans[1:], STAGE_STRIDES[1:])
            ]
        )
        self.tap_channels = (w, 2 * w, 4 * w)
        self.out_channels = 8 * w
        #: rings of the final features (what the azimuth poolings keep)
        self.out_rings = -(-rings // 8)

    def finer_features(self, x: torch.Tensor) -> list[torch.Tensor]:
        """None: the taps are the finest Cartesian maps this backbone has."""
        return []

    def encode(self, polar: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """The CNN on a polar image ``[B, C, rings, sectors]``: the final features and the taps,
        in the polar frame (taps at ring/sector strides (2, 1), (4, 2), (8, 4)); a circular
        shift of the input by 4 sectors shifts them by 4, 2, 1 and 1 (the test checks it)."""
        return stem_and_stages(self.stem, self.stages, polar)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        h, w = x.shape[2:]
        features, polar_taps = self.encode(self.resample(x))
        strides = ((2, 1), (4, 2), (8, 4))
        taps = [
            to_cartesian(
                t, (h, w), (-(-h // s), -(-w // s)), st, self.rings, self.sectors, self.inner
            )
            for t, s, st in zip(polar_taps, (4, 8, 16), strides)
        ]
        return features, taps


class AzimuthGeM(GeM):
    """GeM along azimuth per ring: polar ``[B, C, R, S] -> [B, C * R]`` (invariant to a
    circular shift of the sector axis)."""

    def __init__(self, p: float = 3.0, eps: float = 1e-6) -> None:
        super().__init__(p, eps, dims=(3,))


class AzimuthFFT(nn.Module):
    """``|DFT|`` along azimuth, the lowest ``frequencies`` (the mean first) per ring and
    channel: polar ``[B, C, R, S] -> [B, C * R * frequencies]``; a circular shift multiplies
    each coefficient by a unit phase, so the magnitudes are invariant."""

    def __init__(self, frequencies: int) -> None:
        super().__init__()
        if frequencies < 1:
            raise ValueError(f"frequencies must be >= 1, got {frequencies}")
        self.frequencies = frequencies

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s = x.shape[3]
        if self.frequencies > s // 2 + 1:
            raise ValueError(
                f"{self.frequencies} frequencies asked of {s} sectors (at most {s // 2 + 1})"
            )
        spec = torch.fft.rfft(x, dim=3)[..., : self.frequencies] / s
        # sqrt(re^2 + im^2 + eps): |z| has no gradient at 0
        return (spec.real**2 + spec.imag**2 + 1e-12).sqrt().flatten(1)
