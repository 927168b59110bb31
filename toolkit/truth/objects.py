"""The object library of pasted changes: real objects cut from real scans at run time.

An object is a connected cluster of points above the ground (Chamelion's pseudo-change
generator and Real3D-Aug take their objects the same way): the ground height is the lowest
point per ``ground_cell_m`` square (smoothed over its neighbours), points between
``min_height_m`` and ``cap_m`` above it are voxelised at ``voxel_m`` and split into
26-connected components (scipy.ndimage.label). A component is an object when it has at least
``min_points`` points, a footprint between ``min_size_m`` and ``max_size_m`` on its longer
side, is at least ``min_top_m`` tall and stays below ``cap_m`` (a component reaching the cap is
part of a wall, a tree or a building: not a movable object).

Objects are stored in their own frame: x, y centred on the footprint's box, z = 0 at the
ground under it, so one can be set down anywhere on the ground (:func:`place`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from toolkit.core.config import check_fields, param
from toolkit.core.geometry import transform_points


@dataclass(frozen=True)
class LibraryConfig:
    ground_cell_m: float = param(2.0, "square whose lowest point is the ground height [m]", "> 0")
    min_height_m: float = param(0.25, "points this far above the ground can be objects [m]", "> 0")
    cap_m: float = param(
        3.0, "a cluster reaching this height is structure, not an object [m]", "> 0"
    )
    voxel_m: float = param(0.3, "voxel of the connected components [m]", "> 0")
    min_points: int = param(60, "fewest points of an object", ">= 1")
    min_size_m: float = param(0.4, "shortest longer footprint side of an object [m]", "> 0")
    max_size_m: float = param(5.0, "longest footprint side of an object [m]", "> 0")
    min_top_m: float = param(0.8, "an object reaches at least this height [m]", "> 0")
    max_range_m: float = param(30.0, "objects are cut within this range of the sensor [m]", "> 0")

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class LibraryObject:
    """One real object, in its own frame (module docstring).

    Attributes:
        points: float32 ``[N, 4]`` x, y, z above the ground, intensity.
        source: where it was cut (``file#cluster``).
    """

    points: np.ndarray
    source: str

    @property
    def size_m(self) -> tuple[float, float, float]:
        """Length, width (x, y extent) and height [m]."""
        ext = self.points[:, :3].max(axis=0) - self.points[:, :3].min(axis=0)
        return float(ext[0]), float(ext[1]), float(self.points[:, 2].max())

    @property
    def radius_m(self) -> float:
        """Radius of the footprint around the object's origin [m]."""
        return float(np.hypot(self.points[:, 0], self.points[:, 1]).max())


def ground_height(xyz: np.ndarray, cell_m: float) -> np.ndarray:
    """float64 ``[N]``: the ground height under each point ``[N, 3]``: the lowest point of its
    ``cell_m`` square, or of the square's 8 neighbours plus 0.3 m when that is lower (a square
    an object covers whole has no ground point of its own)."""
    ij = np.floor(xyz[:, :2] / cell_m).astype(np.int64)
    ij -= ij.min(axis=0)
    shape = tuple(int(s) + 1 for s in ij.max(axis=0))
    lowest = np.full(shape, np.inf)
    np.minimum.at(lowest, (ij[:, 0], ij[:, 1]), xyz[:, 2])
    filled = np.where(np.isfinite(lowest), lowest, np.inf)
    around = ndimage.minimum_filter(filled, size=3, mode="nearest")
    ground = np.minimum(filled, around + 0.3)
    return ground[ij[:, 0], ij[:, 1]]


def cut_objects(points: np.ndarray, config: LibraryConfig, source: str = "") -> list[LibraryObject]:
    """The objects of one scan ``[N, 4]`` (levelled sensor frame, metres; module docstring),
    in the order of their components."""
    xyz = np.asarray(points, dtype=np.float64)[:, :3]
    near = np.hypot(xyz[:, 0], xyz[:, 1]) <= config.max_range_m
    xyz_n, pts_n = xyz[near], np.asarray(points)[near]
    if not len(xyz_n):
        return []
    height = xyz_n[:, 2] - ground_height(xyz_n, config.ground_cell_m)
    above = (height >= config.min_height_m) & (height <= config.cap_m + config.voxel_m)
    if not above.any():
        return []
    v = np.floor(np.c_[xyz_n[above, :2], height[above]] / config.voxel_m).astype(np.int64)
    v -= v.min(axis=0)
    grid = np.zeros(tuple(int(s) + 1 for s in v.max(axis=0)), dtype=bool)
    grid[v[:, 0], v[:, 1], v[:, 2]] = True
    labels, n = ndimage.label(grid, structure=np.ones((3, 3, 3), dtype=bool))
    point_label = labels[v[:, 0], v[:, 1], v[:, 2]]
    idx_above = np.flatnonzero(above)
    out = []
    order = np.argsort(point_label, kind="stable")
    bounds = np.searchsorted(point_label[order], np.arange(1, n + 2))
    for k in range(n):
        members = idx_above[order[bounds[k] : bounds[k + 1]]]
        if len(members) < config.min_points:
            continue
        h = height[members]
        if h.max() > config.cap_m or h.max() < config.min_top_m:
            continue
        lo, hi = xyz_n[members, :2].min(axis=0), xyz_n[members, :2].max(axis=0)
        side = float((hi - lo).max())
        if not config.min_size_m <= side <= config.max_size_m:
            continue
        obj = pts_n[members].astype(np.float32).copy()
        obj[:, :2] -= ((lo + hi) / 2).astype(np.float32)
        obj[:, 2] = h.astype(np.float32)
        out.append(LibraryObject(obj, f"{source}#{k + 1}"))
    return out


def build_library(
    scans: Iterable[tuple[str, np.ndarray]], config: LibraryConfig | None = None
) -> list[LibraryObject]:
    """Every object of ``(name, levelled points [N, 4])`` scans, in scan then cluster order."""
    config = config or LibraryConfig()
    out: list[LibraryObject] = []
    for name, points in scans:
        out.extend(cut_objects(points, config, name))
    return out


def place(
    obj: LibraryObject, x_m: float, y_m: float, ground_z_m: float, yaw_rad: float
) -> np.ndarray:
    """float32 ``[N, 4]``: the object turned by ``yaw_rad`` and set on the ground at world
    ``(x_m, y_m, ground_z_m)``."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    T = np.array([[c, -s, 0, x_m], [s, c, 0, y_m], [0, 0, 1, ground_z_m], [0, 0, 0, 1.0]])
    out = obj.points.copy()
    out[:, :3] = transform_points(T, obj.points[:, :3].astype(np.float64)).astype(np.float32)
    return out


__all__ = [
    "LibraryConfig",
    "LibraryObject",
    "build_library",
    "cut_objects",
    "ground_height",
    "place",
]
