"""Multi-map diagnosis from evidence restricted to each place's own ground (issue 19).

A query image spans 76.8 m, about twice its place's cell, so the mean evidence over the whole
image (the first evidence-based form, since removed; for twin-features: AP 0.473 on seed 0)
mixes the change of neighbouring places into the query's own. Here every pixel goes to the
world through its query's pose and takes the place whose cell holds its centre
(:meth:`toolkit.image.places.PlaceTable.labels`);
a (place, map) pair's score gathers only the pixels on that place's ground, from every query
whose image reaches it, like the truth (:func:`~diagnosis.change.multimap.change_amounts`)
gathers only the objects whose centre lies in the cell.

The per-pixel evidence of a map is any kind of the registry (``twin-features`` through the
map's own classifier, ``learned``) against that map's own twins, or (``None``) the raw twin
pixel difference (:func:`diagnosis.evidence.twin.twin_difference`, a reference that needs no
localizer). :func:`ground_scores` works on arrays; :func:`ground_evidence` computes one map's
evidence maps; :func:`ground_diagnosis` gives the place x map :class:`MultiMapResult`.

Measured by ``benchmarks/bench_multimap.py`` (positive rate 0.50; the bar is 0.75), the
default evidence through each map's own classifier, ``union`` over occupied pixels: AP 0.688
on seed 0 (where the reduction was picked), 0.682 on seed 2; but the area of the place's
occupied ground alone scores 0.691 / 0.602: the table mostly ranks places by how much stands
on them. The reduction is not what limits it (the truth's own pixels as evidence score 0.98);
the evidence finds the changed cars (2.5-3.7x the unchanged pixels') but not the changed tree
crowns, half the truth's area.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
import torch

from diagnosis.change.multimap import (
    MultiMapConfig,
    MultiMapResult,
    flag_relative,
    held_out_queries,
)
from diagnosis.evidence.registry import EvidenceConfig, reads_live_free, reads_twin_free
from diagnosis.localizer.protocol import Localizer
from toolkit.core.config import check_fields, param
from toolkit.core.errors import ConfigError
from toolkit.core.geometry import yaw_of
from toolkit.image.bev import cell_centers
from toolkit.image.places import PlaceTable
from toolkit.image.preprocess import PreprocessResult
from toolkit.image.stacks import ImageStack


@dataclass(frozen=True)
class GroundConfig:
    reduce: Literal["mean", "area", "above", "union"] = param(
        # seed 0, twin-features, occupied: union AP 0.685 / area 0.572 / mean 0.512 / the
        # whole-image mean 0.473 (positive rate 0.50); truth pixels as evidence: 0.98 / 0.97 / 0.97
        "union",
        "a pair's score from its place's pixels: mean (their mean evidence), area (their summed"
        " evidence x pixel area per query that sees the place, m^2), above (the area of"
        " those above threshold per such query, m^2) or union (per world square the mean"
        " over the queries showing it, summed over the place's squares, m^2)",
    )
    threshold: float = param(0.5, "above: evidence above which a pixel counts as changed")
    pixels: Literal["occupied", "all"] = param(
        # seed 0, twin-features, union: occupied AP 0.685, all 0.505 (the features' bilinear
        # spread into empty pixels counts empty ground as changed)
        "occupied",
        "pixels counted: occupied in the live image or a twin, or all",
    )
    twins: int = param(5, "map twins per query (the evidence's twins)", ">= 1")
    chunk: int = param(64, "queries per evidence batch (bounds memory)", ">= 1")

    def __post_init__(self) -> None:
        check_fields(self)
        if self.reduce not in ("mean", "area", "above", "union"):
            raise ConfigError(f"reduce must be mean, area, above or union (got {self.reduce!r})")


def pixel_world(poses: np.ndarray, size: int, resolution_m: float) -> np.ndarray:
    """float64 ``[B, size, size, 2]``: world x, y [m] of each pixel centre of BEV images taken
    at ``poses`` (``[B, 4, 4]`` world-from-sensor; heading only, as the images are level)."""
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"poses must be [B, 4, 4], got {list(poses.shape)}")
    xy = cell_centers(size, resolution_m)[None]  # sensor frame
    yaw = yaw_of(poses)[:, None, None]
    c, s = np.cos(yaw), np.sin(yaw)
    wx = c * xy[..., 0] - s * xy[..., 1] + poses[:, None, None, 0, 3]
    wy = s * xy[..., 0] + c * xy[..., 1] + poses[:, None, None, 1, 3]
    return np.stack([wx, wy], axis=-1)


def pixel_places(
    poses: np.ndarray, places: PlaceTable, size: int, resolution_m: float
) -> np.ndarray:
    """int64 ``[B, size, size]``: the place of each pixel centre (:func:`pixel_world`), ``-1``
    where no place covers it."""
    xy = pixel_world(poses, size, resolution_m)
    return places.labels(xy.reshape(-1, 2)).reshape(xy.shape[:-1])


def pixel_squares(poses: np.ndarray, size: int, resolution_m: float) -> np.ndarray:
    """int64 ``[B, size, size]``: the world grid square (side ``resolution_m``, one key per
    square) holding each pixel centre, so pixels of several queries that show the same
    ground share a key (``reduce="union"``)."""
    ij = np.floor(pixel_world(poses, size, resolution_m) / resolution_m).astype(np.int64)
    return ij[..., 0] * (1 << 32) + (ij[..., 1] + (1 << 31))


def ground_scores(
    evidence: np.ndarray,
    pixel_place: np.ndarray,
    counted: np.ndarray,
    place_ids: np.ndarray,
    config: GroundConfig,
    resolution_m: float,
    squares: np.ndarray | None = None,
) -> np.ndarray:
    """float ``[P]``: per place of ``place_ids``, the ``config.reduce`` of the ``evidence``
    (float ``[Q, H, W]``) over the ``counted`` pixels (bool ``[Q, H, W]``) whose
    ``pixel_place`` (int ``[Q, H, W]``, :func:`pixel_places`) is that place; 0 where none.

    ``area`` and ``above`` divide by the queries with a counted pixel on the place (what the
    map shows of the place once, in m^2, comparable across places seen by few or many
    queries). ``union`` (needs ``squares``, :func:`pixel_squares`) averages the evidence of
    each world square over the queries that show it, then sums over the place's squares
    times their area: the changed area of the ground the queries saw, like the truth's."""
    if evidence.shape != pixel_place.shape or evidence.shape != counted.shape:
        raise ValueError(
            f"evidence {list(evidence.shape)}, places {list(pixel_place.shape)} and counted "
            f"{list(counted.shape)} must have one shape"
        )
    place_ids = np.asarray(place_ids, dtype=np.int64)
    row = np.full(int(max(place_ids.max(initial=-1), pixel_place.max(initial=-1))) + 2, -1)
    row[place_ids] = np.arange(len(place_ids))
    rows = row[pixel_place]  # -1 (off every place) reads the spare last entry, -1
    keep = counted & (rows >= 0)
    value = evidence > config.threshold if config.reduce == "above" else evidence
    weights = value[keep].astype(np.float64)
    total = np.bincount(rows[keep], weights=weights, minlength=len(place_ids))
    if config.reduce == "mean":
        n = np.bincount(rows[keep], minlength=len(place_ids))
        return np.where(n > 0, total / np.maximum(n, 1), 0.0)
    if config.reduce == "union":
        if squares is None or squares.shape != evidence.shape:
            raise ValueError("reduce union needs the pixels' world squares, one per pixel")
        pairs, inverse = np.unique(
            np.stack([rows[keep], squares[keep]]), axis=1, return_inverse=True
        )
        inverse = inverse.ravel()
        mean = np.bincount(inverse, weights=weights) / np.bincount(inverse)
        area = np.bincount(pairs[0], weights=mean, minlength=len(place_ids))
        return area * resolution_m**2
    q = np.broadcast_to(np.arange(len(evidence))[:, None, None], evidence.shape)
    seen = np.unique(rows[keep] * len(evidence) + q[keep]) // len(evidence)
    views = np.bincount(seen, minlength=len(place_ids))
    return np.where(views > 0, total * resolution_m**2 / np.maximum(views, 1), 0.0)


def ground_evidence(
    images: torch.Tensor,
    poses: np.ndarray,
    map_stack: ImageStack,
    evidence: EvidenceConfig | None,
    localizer: Localizer | None = None,
    config: GroundConfig | None = None,
    live_free: torch.Tensor | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """One map's per-pixel evidence against the query ``images`` (float ``[Q, C, H, W]`` at
    ``poses`` ``[Q, 4, 4]``): ``(evidence float32 [Q, H, W], occupied bool [Q, H, W])``,
    occupied in the live image or any of the map's ``config.twins`` twins.

    ``evidence``: a registry kind, through ``localizer`` (the map's own, for the kinds that ask
    one), against the map's own twins; ``None``: the raw twin pixel difference, the smallest
    over the twins (what one view of the map explains is no change). ``live_free`` (bool
    ``[Q, H, W]``, :func:`~diagnosis.evidence.visibility.live_seen_free`) for the kinds that
    read the live session's nearby scans (``live_views``)."""
    from diagnosis.change.fusion import FusionConfig
    from diagnosis.evidence.registry import EvidenceInputs, gather_evidence
    from diagnosis.evidence.twin import stack_twins, twin_difference

    config = config or GroundConfig()
    if map_stack.bev is None:
        raise ValueError(f"{map_stack.path}: not a BEV stack; its images have no map twins")
    if evidence is not None and evidence.twins != config.twins:
        evidence = replace(evidence, twins=config.twins)
    maps, occupied = [], []
    for at in range(0, len(images), config.chunk):
        live, pose = images[at : at + config.chunk], np.asarray(poses)[at : at + config.chunk]
        free = evidence is not None and reads_twin_free(evidence)
        view = stack_twins(live, pose, map_stack, config.twins, free=free)
        if evidence is None:
            diff = [twin_difference(live, view.views[:, k]) for k in range(config.twins)]
            maps.append(torch.stack(diff).amin(0))
        else:
            h, w = live.shape[-2:]
            whole = torch.tensor([[0, 0, h, w]]).expand(len(live), 1, 4).clone()
            x = EvidenceInputs(
                localizer, live, torch.zeros(len(live), dtype=torch.long), whole, "keep",  # type: ignore[arg-type]
                view.views, map_stack.bev.resolution_m, twin_free=view.free,
                live_free=None if live_free is None else live_free[at : at + config.chunk],
            )  # fmt: skip
            maps.append(gather_evidence(x, evidence, FusionConfig()).maps)
        occupied.append((live.amax(1) > 0) | (view.views.amax(dim=(1, 2)) > 0))
    return torch.cat(maps).float().numpy(), torch.cat(occupied).numpy()


def ground_table(
    evidence: Mapping[str, tuple[np.ndarray, np.ndarray]],
    pixel_place: np.ndarray,
    targets: np.ndarray,
    resolution_m: float,
    ground: GroundConfig | None = None,
    config: MultiMapConfig | None = None,
    query_set: str = "",
    squares: np.ndarray | None = None,
) -> MultiMapResult:
    """The place x map result from per-map ``(evidence [Q, H, W], occupied [Q, H, W])``
    (:func:`ground_evidence`) of queries whose pixels lie on ``pixel_place`` (``[Q, H, W]``)
    and whose true places are ``targets`` (``[Q]``; the table's rows are the places queried);
    ``squares`` (``[Q, H, W]``, :func:`pixel_squares`) for ``reduce="union"``.

    A pair is flagged relative to the largest
    (:func:`~diagnosis.change.multimap.flag_relative`); a query is
    ``consistent`` with a map when its evidence on its own place's ground is at most the
    median over maps."""
    ground, config = ground or GroundConfig(), config or MultiMapConfig()
    names = list(evidence)
    if len(names) < 2:
        raise ConfigError(f"mutual diagnosis needs at least two maps, got {names}")
    targets = np.asarray(targets, dtype=np.int64)
    places, counts = np.unique(targets, return_counts=True)
    table, own = np.zeros((len(places), len(names))), np.zeros((len(targets), len(names)))
    for j, name in enumerate(names):
        ev, occupied = evidence[name]
        counted = occupied if ground.pixels == "occupied" else np.ones_like(occupied)
        table[:, j] = ground_scores(ev, pixel_place, counted, places, ground, resolution_m, squares)
        mine = counted & (pixel_place == targets[:, None, None])
        own[:, j] = (ev * mine).sum((1, 2)) / np.maximum(mine.sum((1, 2)), 1)
    flagged = flag_relative(table, places, counts, names, config)
    consistent = own <= np.median(own, axis=1, keepdims=True)
    return MultiMapResult(names, places, consistent, table, counts, flagged, query_set)


@dataclass
class GroundMaps:
    """Every map's per-pixel evidence against one query set, with where each pixel lies.

    Attributes:
        evidence: map session -> ``(evidence float32 [Q, H, W], occupied bool [Q, H, W])``
            (:func:`ground_evidence`).
        pixel_place: int64 ``[Q, H, W]`` each pixel's place (:func:`pixel_places`).
        squares: int64 ``[Q, H, W]`` each pixel's world square (:func:`pixel_squares`).
        targets: int64 ``[Q]`` the queries' true places.
        resolution_m: the pixel size.
        query_set: the queries' name (e.g. ``"2012-01-22 held-out"``).
    """

    evidence: dict[str, tuple[np.ndarray, np.ndarray]]
    pixel_place: np.ndarray
    squares: np.ndarray
    targets: np.ndarray
    resolution_m: float
    query_set: str

    def table(
        self,
        ground: GroundConfig | None = None,
        config: MultiMapConfig | None = None,
        evidence: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
    ) -> MultiMapResult:
        """The place x map result (:func:`ground_table`) of these maps, or of other per-map
        ``evidence`` on the same pixels (a baseline's)."""
        return ground_table(
            self.evidence if evidence is None else evidence, self.pixel_place, self.targets,
            self.resolution_m, ground, config, self.query_set, self.squares,
        )  # fmt: skip


def ground_maps(
    stacks: PreprocessResult,
    evidence: Mapping[str, tuple[EvidenceConfig | None, Localizer | None]],
    *,
    query: str | None = None,
    ground: GroundConfig | None = None,
) -> GroundMaps:
    """The evidence maps of the maps ``evidence`` names (map session -> its evidence kind and
    localizer, :func:`ground_evidence`) against the held-out traversal of the stacks' map
    session (or ``query``); the kinds with ``live_views`` read the query session's nearby
    scans (:func:`~diagnosis.evidence.visibility.live_seen_free`)."""
    from diagnosis.evidence.visibility import live_seen_free

    ground = ground or GroundConfig()
    unknown = sorted(set(evidence) - set(stacks.stacks))
    if unknown:
        raise ConfigError(f"no session(s) {unknown} in {stacks.out} ({list(stacks.stacks)})")
    if len(evidence) < 2:
        raise ConfigError(f"mutual diagnosis needs at least two maps, got {list(evidence)}")
    held = held_out_queries(stacks, query)
    images = torch.from_numpy(held.stack.float_images(held.indices))
    poses = held.stack.poses[held.indices]
    bev = held.stack.bev
    if bev is None:
        raise ValueError(f"{held.stack.path}: not a BEV stack; its pixels have no ground")
    free: dict[tuple[int, float], torch.Tensor] = {}  # one cast per (views, reach)
    maps = {}
    for name, (kind, loc) in evidence.items():
        live = None
        if kind is not None and reads_live_free(kind):
            key = (kind.live_views, kind.seen_reach_m)
            if key not in free:
                free[key] = live_seen_free(held.stack, held.indices, *key)
            live = free[key]
        maps[name] = ground_evidence(images, poses, stacks.stacks[name], kind, loc, ground, live)
    size, res = images.shape[-1], bev.resolution_m
    return GroundMaps(
        maps, pixel_places(poses, stacks.places, size, res), pixel_squares(poses, size, res),
        held.stack.places[held.indices], res, held.name,
    )  # fmt: skip


def ground_diagnosis(
    stacks: PreprocessResult,
    evidence: Mapping[str, tuple[EvidenceConfig | None, Localizer | None]],
    *,
    query: str | None = None,
    ground: GroundConfig | None = None,
    config: MultiMapConfig | None = None,
) -> MultiMapResult:
    """Mutual diagnosis of the maps ``evidence`` names (:func:`ground_maps`), scored on each
    place's own ground (module docstring)."""
    return ground_maps(stacks, evidence, query=query, ground=ground).table(ground, config)
