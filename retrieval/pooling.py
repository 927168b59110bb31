"""Global pooling heads of the descriptor: GeM, and GeM per ring about the sensor.

* :class:`GeM` (generalised mean, learnable exponent, Radenovic et al. 2018): orderless, so
  translation invariant and, once the features are turn-robust (yaw augmentation), turn
  invariant too; it keeps no layout at all.
* :class:`RingGeM`: GeM within each of ``rings`` concentric rings of feature cells about the
  image centre (the sensor), concatenated ``[B, C * rings]``. A turn of the sensor moves a
  cell along its ring, never across rings, so the pooled vector is as turn invariant as GeM's
  while it keeps *how far* things are (Scan Context's ring key is the same idea on heights;
  RING and DiSCO keep the radial axis of a polar BEV for the same reason). Cells outside the
  inscribed circle (the corners) are left out: a turn brings in there what the image did not
  hold.
"""

from __future__ import annotations

import torch
from torch import nn


class GeM(nn.Module):
    """Generalised mean ``(mean x^p)^(1/p)``, learned ``p``, over the axes ``dims``, the rest
    flattened after the batch: ``[B x C x H x W] -> [B x C]`` by default."""

    def __init__(self, p: float = 3.0, eps: float = 1e-6, dims: tuple[int, ...] = (2, 3)) -> None:
        super().__init__()
        self.p = nn.Parameter(torch.tensor(float(p)))
        self.eps = eps
        self.dims = dims

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        p = self.p.clamp(min=1.0)
        return x.clamp(min=self.eps).pow(p).mean(dim=self.dims).pow(1.0 / p).flatten(1)


def ring_index(height: int, width: int, rings: int) -> torch.Tensor:
    """int64 ``[H, W]``: each cell's ring (0 = innermost), -1 outside the inscribed circle.

    Rings split the distinct cell-centre radii inside the circle into ``rings`` groups of
    equal count (a 4 x 4 map has two radii inside: 4 inner cells, 8 edge cells).
    """
    if rings < 1:
        raise ValueError(f"rings must be >= 1, got {rings}")
    rows = torch.arange(height, dtype=torch.float64) - (height - 1) / 2
    cols = torch.arange(width, dtype=torch.float64) - (width - 1) / 2
    radius = (rows[:, None] ** 2 + cols[None, :] ** 2).sqrt().round(decimals=6)
    inside = radius <= min(height, width) / 2
    distinct = torch.unique(radius[inside])
    if len(distinct) < rings:
        raise ValueError(
            f"a {height} x {width} feature map has {len(distinct)} distinct radii inside its "
            f"circle, fewer than {rings} rings"
        )
    rank = torch.searchsorted(distinct, radius.clamp(max=float(distinct[-1])))
    ring = (rank * rings) // len(distinct)
    return torch.where(inside, ring, -1)


class RingGeM(nn.Module):
    """GeM per ring about the centre: ``[B x C x H x W] -> [B x C * rings]`` (module doc)."""

    def __init__(self, rings: int = 2, p: float = 3.0, eps: float = 1e-6) -> None:
        super().__init__()
        if rings < 1:
            raise ValueError(f"rings must be >= 1, got {rings}")
        self.rings = rings
        self.p = nn.Parameter(torch.tensor(float(p)))
        self.eps = eps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        ring = ring_index(h, w, self.rings).to(x.device).reshape(-1)
        p = self.p.clamp(min=1.0)
        powered = x.clamp(min=self.eps).pow(p).reshape(b, c, h * w)
        onehot = torch.stack([(ring == r) for r in range(self.rings)], 1).to(x.dtype)  # [HW, R]
        means = powered @ (onehot / onehot.sum(dim=0, keepdim=True))  # [B, C, R]
        return means.pow(1.0 / p).reshape(b, c * self.rings)
