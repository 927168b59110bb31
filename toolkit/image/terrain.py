"""Height above the terrain a scan sees, for a height band that follows sloped ground.

The BEV band keeps points by their height above *one* ground level under the sensor (``z +
height_offset_m``, :mod:`toolkit.image.bev`). On flat ground that is height above ground
everywhere; on a slope it is not, and two visits of one place from a few metres apart cut the
band through different parts of the scene. Measured on BALM's revisit pair (2.3 m apart, ground
tilted 2-6 deg in the levelled frames, its level under the sensor 0.2-0.4 m apart): only 41-60%
of the live image's occupied pixels lie within a pixel of its map twin's, against 86-97% on its
consecutive frames; with heights taken above each scan's own terrain (this module) 91-93%.

Each scan's terrain is estimated from its own levelled points, so no model travels with a
stack: on square cells of ``cell_m`` (the image window and one cell beyond), the
:data:`PERCENTILE` th percentile of the heights of cells holding at least :data:`MIN_POINTS`
points (ground returns dominate the low end of a cell that objects also occupy); a cell with
fewer takes its nearest estimated cell; no cell lies more than :data:`MAX_RISE` x ``cell_m``
above its lowest neighbour. Points are then moved to their height above that
terrain, and the band keeps ``z_min_m <= z + height_offset_m <= z_max_m`` as before (the
offset is 0 for terrain-relative stacks). Images, the exact and pasted truths and DUFOMap's
rasters all go through :func:`band_frame`, so they agree on every point.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy import ndimage

if TYPE_CHECKING:
    from toolkit.image.bev import BEVConfig

#: Low-end percentile of a cell's heights taken as its ground.
PERCENTILE = 5.0
#: Fewest points for a cell's own ground estimate.
MIN_POINTS = 10
#: Steepest rise of the terrain [m per m] from a cell to its neighbours: a cell that holds only
#: a wall (its foot hidden) would otherwise take the wall's low points as its ground and drop
#: the wall from the band (seen on BALM: "ground" 2-8 m up next to buildings).
MAX_RISE = 0.3


@dataclass(frozen=True)
class Terrain:
    """Ground height [m] per ``cell_m`` cell of a square window of side ``cells * cell_m``
    centred on the sensor (levelled frame), every cell filled."""

    heights: np.ndarray
    cell_m: float

    def below(self, xy: np.ndarray) -> np.ndarray:
        """float32 ``[N]``: the ground height under each point ``[N, >=2]`` (points outside
        the window take the nearest edge cell)."""
        ij = _cells(np.asarray(xy), self.heights.shape[0], self.cell_m)
        return self.heights[ij[:, 0], ij[:, 1]].astype(np.float32)


def _cells(xy: np.ndarray, n: int, cell_m: float) -> np.ndarray:
    """int64 ``[N, 2]``: each point's cell of an ``n x n`` grid centred on the sensor, clipped."""
    ij = np.floor(xy[:, :2].astype(np.float64) / cell_m + n / 2).astype(np.int64)
    return np.clip(ij, 0, n - 1)


def estimate_terrain(levelled: np.ndarray, extent_m: float, cell_m: float) -> Terrain | None:
    """The terrain of levelled points ``[N, >=3]`` over a window of ``extent_m`` (plus a cell
    each side), or None when no cell holds :data:`MIN_POINTS` points."""
    n = int(np.ceil(extent_m / cell_m)) + 2
    pts = np.asarray(levelled)
    ij = _cells(pts, n, cell_m)
    heights = np.full(n * n, np.nan)
    cells, values = cell_percentiles(ij[:, 0] * n + ij[:, 1], pts[:, 2], PERCENTILE, MIN_POINTS)
    heights[cells] = values
    grid = heights.reshape(n, n)
    missing = np.isnan(grid)
    if missing.all():
        return None
    nearest = ndimage.distance_transform_edt(missing, return_distances=False, return_indices=True)
    return Terrain(limit_rise(grid[tuple(nearest)], MAX_RISE * cell_m), cell_m)


def cell_percentiles(
    cell: np.ndarray, z: np.ndarray, q: float, min_count: int
) -> tuple[np.ndarray, np.ndarray]:
    """The cells holding at least ``min_count`` values and the ``q`` th percentile of each
    one's ``z``, equal to ``np.percentile`` (its linear rule) cell by cell, in one sort."""
    order = np.lexsort((z, cell))
    cell, z = cell[order], np.asarray(z, dtype=np.float64)[order]
    if not len(cell):
        return cell, z
    starts = np.flatnonzero(np.r_[True, cell[1:] != cell[:-1]])
    counts = np.diff(np.r_[starts, len(cell)])
    keep = counts >= min_count
    starts, counts = starts[keep], counts[keep]
    pos = (counts - 1) * (q / 100.0)
    low = np.floor(pos).astype(np.int64)
    t = pos - low
    a, b = z[starts + low], z[starts + np.minimum(low + 1, counts - 1)]
    value = np.where(t >= 0.5, b - (b - a) * (1 - t), a + (b - a) * t)  # numpy's own lerp
    return cell[starts], value


def limit_rise(heights: np.ndarray, step_m: float) -> np.ndarray:
    """``heights`` lowered until no cell lies more than ``step_m`` above any of its eight
    neighbours (the largest such surface below them; each pass moves the bound a cell)."""
    out = np.asarray(heights, dtype=np.float64)
    for _ in range(max(out.shape)):
        bound = np.minimum(out, ndimage.minimum_filter(out, size=3, mode="nearest") + step_m)
        if np.array_equal(bound, out):
            break
        out = bound
    return out


def above_terrain(levelled: np.ndarray, terrain: Terrain | None) -> np.ndarray:
    """Levelled points with ``z`` replaced by their height above ``terrain`` (a copy; None:
    unchanged, a scan with no ground to estimate keeps its sensor-relative heights)."""
    if terrain is None or not len(levelled):
        return levelled
    out = np.array(levelled, dtype=np.float32, copy=True)
    out[:, 2] -= terrain.below(out)
    return out


def band_terrain(levelled: np.ndarray, bev: BEVConfig) -> Terrain | None:
    """The terrain the band of ``bev`` follows for these levelled points (None: the band is
    sensor-relative, or no cell holds enough points)."""
    if not bev.terrain_cell_m:
        return None
    return estimate_terrain(levelled, bev.extent_m, bev.terrain_cell_m)


def band_frame(levelled: np.ndarray, bev: BEVConfig) -> np.ndarray:
    """Levelled points in the frame the band of ``bev`` is tested in: unchanged for a
    sensor-relative band, above their own terrain when ``bev.terrain_cell_m`` is set (other
    points above the same terrain: :func:`band_terrain` once, then :func:`above_terrain`)."""
    return above_terrain(levelled, band_terrain(levelled, bev))
