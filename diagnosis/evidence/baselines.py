"""No-localizer baselines: change maps a trivial detector makes from the live image alone.

A masked-query diagnosis counts only for what it adds over these (issue 10, "a protocol that
cannot be gamed"). The scored cells are those occupied in the live scan *or the map*, so a cell
the live image shows empty is, among them, a map-only cell: an object removed since the map,
or a shadow; ranking cells by how empty the live image is around them already beats random
(seed 0: cell mAP 2.2-2.7x) without saying anything about the map. Each baseline here is a
map ``[B, H, W]`` (higher = change) at the live image's pixels; region-level scores average a
map over each window's evidence region (:func:`window_means`), as the localizer's failure is a
statement about that region.

Kinds (:data:`BASELINES`): ``empty`` (1 where the pixel holds no point), ``sparse-K`` (one
minus the occupied share of the K x K pixels around), ``dense-K`` (the share itself),
``far`` / ``near`` (range from the sensor), ``high`` / ``low`` (the pixel's MNTH height),
``empty+sparse`` (``empty`` with ties broken by ``sparse-7``). The *best* baseline is the one
scoring highest on the very images reported, a yardstick that can only flatter the baselines.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
import torch.nn.functional as F

from diagnosis.change.fusion import region_means
from toolkit.image.masks import MaskMode


def occupancy(images: torch.Tensor) -> torch.Tensor:
    """float32 ``[B, H, W]``: 1 where any channel of ``[B, C, H, W]`` holds a point."""
    return (images.amax(dim=1) > 0).float()


def box_mean(x: torch.Tensor, k: int) -> torch.Tensor:
    """Mean of ``[B, H, W]`` over the ``k x k`` pixels around each pixel (zero padded)."""
    if k < 1 or k % 2 == 0:
        raise ValueError(f"the box side must be odd and >= 1, got {k}")
    return F.avg_pool2d(x[:, None], k, stride=1, padding=k // 2, count_include_pad=True)[:, 0]


def sensor_range(images: torch.Tensor) -> torch.Tensor:
    """float32 ``[B, H, W]``: distance of each pixel centre from the image centre, in pixels."""
    b, _, h, w = images.shape
    r = torch.arange(h, dtype=torch.float32) + 0.5 - h / 2
    c = torch.arange(w, dtype=torch.float32) + 0.5 - w / 2
    return torch.hypot(r[:, None], c[None, :]).expand(b, h, w).clone()


def _sparse(k: int) -> Callable[[torch.Tensor], torch.Tensor]:
    return lambda x: 1.0 - box_mean(occupancy(x), k)


def _dense(k: int) -> Callable[[torch.Tensor], torch.Tensor]:
    return lambda x: box_mean(occupancy(x), k)


#: name -> live images ``[B, C, H, W]`` -> change map ``[B, H, W]`` (higher = change).
BASELINES: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {
    "empty": lambda x: 1.0 - occupancy(x),
    "empty+sparse": lambda x: 1.0 - occupancy(x) + 0.5 * _sparse(7)(x),
    **{f"sparse-{k}": _sparse(k) for k in (3, 7, 15, 31)},
    **{f"dense-{k}": _dense(k) for k in (3, 7, 15)},
    "far": sensor_range,
    "near": lambda x: -sensor_range(x),
    "high": lambda x: x.amax(dim=1),
    "low": lambda x: (1.0 - x.amax(dim=1)) * occupancy(x),
}


def baseline_maps(images: torch.Tensor, kinds: list[str] | None = None) -> dict[str, np.ndarray]:
    """Every (or each named) baseline's float32 maps ``[B, H, W]`` of live images."""
    if images.ndim != 4:
        raise ValueError(f"live images must be [B, C, H, W], got {list(images.shape)}")
    names = list(BASELINES) if kinds is None else kinds
    unknown = [k for k in names if k not in BASELINES]
    if unknown:
        raise ValueError(f"unknown baseline(s) {unknown}; choose from {sorted(BASELINES)}")
    x = images.float()
    return {k: BASELINES[k](x).numpy().astype(np.float32) for k in names}


def window_means(maps: np.ndarray, windows: np.ndarray, mode: MaskMode) -> np.ndarray:
    """float64 ``[B, M]``: the mean of each map ``[B, H, W]`` over each window's evidence
    region (windows int ``[B, M, 4]``; the window for ``keep``, its complement for ``erase``)."""
    m = torch.as_tensor(np.asarray(maps), dtype=torch.float64)
    win = torch.as_tensor(np.asarray(windows), dtype=torch.int64)
    if m.ndim != 3 or win.ndim != 3 or len(win) != len(m):
        raise ValueError(f"maps [B, H, W] and windows [B, M, 4], got {m.shape}, {win.shape}")
    return region_means(m, win, mode).double().numpy()
