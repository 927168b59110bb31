"""Scan Context (Kim & Kim, IROS 2018): a polar max-height image, its keys and its distance.

A scan becomes a ``rings x sectors`` image: ring = radial bin out to ``max_range_m``, sector =
azimuthal bin of ``360 / sectors`` degrees counter-clockwise from the sensor's x axis, value =
the largest height in the bin. Used as the non-learned retrieval baseline and as an alternative
image representation (DESIGN.md, "Representations").

The public implementations disagree; the default follows the C++ reference
(irapkaist/scancontext ``Scancontext.cpp``, ``SCManager``) and every other convention is an
option:

=====================  ==============================  =======================================
option                 default (C++ reference)         alternative
=====================  ==============================  =======================================
``bin_index``          ``ceil``: ring = max(min(R,     ``floor``: ring = min(floor(t_r), R-1),
                       ceil(t_r)), 1) - 1, same for    same for the sector (the Python port,
                       the sector                      gisbi-kim/PyICP-SLAM ``pt2rs``)
``height_offset_m``    2.0 (``LIDAR_HEIGHT``)          0 for raw sensor heights
``min_points_per_bin`` 1                               5, as some ports use against stray returns
``ring_key``           ``mean``: row mean              ``occupancy``: share of non-empty bins
                       (``makeRingkeyFromScancontext``) per ring, the paper's ||r_i||_0 / N_s
``search``             ``sector_key``: align sector    ``all``: every shift (PyICP-SLAM
                       keys, then +-``search_radius``  ``distance_sc``)
                       columns (``distanceBtnScan-
                       Context``, SEARCH_RATIO 0.1)
=====================  ==============================  =======================================

Exact per-point definition (``f32``: float32 operations, the scan dtype; angles in float64)::

    r   = sqrt(x * x + y * y)                         # f32; points with r > max_range_m dropped
    t_r = r * f32(rings / max_range_m)                # f32, in [0, rings]
    th  = atan2(y, x), plus 2*pi where negative       # float64 (libm, like math.atan2)
    t_s = th / (2 * pi) * sectors                     # float64, in [0, sectors]
    ring, sector from t_r, t_s by ``bin_index``
    bin value = max over its points of (z + f32(height_offset_m)), f32

Empty bins (fewer than ``min_points_per_bin`` points) are 0; as in the C++ code (which fills with
-1000 and resets untouched bins to 0) a bin whose highest point is below zero keeps its negative
value. Points beyond ``max_range_m`` are dropped (the C++ ``continue``; PyICP-SLAM clamps them
into the last ring instead). tests/toolkit/image/test_scancontext.py checks bit-for-bit
agreement with a per-point loop over exactly these operations.

Why the vectorised code computes the angle in float32: a float64 ``arctan2`` over a whole scan
costs as much as the rest together. The float32 one is accurate to a few ulps, so it gives the
float64 sector for every point except those within a hair of a sector edge
(:data:`_EDGE_MARGIN_PER_SECTOR` times ``sectors``, about 55 of a 127k-point KITTI scan); those
few are recomputed in float64, and those within 1e-9 of an edge with ``math.atan2``. That makes
the result independent of numpy's SIMD dispatch too: numpy's float64 ``arctan2`` (SVML on
AVX-512) differs from libm in the last bit for ~7% of inputs.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from toolkit.core.config import param
from toolkit.core.errors import ConfigError
from toolkit.image.bev import as_cloud, raise_non_finite, scatter_max

log = logging.getLogger(__name__)

_TWO_PI = 2.0 * math.pi
#: Half-width, in sectors per sector, of the band around each sector edge where the float32
#: angle is not trusted. float32 ``arctan2`` is good to a few ulps (< 1e-6 rad): on KITTI the
#: float32 sector coordinate is within 4.9e-6 of the float64 one at 60 sectors, against a band
#: of 60 * 2**-18 = 2.3e-4 (45x); a test checks the bound on a real scan.
_EDGE_MARGIN_PER_SECTOR = 2.0**-18
#: Bin indices are built exactly in float32 arithmetic, so rings * sectors stays below 2**24.
_MAX_BINS = 2**24 - 2


@dataclass(frozen=True)
class ScanContextConfig:
    """Scan Context layout and matching; defaults follow the C++ reference of Kim & Kim."""

    rings: int = param(20, "number of rings N_r, radial bins (Kim & Kim 2018: 20)")
    sectors: int = param(60, "number of sectors N_s, 360/N_s degrees each (Kim & Kim 2018: 60)")
    max_range_m: float = param(80.0, "L_max, metres; farther points are dropped (paper: 80)")
    height_offset_m: float = param(2.0, "added to sensor z, metres (C++ LIDAR_HEIGHT = 2.0)")
    bin_index: Literal["ceil", "floor"] = param(
        "ceil", "ring/sector rounding: ceil (C++ reference) or floor (PyICP-SLAM port)"
    )
    min_points_per_bin: int = param(1, "bins with fewer points are empty (C++: 1)")
    ring_key: Literal["mean", "occupancy"] = param(
        "mean", "ring key: row mean (C++) or share of non-empty bins (paper)"
    )
    search: Literal["sector_key", "all"] = param(
        "sector_key", "yaw search: sector-key alignment +- search radius (C++) or all shifts"
    )
    search_ratio: float = param(
        0.1, "C++ SEARCH_RATIO: the sector-key search tries +-round(0.5 * ratio * sectors) shifts"
    )

    def __post_init__(self) -> None:
        for name in ("rings", "sectors", "min_points_per_bin"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(
                    f"ScanContextConfig.{name} must be a positive integer, got {value!r}"
                )
        if self.rings * self.sectors > _MAX_BINS:
            raise ConfigError(
                f"ScanContextConfig: rings * sectors must be at most {_MAX_BINS}, "
                f"got {self.rings} * {self.sectors}"
            )
        if not (math.isfinite(self.max_range_m) and self.max_range_m > 0):
            raise ConfigError(
                f"ScanContextConfig.max_range_m must be a positive number, got {self.max_range_m!r}"
            )
        if not (math.isfinite(self.height_offset_m) and abs(self.height_offset_m) <= 1e4):
            raise ConfigError(
                "ScanContextConfig.height_offset_m must be a finite number of at most 1e4 m, "
                f"got {self.height_offset_m!r}"
            )
        if self.bin_index not in ("ceil", "floor"):
            raise ConfigError(
                f"ScanContextConfig.bin_index must be ceil or floor, got {self.bin_index!r}"
            )
        if self.ring_key not in ("mean", "occupancy"):
            raise ConfigError(
                f"ScanContextConfig.ring_key must be mean or occupancy, got {self.ring_key!r}"
            )
        if self.search not in ("sector_key", "all"):
            raise ConfigError(
                f"ScanContextConfig.search must be sector_key or all, got {self.search!r}"
            )
        if not (0.0 <= self.search_ratio <= 1.0):
            raise ConfigError(
                f"ScanContextConfig.search_ratio must be in [0, 1], got {self.search_ratio!r}"
            )

    @property
    def search_radius(self) -> int:
        """Columns tried on each side of the sector-key shift: C++ ``round(0.5 * ratio * N_s)``
        (half away from zero; 3 for the defaults)."""
        return math.floor(0.5 * self.search_ratio * self.sectors + 0.5)

    @property
    def sector_rad(self) -> float:
        """Angular width of one sector (one column of shift), radians."""
        return _TWO_PI / self.sectors


def _sector_exact(x: list[float], y: list[float], sectors: int, ceil: bool) -> list[int]:
    """Sectors (1-based for ``ceil``, 0-based for ``floor``) of a few points by the float64
    definition with libm's ``atan2`` (``math.atan2``), so they are the same on every CPU."""
    out = []
    for theta in map(math.atan2, y, x):
        t = (theta + _TWO_PI if theta < 0 else theta) / _TWO_PI * sectors
        out.append(min(max(math.ceil(t), 1), sectors) if ceil else min(math.floor(t), sectors - 1))
    return out


def _sectors(neg_xy: np.ndarray, config: ScanContextConfig, work: np.ndarray) -> np.ndarray:
    """float32 ``[N]`` sector per point (1-based for ``ceil``, 0-based for ``floor``).

    ``atan2(-y, -x) + pi`` is the angle in ``[0, 2 pi]`` without a branch; it is taken in float32
    for every point and in float64 (:func:`_sector_exact`) for the few near an edge. ``work``
    (float32 ``[N]``) is scratch space.
    """
    sectors = config.sectors
    ceil = config.bin_index == "ceil"
    t = np.arctan2(neg_xy[1], neg_xy[0], out=work)
    t *= np.float32(sectors / _TWO_PI)
    t += np.float32(sectors / 2)
    sector = np.ceil(t) if ceil else np.floor(t)
    # |t - sector| in [0, 1); near an edge iff it is within the margin of 0 or 1. After
    # subtracting the margin, that is "negative or above 1 - 2 margin": as uint32 bit patterns
    # (sign bit set for negatives) one unsigned comparison.
    margin = np.float32(_EDGE_MARGIN_PER_SECTOR * sectors)
    if ceil:
        np.subtract(sector, t, out=t)
    else:
        np.subtract(t, sector, out=t)
    t -= margin
    limit = (np.float32(1) - 2 * margin).view(np.uint32)
    near_edge = np.flatnonzero(t.view(np.uint32) > limit)
    if len(near_edge):
        sector[near_edge] = _sectors_near_edges(neg_xy[:, near_edge], sectors, ceil)
    return sector


def _sectors_near_edges(neg_xy: np.ndarray, sectors: int, ceil: bool) -> np.ndarray:
    """float32 sectors of the points ``[2, K]`` (rows -x, -y) near an edge, by the float64
    definition: numpy's float64 ``arctan2`` first (vectorised: a synthetic cloud can put many
    points on edges), ``math.atan2`` for the points whose sector coordinate is within 1e-9 of
    an integer, where numpy's last-bit differences from libm could matter."""
    x = -neg_xy[0].astype(np.float64)
    y = -neg_xy[1].astype(np.float64)
    theta = np.arctan2(y, x)
    theta[theta < 0] += _TWO_PI
    t = theta / _TWO_PI * sectors
    if ceil:
        sector = np.clip(np.ceil(t), 1, sectors)
    else:
        sector = np.minimum(np.floor(t), sectors - 1)
    tight = np.flatnonzero(np.abs(t - np.rint(t)) < 1e-9)
    if len(tight):
        sector[tight] = _sector_exact(x[tight].tolist(), y[tight].tolist(), sectors, ceil)
    return sector.astype(np.float32)


def scan_context(points: ArrayLike, config: ScanContextConfig | None = None) -> np.ndarray:
    """The Scan Context of one scan.

    Args:
        points: ``[N, 3]`` or ``[N, 4]`` (x, y, z[, intensity]) metres, sensor frame (x
            forward, y left, z up); converted to float32 (the scan dtype) first.
        config: layout; ``ScanContextConfig()`` (the C++ reference) if None.

    Returns:
        float32 ``[rings, sectors]``: row = ring (0 innermost), column = sector (0 starts at
        the +x axis, counter-clockwise), value = highest ``z + height_offset_m`` in the bin
        (metres), 0 for empty bins (exact definition in the module docstring).

    Raises:
        ValueError: bad shape; NaN in x or y, or a non-finite height in a bin that is kept
            (a height of -inf counts as no return).
    """
    config = config or ScanContextConfig()
    cloud = as_cloud(points)
    rings, sectors = config.rings, config.sectors
    n_bins = rings * sectors

    # Four float32 [N] buffers in all (neg_xy counts two): fresh memory costs page faults.
    neg_xy = np.empty((2, len(cloud)), dtype=np.float32)
    np.negative(cloud[:, :2].T, out=neg_xy)  # contiguous rows -x, -y for SIMD ufuncs
    t_r = neg_xy[0] * neg_xy[0]
    work = np.multiply(neg_xy[1], neg_xy[1])
    t_r += work
    np.sqrt(t_r, out=t_r)
    if np.isnan(t_r.max(initial=0.0)):
        raise_non_finite(cloud, slice(0, 2))
    far = t_r > np.float32(config.max_range_m)
    t_r *= np.float32(rings / config.max_range_m)
    if config.bin_index == "ceil":
        np.ceil(t_r, out=t_r)
        np.clip(t_r, 1, rings, out=t_r)
        first = np.float32(sectors + 1)  # 1-based ring and sector -> 0-based flat index
    else:
        np.floor(t_r, out=t_r)
        np.minimum(t_r, rings - 1, out=t_r)
        first = np.float32(0)
    flat = t_r  # exact: small integers in float32
    flat *= np.float32(sectors)
    flat += _sectors(neg_xy, config, work)
    flat -= first
    np.copyto(flat, np.float32(n_bins), where=far)  # dropped points go to a spare bin
    # float32 -> int32 -> intp measured faster than one float -> intp cast; the intp indices
    # reuse the x, y rows (no longer needed, and exactly N int64 long).
    index32 = work.view(np.int32)
    np.copyto(index32, flat, casting="unsafe")
    if np.dtype(np.intp).itemsize == 8:
        index = neg_xy.reshape(-1).view(np.intp)
        np.copyto(index, index32)
    else:
        index = index32.astype(np.intp)

    top = np.full(n_bins + 1, -np.inf, dtype=np.float32)
    with np.errstate(invalid="ignore"):  # a NaN height propagates; it is reported below
        scatter_max(top, index, cloud[:, 2])
    top = top[:n_bins]
    if config.min_points_per_bin > 1:
        empty = np.bincount(index, minlength=n_bins + 1)[:n_bins] < config.min_points_per_bin
    else:
        empty = top == -np.inf
    desc = top + np.float32(config.height_offset_m)
    desc[empty] = 0.0
    if not np.isfinite(desc).all():
        raise_non_finite(cloud, slice(0, 3))
    return desc.reshape(rings, sectors)


def _as_desc(desc: ArrayLike, name: str, ndim: int | None = None) -> np.ndarray:
    arr = np.asarray(desc, dtype=np.float64)
    if arr.ndim < 2 or (ndim is not None and arr.ndim != ndim):
        want = "[rings, sectors]" if ndim == 2 else "[..., rings, sectors]"
        if ndim == 3:
            want = "[M, rings, sectors]"
        raise ValueError(f"{name}: expected a {want} Scan Context, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: NaN or infinite values")
    return arr


def ring_key(desc: ArrayLike, config: ScanContextConfig | None = None) -> np.ndarray:
    """Rotation-invariant ring key: float64 ``[..., rings]`` of ``desc [..., rings, sectors]``.

    ``mean``: each ring's mean over its sectors (C++ ``makeRingkeyFromScancontext``, empty bins
    count as 0); ``occupancy``: the share of its non-empty bins (Kim & Kim 2018). A column shift
    (a yaw rotation) leaves it unchanged, which is why retrieval indexes it.
    """
    config = config or ScanContextConfig()
    arr = _as_desc(desc, "desc")
    if config.ring_key == "mean":
        return arr.mean(axis=-1)
    return (arr != 0).mean(axis=-1)


def sector_key(desc: ArrayLike) -> np.ndarray:
    """Sector key: float64 ``[..., sectors]``, each column's mean over the rings (C++
    ``makeSectorkeyFromScancontext``); it rolls with the columns, so aligning two sector keys
    estimates the shift cheaply."""
    return _as_desc(desc, "desc").mean(axis=-2)


def shift_to_yaw(shift: int, sectors: int) -> float:
    """The yaw, radians in ``(-pi, pi]``, of a :func:`distance` column shift.

    With ``p_a = R_z(yaw) @ p_b`` (the rotation of ``T_a_b``, sensor b's heading seen from
    sensor a), ``np.roll(desc_b, shift, axis=1)`` matches ``desc_a`` for ``yaw = shift * 2 pi /
    sectors``, to within one sector.
    """
    yaw = (shift % sectors) * _TWO_PI / sectors
    return yaw - _TWO_PI if yaw > math.pi else yaw


#: Candidates handled per vectorised block in :func:`distance_batch` (memory: 3 x block x
#: sectors**2 float64, 22 MB at 60 sectors).
_BLOCK = 256


def _all_shift_distances(query: np.ndarray, cands: np.ndarray) -> np.ndarray:
    """float64 ``[M, S]``: distDirectSC between ``query`` and each candidate rolled by s.

    For shift s, column j of ``roll(c, s)`` is column ``(j - s) % S`` of c. The cosine of every
    column pair comes from one Gram matrix; pairs with an all-zero column are skipped (C++
    ``norm() == 0``), and a shift with no pair left scores 1.0 (C++ would return NaN).
    """
    sectors = query.shape[1]
    gram = np.matmul(query.T[None], cands)  # [M, S, S]: query column j . candidate column k
    norms = np.linalg.norm(query, axis=0)[None, :, None] * np.linalg.norm(cands, axis=1)[:, None, :]
    valid = norms > 0
    cos = np.divide(gram, norms, out=np.zeros_like(gram), where=valid)
    j = np.arange(sectors)
    k = (j[None, :] - j[:, None]) % sectors  # [shift, column]
    total = cos[:, j[None, :], k].sum(axis=-1)  # [M, shift]
    count = valid[:, j[None, :], k].sum(axis=-1)
    return np.where(count > 0, 1.0 - total / np.maximum(count, 1), 1.0)


def _sector_key_shift(query: np.ndarray, cands: np.ndarray) -> np.ndarray:
    """int64 ``[M]``: the shift minimising ``|vkey_q - roll(vkey_c, s)|`` (first on ties, as
    the C++ strict ``<`` loop over ascending shifts)."""
    sectors = query.shape[1]
    vq = query.mean(axis=0)
    vc = cands.mean(axis=1)
    j = np.arange(sectors)
    k = (j[None, :] - j[:, None]) % sectors
    diff = vq[None, None, :] - vc[:, k]  # [M, shift, S]
    return np.argmin(np.einsum("msj,msj->ms", diff, diff), axis=1)


def distance_batch(
    query: ArrayLike, candidates: ArrayLike, config: ScanContextConfig | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Scan Context distance of one query to many candidates.

    Args:
        query: ``[rings, sectors]`` descriptor (``desc_a``).
        candidates: ``[M, rings, sectors]`` descriptors (each a ``desc_b``).
        config: ``search`` mode and radius.

    Returns:
        ``dist`` float64 ``[M]`` and ``shift`` int64 ``[M]``: see :func:`distance`.
    """
    config = config or ScanContextConfig()
    q = _as_desc(query, "query", ndim=2)
    c = _as_desc(candidates, "candidates", ndim=3)
    if c.shape[1:] != q.shape:
        raise ValueError(f"candidates: shape {c.shape} does not match query shape {q.shape}")
    sectors = q.shape[1]
    dists = np.empty(len(c))
    shifts = np.empty(len(c), dtype=np.int64)
    for start in range(0, len(c), _BLOCK):
        block = c[start : start + _BLOCK]
        table = _all_shift_distances(q, block)
        if config.search == "sector_key":
            radius = min(config.search_radius, sectors // 2)
            offsets = np.arange(-radius, radius + 1)
            allowed = (_sector_key_shift(q, block)[:, None] + offsets[None, :]) % sectors
            masked = np.full_like(table, np.inf)
            rows = np.arange(len(block))[:, None]
            masked[rows, allowed] = table[rows, allowed]
            table = masked
        best = np.argmin(table, axis=1)  # first minimum = smallest shift, like C++'s sorted list
        dists[start : start + len(block)] = table[np.arange(len(block)), best]
        shifts[start : start + len(block)] = best
    return dists, shifts


def distance(
    desc_a: ArrayLike, desc_b: ArrayLike, config: ScanContextConfig | None = None
) -> tuple[float, int]:
    """Scan Context distance and the column shift that achieves it (C++ distanceBtnScanContext).

    ``dist = 1 - mean cosine similarity`` over the column pairs where both columns are non-zero
    (C++ ``distDirectSC``), minimised over the shifts the ``search`` mode allows; 0 for
    identical descriptors, at most 1 for non-negative ones.

    Returns:
        ``(dist, shift)``: ``np.roll(desc_b, shift, axis=1)`` is the best match of ``desc_a``,
        ``shift`` in ``[0, sectors)``. If cloud b is cloud a rotated by ``+k`` sectors about z,
        ``shift = -k mod sectors``; :func:`shift_to_yaw` turns it into radians.
    """
    a = _as_desc(desc_a, "desc_a", ndim=2)
    dist, shift = distance_batch(a, _as_desc(desc_b, "desc_b", ndim=2)[None], config)
    return float(dist[0]), int(shift[0])
