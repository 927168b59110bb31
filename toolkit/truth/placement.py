"""Where pasted objects go and how they are drawn into scans (:mod:`toolkit.truth.paste`).

:func:`draw_place` draws a library object, a heading and a spot 4-20 m from a scan of the
target session until the spot is free, observed ground in that scan and in the other
session's nearest scan (no point above the ground within the footprint plus
``clearance_m``, at least 10 returns there), at least 3 m from every object placed before, and
the object shows at least ``min_returns`` returns there. :func:`paste_into` renders a world
object into every scan within ``reach_m`` (:func:`toolkit.truth.beams.render_object`): into
the scan itself (its shadow carved), or, for the removed-object truth, kept beside it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from toolkit.core.config import check_fields, param
from toolkit.core.errors import ConfigError
from toolkit.core.geometry import invert, transform_points
from toolkit.datasets.scan import Session
from toolkit.truth.beams import BeamPattern, beam_pattern, render_object
from toolkit.truth.objects import LibraryConfig, LibraryObject, ground_height, place


@dataclass(frozen=True)
class PasteConfig:
    seed: int = param(0, "seed of every draw (objects, places, headings)", ">= 0")
    added: int = param(4, "objects pasted into the live session (added changes)", ">= 0")
    removed: int = param(4, "objects pasted into the map session only (removed changes)", ">= 0")
    min_range_m: float = param(
        4.0, "nearest an object is set from the scan it is placed by [m]", "> 0"
    )
    max_range_m: float = param(20.0, "farthest an object is set from that scan [m]", "> 0")
    reach_m: float = param(60.0, "scans within this distance of an object show it [m]", "> 0")
    clearance_m: float = param(0.5, "free ground kept around an object's footprint [m]", ">= 0")
    splat_m: float = param(0.1, "radius each object point covers in the range image [m]", "> 0")
    margin_m: float = param(
        0.1, "a scan return this much nearer than the object hides it [m]", ">= 0"
    )
    min_returns: int = param(
        30, "returns an object shows the scan it is placed by, at least", ">= 1"
    )
    tries: int = param(400, "draws per object before giving up", ">= 1")
    library: LibraryConfig = field(default_factory=LibraryConfig)

    def __post_init__(self) -> None:
        check_fields(self)
        if self.max_range_m <= self.min_range_m:
            raise ConfigError("PasteConfig needs max_range_m > min_range_m")
        if self.added + self.removed < 1:
            raise ConfigError("nothing to paste: added + removed must be at least 1")


@dataclass
class EditedScan:
    """A scan being edited: world points, levelled-ground heights, and its pasted ids."""

    points: np.ndarray  # float32 [N, 4] sensor frame (edited in place of the original)
    pose: np.ndarray
    stamp: int
    ids: np.ndarray  # int32 [N]: 0 = the real scan's, k = pasted object k
    removed: list[np.ndarray] = field(default_factory=list)  # live only: [K, 4] x, y, z, id
    pattern: BeamPattern | None = None  # of the real scan, before anything was pasted
    _cache: tuple[np.ndarray, cKDTree] | None = None

    def world(self) -> tuple[np.ndarray, cKDTree]:
        """World points ``[N, 3]`` and a tree of their x, y (rebuilt after an edit)."""
        if self._cache is None:
            w = transform_points(self.pose, self.points[:, :3].astype(np.float64))
            self._cache = (w, cKDTree(w[:, :2]))
        return self._cache

    def edit(self, keep: np.ndarray, new: np.ndarray, oid: int) -> None:
        self.points = np.concatenate([self.points[keep], new]).astype(np.float32)
        self.ids = np.concatenate([self.ids[keep], np.full(len(new), oid, np.int32)])
        self._cache = None


@dataclass(frozen=True)
class Placed:
    """One pasted object: its id, side (added / removed), library source and pose."""

    id: int
    side: str
    source: str
    x_m: float
    y_m: float
    ground_z_m: float
    yaw_rad: float
    size_m: tuple[float, float, float]
    scans: int = 0  # scans it shows in (live scans for added, map scans for removed)
    points: int = 0  # its returns over those scans

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def free_ground(
    scan: EditedScan, xy: np.ndarray, radius: float, config: PasteConfig
) -> float | None:
    """Ground height at world ``xy`` if the scan saw ground there and nothing on it, else None."""
    world, tree = scan.world()
    near = tree.query_ball_point(xy, radius + config.clearance_m)
    if len(near) < 10:  # ground the scan never saw (beyond its reach, or in a shadow)
        return None
    pts = world[near]
    height = pts[:, 2] - ground_height(pts, config.library.ground_cell_m)
    if (height > config.library.min_height_m).any():
        return None
    return float(np.median(pts[:, 2]))


def draw_place(
    rng: np.random.Generator,
    side: str,
    target: list[EditedScan],
    other: list[EditedScan],
    library: Sequence[LibraryObject],
    placed: list[Placed],
    config: PasteConfig,
) -> Placed | None:
    """Draw places until one is free in the target scan and the other session's nearest."""
    other_xy = np.array([s.pose[:2, 3] for s in other])
    for _ in range(config.tries):
        scan = target[int(rng.integers(len(target)))]
        obj = library[int(rng.integers(len(library)))]
        r = rng.uniform(config.min_range_m, config.max_range_m)
        a, yaw = rng.uniform(-np.pi, np.pi), rng.uniform(-np.pi, np.pi)
        xy = scan.pose[:2, 3] + r * np.array([np.cos(a), np.sin(a)])
        if any(np.hypot(p.x_m - xy[0], p.y_m - xy[1]) < obj.radius_m + 3.0 for p in placed):
            continue
        z = free_ground(scan, xy, obj.radius_m, config)
        nearest = other[int(np.argmin(np.hypot(*(other_xy - xy).T)))]
        if z is None or free_ground(nearest, xy, obj.radius_m, config) is None:
            continue
        spot = place(obj, float(xy[0]), float(xy[1]), z, yaw)
        local = transform_points(invert(scan.pose), spot[:, :3].astype(np.float64))
        assert scan.pattern is not None
        shown = render_object(scan.points, local, scan.pattern, config.splat_m, config.margin_m)
        if len(shown.points) < config.min_returns:  # hidden behind what the scan sees
            continue
        return Placed(
            len(placed) + 1, side, obj.source, float(xy[0]), float(xy[1]), z, float(yaw), obj.size_m
        )
    return None


def paste_into(
    scans: list[EditedScan], world_obj: np.ndarray, oid: int, config: PasteConfig, as_truth: bool
) -> tuple[int, int]:
    """Render a world object into every scan within reach; ``as_truth`` keeps what it shows
    as removed-change truth instead of editing the scan. Returns (scans, points)."""
    shown = points = 0
    centre = world_obj[:, :2].mean(axis=0)
    intensity = float(np.median(world_obj[:, 3]))
    for scan in scans:
        if np.hypot(*(scan.pose[:2, 3] - centre)) > config.reach_m:
            continue
        local = transform_points(invert(scan.pose), world_obj[:, :3].astype(np.float64))
        assert scan.pattern is not None
        out = render_object(scan.points, local, scan.pattern, config.splat_m, config.margin_m)
        if not len(out.points):
            continue
        shown, points = shown + 1, points + len(out.points)
        new = np.c_[out.points, np.full(len(out.points), intensity, np.float32)]
        if as_truth:
            scan.removed.append(np.c_[out.points, np.full(len(out.points), oid, np.float32)])
            continue
        scan.edit(~out.hidden, new, oid)
    return shown, points


def load_scans(session: Session, indices: Sequence[int]) -> list[EditedScan]:
    out = []
    for i in indices:
        s = session[int(i)]
        ids = np.zeros(len(s.points), np.int32)
        out.append(
            EditedScan(s.points.copy(), s.pose, s.stamp, ids, pattern=beam_pattern(s.points))
        )
    return out


__all__ = [
    "EditedScan",
    "PasteConfig",
    "Placed",
    "draw_place",
    "free_ground",
    "load_scans",
    "paste_into",
]
