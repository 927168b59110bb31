"""MNTH bird's-eye-view images: the max normalised truncated height of the points in each cell.

Seeds 000 and 001 turn a scan into an ego-centric height image: points whose height above
ground lies outside ``[z_min, z_max]`` are dropped (the papers' "truncation"), the heights kept
are normalised to ``[0, 1]`` and max-pooled per cell; empty cells are 0.

The exact per-point definition (float32 arithmetic, the scan dtype; ``f32`` rounds to float32,
every operation below is one IEEE float32 operation)::

    h = z + f32(height_offset_m)                      # height above ground
    keep the point iff f32(z_min_m) <= h <= f32(z_max_m)  (both inclusive)
    v = (h - f32(z_min_m)) / (f32(z_max_m) - f32(z_min_m))   # in [0, 1]
    u = f32(size / 2) - x / f32(resolution_m)         # row coordinate
    w = f32(size / 2) - y / f32(resolution_m)         # column coordinate
    row i = floor(u), col j = floor(w); the point lands iff 0 <= u < size and 0 <= w < size
    image[i, j] = max of v over the points landing there, 0 where none

so forward (+x) is up and left (+y) is left when the image is shown with ``imshow``, and the
sensor sits at the corner shared by pixels ``(size/2 - 1, size/2 - 1)`` and ``(size/2, size/2)``
for an even ``size``. :func:`cell_indices` applies the same convention to any points (ground
truth and diagnosis rasterise with it). tests/toolkit/image/test_bev.py checks bit-for-bit agreement
with a per-point loop over exactly these operations.

Why float32 and these particular steps: the function should cost a small multiple of one pass
over the cloud. The height window is tested on the raw z column against two float32 thresholds
found once (:func:`_z_window`), so only the kept points (a fifth of a KITTI scan) are copied out
and go through the index arithmetic, and the cell maximum is one ``np.maximum.at``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike

from toolkit.core import config as cfg
from toolkit.core.config import param
from toolkit.core.errors import ConfigError

log = logging.getLogger(__name__)

#: Sanity bound on heights and offsets (metres); it also keeps the float32 threshold walk in
#: :func:`_float32_threshold` to a couple of ulps.
_MAX_ABS_HEIGHT_M = 1.0e4
#: Largest image side: flat pixel indices (plus one spare cell) stay exact in int32.
_MAX_SIZE = 8192


@dataclass(frozen=True)
class BEVConfig:
    """How a scan becomes an MNTH image (defaults: the ``cpu`` preset, 128 px at 0.6 m)."""

    size: int = param(128, "image side, pixels (square image)")
    resolution_m: float = param(0.6, "side of one pixel, metres")
    z_min_m: float = param(0.5, "lowest height above ground kept, metres (seeds 000/001)")
    z_max_m: float = param(1.5, "highest height above ground kept, metres (seeds 000/001)")
    height_offset_m: float = param(
        0.0, "added to sensor-frame z to get height above ground, metres (KITTI HDL-64E: 1.73)"
    )
    terrain_cell_m: float = param(
        0.0, "heights above each scan's own terrain, estimated on cells of this side [m] "
        "(0: above one ground level under the sensor; toolkit.image.terrain)",
    )  # fmt: skip

    def __post_init__(self) -> None:
        if isinstance(self.size, bool) or not isinstance(self.size, int):
            raise ConfigError(f"BEVConfig.size must be an integer, got {self.size!r}")
        if not 1 <= self.size <= _MAX_SIZE:
            raise ConfigError(f"BEVConfig.size must be in [1, {_MAX_SIZE}], got {self.size}")
        if not (np.isfinite(self.resolution_m) and self.resolution_m > 0):
            raise ConfigError(
                f"BEVConfig.resolution_m must be a positive number, got {self.resolution_m!r}"
            )
        for name in ("z_min_m", "z_max_m", "height_offset_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and abs(value) <= _MAX_ABS_HEIGHT_M):
                raise ConfigError(
                    f"BEVConfig.{name} must be a finite number of at most "
                    f"{_MAX_ABS_HEIGHT_M:g} m in magnitude, got {value!r}"
                )
        if not (np.isfinite(self.terrain_cell_m) and 0 <= self.terrain_cell_m <= self.extent_m):
            raise ConfigError(
                f"BEVConfig.terrain_cell_m must be 0 (off) or a cell side up to the "
                f"{self.extent_m:g} m window, got {self.terrain_cell_m!r}"
            )
        if not np.float32(self.z_min_m) < np.float32(self.z_max_m):
            raise ConfigError(
                f"BEVConfig needs z_min_m < z_max_m, got [{self.z_min_m!r}, {self.z_max_m!r}]"
            )

    @property
    def extent_m(self) -> float:
        """Side of the square window covered by the image, metres."""
        return self.size * self.resolution_m


def bev_record(config: BEVConfig) -> dict[str, object]:
    """The config as the keys of stacks and caches hold it: ``terrain_cell_m`` only when set,
    so stacks and truths made before the field existed keep their keys."""
    return cfg.key_dict(config, ("terrain_cell_m",))


#: The papers' settings plus the CPU default (same 76.8 m window as ``wide``, half the pixels).
PRESETS: dict[str, BEVConfig] = {
    "wide": BEVConfig(size=256, resolution_m=0.3),  # seed 001: 256 x 256 at 0.3 m (76.8 m)
    "fine": BEVConfig(size=256, resolution_m=0.05),  # seed 000: 256 x 256 at 0.05 m (12.8 m)
    "cpu": BEVConfig(size=128, resolution_m=0.6),  # 76.8 m at 128 px, the CPU default
}


def preset(name: str, **overrides: object) -> BEVConfig:
    """The named preset of :data:`PRESETS`, with fields overridden (unknown keys raise)."""
    if name not in PRESETS:
        raise ConfigError(f"unknown BEV preset {name!r}; presets: {sorted(PRESETS)}")
    return cfg.replace(PRESETS[name], **overrides)


def as_cloud(points: ArrayLike, name: str = "points") -> np.ndarray:
    """Shape-check a cloud and return it as C-contiguous float32 ``[N, 3]`` or ``[N, 4]``.

    Finiteness is not checked here: each representation checks the values it reads, on the
    contiguous arrays it computes anyway (a separate pass over the whole cloud would cost as
    much as the floor the representations are measured against); see :func:`raise_non_finite`.

    Raises:
        ValueError: wrong rank, column count or dtype.
    """
    arr = np.asarray(points)
    if arr.ndim != 2 or arr.shape[1] not in (3, 4):
        raise ValueError(f"{name}: expected an [N, 3] or [N, 4] point array, got shape {arr.shape}")
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise ValueError(f"{name}: expected real numbers, got dtype {arr.dtype}")
    return np.ascontiguousarray(arr, dtype=np.float32)


def raise_non_finite(cloud: np.ndarray, columns: slice, name: str = "points") -> None:
    """Raise a ValueError naming the rows of ``cloud`` with NaN/inf in ``columns``, if any.

    Called only after a cheap reduction (a max, a dot product) came out non-finite, so the
    slow per-value test runs on bad input only.
    """
    bad = np.flatnonzero(~np.isfinite(cloud[:, columns]).all(axis=1))
    if len(bad):
        raise ValueError(
            f"{name}: {len(bad)} of {len(cloud)} points have NaN or infinite coordinates "
            f"(first at row {bad[0]}: {cloud[bad[0]].tolist()})"
        )


def scatter_max(out: np.ndarray, index: np.ndarray, values: np.ndarray) -> None:
    """``out[index[k]] = max(out[index[k]], values[k])`` for every k, in place (exact).

    ``np.maximum.at`` measured faster here than sorting the values and relying on the last
    write of a fancy assignment (which NumPy does not promise), and faster with intp indices
    than with int32 ones; a maximum does not depend on the order of the updates.
    """
    np.maximum.at(out, index, values)


def cell_indices(
    xy: ArrayLike, size: int, resolution_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel of each point under the module's convention (float32 arithmetic, see above).

    Args:
        xy: ``[N, 2]`` (or ``[N, >=2]``, extra columns ignored) x, y in metres, sensor frame;
            converted to float32 like every scan.
        size: image side, pixels.
        resolution_m: pixel side, metres.

    Returns:
        ``rows`` int64 ``[N]``, ``cols`` int64 ``[N]``, ``inside`` bool ``[N]``. Rows and
        columns of points outside the image are clamped to ``-1`` or ``size``.

    Raises:
        ValueError: bad shape, NaN or infinite coordinates.
    """
    arr = np.asarray(xy)
    if arr.ndim != 2 or arr.shape[1] < 2:
        raise ValueError(f"xy: expected an [N, 2] array, got shape {arr.shape}")
    uw = arr[:, :2].astype(np.float32)
    if not np.isfinite(uw).all():
        raise ValueError("xy: NaN or infinite coordinates")
    uw /= np.float32(resolution_m)
    np.subtract(np.float32(size / 2), uw, out=uw)
    inside: np.ndarray = np.asarray(((uw >= 0) & (uw < size)).all(axis=1))
    np.clip(uw, -1, size, out=uw)
    np.floor(uw, out=uw)
    ij = uw.astype(np.int64)
    return ij[:, 0], ij[:, 1], inside


def cell_centers(size: int, resolution_m: float) -> np.ndarray:
    """float64 ``[size, size, 2]``: x, y (metres, sensor frame) of each pixel centre.

    Pixel ``(i, j)`` holds ``u = size/2 - x/res`` in ``[i, i + 1)``, so its centre is at
    ``x = res * (size/2 - i - 0.5)`` and ``y = res * (size/2 - j - 0.5)``.
    """
    c = resolution_m * (size / 2 - np.arange(size, dtype=np.float64) - 0.5)
    out = np.empty((size, size, 2), dtype=np.float64)
    out[..., 0] = c[:, None]
    out[..., 1] = c[None, :]
    return out


@lru_cache(maxsize=256)
def _float32_threshold(bound: float, offset: float, lower: bool) -> np.float32:
    """The float32 ``t`` with ``z + f32(offset) >= f32(bound)  <=>  z >= t`` (``lower``), or
    ``z + f32(offset) <= f32(bound)  <=>  z <= t`` (upper), for every float32 ``z``.

    ``z -> z + c`` rounded to float32 is non-decreasing, so each condition holds on a ray of
    float32 values; its end is found by bisection over the float32 values in their order (a
    walk ulp by ulp from the rounded guess takes ~2**30 steps when ``bound == offset``, where
    the end sits among the denormals near 0). Testing the raw z column against ``t`` then equals
    testing the height, without computing it for every point; cached, as it costs ~0.1 ms.
    """
    b, c = np.float32(bound), np.float32(offset)

    def ok(t: np.float32) -> bool:
        h = t + c
        return bool(h >= b) if lower else bool(h <= b)

    # float32 values <-> integers in the same order (+0.0 and -0.0 share key 0).
    def key(t: np.float32) -> int:
        i = int(np.float32(t).view(np.int32))
        return i if i >= 0 else -(i & 0x7FFFFFFF)

    def value(k: int) -> np.float32:
        bits = k if k >= 0 else (-k) | -0x80000000
        return np.float32(np.array(bits, dtype=np.int64).astype(np.int32).view(np.float32)[()])

    guess = np.float32(b - c)
    span = np.float32(max(abs(float(guess)), 1.0) * 1e-3)
    inside, outside = (guess + span, guess - span) if lower else (guess - span, guess + span)
    if not ok(inside) or ok(outside):
        raise ValueError(f"cannot bracket the float32 height threshold for {bound} - {offset}")
    lo_k, hi_k = sorted((key(inside), key(outside)))
    # ok() holds on one side of the boundary: find the last key where it holds.
    ok_high = ok(value(hi_k))
    while hi_k - lo_k > 1:
        mid = (lo_k + hi_k) // 2
        if ok(value(mid)) == ok_high:
            hi_k = mid
        else:
            lo_k = mid
    return value(hi_k) if ok_high else value(lo_k)


def _z_window(config: BEVConfig) -> tuple[np.float32, np.float32]:
    """float32 ``(lo, hi)``: a point is kept iff ``lo <= z <= hi`` (see the module docstring)."""
    return (
        _float32_threshold(config.z_min_m, config.height_offset_m, True),
        _float32_threshold(config.z_max_m, config.height_offset_m, False),
    )


def _kept_xyz(cloud: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """float32 ``[3, K]`` x, y, z rows of the points where ``mask`` holds.

    A 16-byte ``[N, 4]`` row is selected as one complex128 element: 1-D boolean indexing is
    about 12x faster than 2-D ``cloud[mask]`` here; the transpose then makes each coordinate
    contiguous so the arithmetic below runs on SIMD loops.
    """
    if cloud.shape[1] == 4:
        rows = cloud.view(np.complex128)[:, 0][mask].view(np.float32).reshape(-1, 4)
    else:
        rows = cloud.take(np.flatnonzero(mask), axis=0)
    xyz = np.empty((3, len(rows)), dtype=np.float32)
    np.copyto(xyz, rows[:, :3].T)
    return xyz


def mnth_image(points: ArrayLike, config: BEVConfig | None = None) -> np.ndarray:
    """The MNTH image of one scan.

    Args:
        points: ``[N, 3]`` or ``[N, 4]`` (x, y, z[, intensity]) metres, sensor frame (x
            forward, y left, z up); converted to float32 (the scan dtype) first.
        config: grid and height window; ``BEVConfig()`` (the ``cpu`` preset) if None.

    Returns:
        float32 ``[size, size]`` in ``[0, 1]``: per pixel the maximum normalised height of the
        points kept there, 0 where none (exact definition in the module docstring).

    Raises:
        ValueError: bad shape; NaN or infinite z anywhere, or x, y of a point inside the
            height window (the other values are never read; intensity is ignored).
    """
    config = config or BEVConfig()
    cloud = as_cloud(points)
    size = config.size
    image = np.zeros(size * size + 1, dtype=np.float32)  # the last cell collects misses

    z = cloud[:, 2].copy()  # one strided pass; everything after runs on contiguous data
    if not np.isfinite(np.dot(z, z)):
        raise_non_finite(cloud, slice(2, 3))
    lo, hi = _z_window(config)
    mask = z >= lo
    mask &= z <= hi
    xyz = _kept_xyz(cloud, mask)
    del z, mask

    uw = xyz[:2]  # x, y -> u, w in place
    uw /= np.float32(config.resolution_m)
    np.subtract(np.float32(size / 2), uw, out=uw)
    if not (np.isfinite(uw.max(initial=0.0)) and np.isfinite(uw.min(initial=0.0))):
        raise_non_finite(cloud, slice(0, 2))
    lands = uw >= 0
    lands &= uw < size
    miss = lands[0] & lands[1]
    np.logical_not(miss, out=miss)
    with np.errstate(invalid="ignore"):  # far misses overflow int32; they go to the spare cell
        ij = uw.astype(np.int32)  # truncation is floor for every u, w >= 0 that lands
    flat = ij[0] * np.int32(size)
    flat += ij[1]
    np.copyto(flat, size * size, where=miss)

    value = xyz[2]  # z -> h -> v in place
    value += np.float32(config.height_offset_m)
    z_min = np.float32(config.z_min_m)
    value -= z_min
    value /= np.float32(config.z_max_m) - z_min
    scatter_max(image, flat.astype(np.intp), value)
    return image[:-1].reshape(size, size)
