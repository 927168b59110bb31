"""Exact change truth of a simulated world: written as JSON, loaded as :class:`WorldTruth`.

Files (under ``<out>/sim/``):

- ``world.json``: every object instance: ``id``, ``kind``, ``seasons`` (NCLT dates it exists
  in), ``z`` range [m above ground] and ``parts`` (``box``: ``center`` [x, y], ``size``
  [length, width], ``yaw`` [rad], ``footprint`` corners; ``cylinder``: ``center``,
  ``radius``), all in world metres; plus the roads, the route, the construction sites.
- ``changes.json``: for every ordered pair of seasons ``"A/B"`` the sorted ids of the objects
  present in exactly one of the two, and the dynamic id range (pedestrians: unique per scan,
  always changed).
- ``poses/<date>_utime.npy``, ``poses/<date>_T_world_sensor.npy``: the *true* scan poses
  (the ground-truth CSV carries noise, as real datasets' poses do).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from itertools import permutations
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from toolkit.core.errors import DatasetError
from toolkit.core.io import read_json, read_npy, write_npy, write_text
from toolkit.sim.config import MAP_SEASON, SEASON_LABELS, SEASONS, season_name
from toolkit.sim.objects import (
    BOX,
    DYNAMIC_ID_MAX,
    DYNAMIC_ID_MIN,
    KIND_NAMES,
    PART_DTYPE,
    box_corners,
    inside_parts,
)

if TYPE_CHECKING:
    from toolkit.sim.world import World

WORLD_FORMAT = "mapdiag-sim-world/1"


def sim_dir(out: Path | str) -> Path:
    return Path(out) / "sim"


def _pair_key(a: str, b: str) -> str:
    return f"{a}/{b}"


@dataclass(frozen=True)
class ObjectRecord:
    """One object instance; ``parts`` is a ``PART_DTYPE`` array (world frame, metres)."""

    id: int
    kind: str
    seasons: tuple[str, ...]
    parts: np.ndarray

    @property
    def z_range(self) -> tuple[float, float]:
        """Lowest bottom and highest top of the parts [m above ground]."""
        if not len(self.parts):
            return (0.0, 0.0)
        return float(self.parts["z0"].min()), float(self.parts["z1"].max())

    def contains(self, xyz: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
        """bool ``[N]``: which world points ``[N, 3]`` lie inside the object (grown by margin)."""
        return inside_parts(self.parts, xyz, margin_m)

    def to_json(self) -> dict[str, Any]:
        parts = []
        for p in self.parts:
            z = [float(p["z0"]), float(p["z1"])]
            centre = [float(p["x"]), float(p["y"])]
            if p["shape"] == BOX:
                corners = np.round(box_corners(p[None])[0], 3).tolist()
                parts.append(
                    {
                        "shape": "box",
                        "center": centre,
                        "size": [float(p["a"]), float(p["b"])],
                        "yaw": float(p["yaw"]),
                        "z": z,
                        "footprint": corners,
                    }
                )
            else:
                parts.append(
                    {"shape": "cylinder", "center": centre, "radius": float(p["a"]), "z": z}
                )
        return {
            "id": self.id,
            "kind": self.kind,
            "seasons": list(self.seasons),
            "z": list(self.z_range),
            "parts": parts,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ObjectRecord:
        rows = []
        for p in data["parts"]:
            x, y = p["center"]
            z0, z1 = p["z"]
            if p["shape"] == "box":
                rows.append((data["id"], BOX, x, y, p["size"][0], p["size"][1], p["yaw"], z0, z1))
            else:
                rows.append((data["id"], 1, x, y, p["radius"], 0.0, 0.0, z0, z1))
        return cls(
            int(data["id"]),
            str(data["kind"]),
            tuple(data["seasons"]),
            np.array(rows, dtype=PART_DTYPE),
        )


@dataclass(frozen=True)
class WorldTruth:
    """What exists where in which season, and what changed between seasons.

    Attributes:
        seasons: NCLT dates in time order; ``map_season`` the one localizers are trained on.
        objects: id -> :class:`ObjectRecord` (id 0 is the ground).
        dynamic_id_range: ``(lo, hi)`` inclusive; labels in it are pedestrians (always changed).
        changes: ``(a, b)`` -> sorted int64 ids present in exactly one of seasons a and b.
        body_height_m: height of the sensor (NCLT body) origin above the ground [m].
    """

    seasons: tuple[str, ...]
    map_season: str
    objects: dict[int, ObjectRecord]
    dynamic_id_range: tuple[int, int]
    changes: dict[tuple[str, str], np.ndarray]
    body_height_m: float

    def changed_ids(self, season_a: str, season_b: str) -> np.ndarray:
        """Sorted int64 ids of the objects present in exactly one of the two seasons."""
        a, b = season_name(season_a), season_name(season_b)
        if a == b:
            return np.zeros(0, dtype=np.int64)
        return self.changes[(a, b)]

    def is_dynamic(self, labels: np.ndarray) -> np.ndarray:
        """bool ``[N]``: labels in the dynamic (pedestrian) id range."""
        labels = np.asarray(labels)
        return (labels >= self.dynamic_id_range[0]) & (labels <= self.dynamic_id_range[1])

    def is_changed(self, labels: np.ndarray, season_a: str, season_b: str) -> np.ndarray:
        """bool ``[N]``: whether each point's object differs between the seasons.

        ``labels`` int ``[N]`` are object ids (``scan.labels``). Points of dynamic objects
        (pedestrians) are always changed; the ground (id 0) and static structure never are.
        """
        labels = np.asarray(labels, dtype=np.int64)
        return np.isin(labels, self.changed_ids(season_a, season_b)) | self.is_dynamic(labels)

    def present(self, season: str) -> np.ndarray:
        """Sorted int64 ids of the objects that exist in ``season``."""
        s = season_name(season)
        return np.array(
            sorted(i for i, o in self.objects.items() if s in o.seasons), dtype=np.int64
        )

    def kinds(self, labels: np.ndarray) -> np.ndarray:
        """Kind name per label (``"pedestrian"`` for dynamic ids), object array ``[N]``."""
        labels = np.asarray(labels, dtype=np.int64)
        names = np.array([*(self.objects[i].kind for i in range(len(self.objects))), "pedestrian"])
        out = names[np.clip(labels, 0, len(self.objects))].astype(object)
        out[(labels >= len(self.objects)) & ~self.is_dynamic(labels)] = "unknown"
        return out

    @classmethod
    def from_world(cls, world: World) -> WorldTruth:
        order = np.argsort(world.parts["obj"], kind="stable")
        parts = world.parts[order]
        starts = np.searchsorted(parts["obj"], np.arange(world.n_objects + 1))
        objects = {}
        for i in range(world.n_objects):
            seasons = tuple(s for k, s in enumerate(SEASONS) if world.masks[i] >> k & 1)
            objects[i] = ObjectRecord(
                i, KIND_NAMES[int(world.kinds[i])], seasons, parts[starts[i] : starts[i + 1]]
            )
        changes = {}
        for a, b in permutations(SEASONS, 2):
            diff = world.present(a) ^ world.present(b)
            changes[(a, b)] = np.flatnonzero(diff).astype(np.int64)
        return cls(
            SEASONS,
            MAP_SEASON,
            objects,
            (DYNAMIC_ID_MIN, DYNAMIC_ID_MAX),
            changes,
            world.config.body_height_m,
        )


def _compact(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"))


def _write_listing(path: Path, header: dict[str, Any], key: str, items: list[Any]) -> None:
    """JSON with ``header``'s keys and ``key`` holding ``items``, one item per line.

    ``json``'s C encoder only runs without indentation; a world has thousands of objects.
    """
    head = _compact(header)[1:-1]
    body = ",\n".join(_compact(item) for item in items)
    write_text(path, "{" + head + f',\n"{key}":[\n' + body + "\n]}\n")


def write_truth(out: Path | str, world: World) -> WorldTruth:
    """Write ``world.json``, ``changes.json`` and the true poses (see the module docstring)."""
    truth = WorldTruth.from_world(world)
    folder = sim_dir(out)
    roads = world.roads
    _write_listing(
        folder / "world.json",
        {
            "format": WORLD_FORMAT,
            "digest": world.digest(),
            "seasons": list(SEASONS),
            "season_labels": SEASON_LABELS,
            "map_season": MAP_SEASON,
            "body_height_m": world.config.body_height_m,
            "bounds": np.round(world.bounds(), 3).tolist(),
            "dynamic_id_range": list(truth.dynamic_id_range),
            "roads": {
                "nodes": np.round(roads.nodes, 3).tolist(),
                "half_width_m": world.config.road_half_width_m,
                "route_nodes": [list(n) for n in roads.route_nodes],
                "route": np.round(roads.centre[::40], 3).tolist(),  # every 2 m
            },
            "construction_sites": [np.round(s, 3).tolist() for s in world.campus.sites],
        },
        "objects",
        [truth.objects[i].to_json() for i in sorted(truth.objects)],
    )
    write_text(
        folder / "changes.json",
        json.dumps(
            {
                "seasons": list(SEASONS),
                "map_season": MAP_SEASON,
                "dynamic_id_range": list(truth.dynamic_id_range),
                "changed": {_pair_key(a, b): ids.tolist() for (a, b), ids in truth.changes.items()},
            },
            sort_keys=True,
        )
        + "\n",
    )
    for season, trips in world.traversals.items():
        write_npy(
            folder / "poses" / f"{season}_utime.npy", np.concatenate([t.stamps for t in trips])
        )
        write_npy(
            folder / "poses" / f"{season}_T_world_sensor.npy",
            np.concatenate([t.poses for t in trips]),
        )
    return truth


def load_truth(out: Path | str) -> WorldTruth:
    """Read the truth written by :func:`toolkit.sim.pipeline` under ``out``."""
    folder = sim_dir(out)
    for name in ("world.json", "changes.json"):
        if not (folder / name).exists():
            raise DatasetError(f"{folder / name}: not found (is {out} a simulated world?)")
    world = read_json(folder / "world.json")
    if world.get("format") != WORLD_FORMAT:
        raise DatasetError(
            f"{folder / 'world.json'}: format {world.get('format')!r}, expected {WORLD_FORMAT!r}"
        )
    changes = read_json(folder / "changes.json")
    objects = {int(o["id"]): ObjectRecord.from_json(o) for o in world["objects"]}
    pairs = {}
    for key, ids in changes["changed"].items():
        a, b = key.split("/")
        pairs[(a, b)] = np.asarray(ids, dtype=np.int64)
    lo, hi = changes["dynamic_id_range"]
    return WorldTruth(
        tuple(world["seasons"]),
        world["map_season"],
        objects,
        (int(lo), int(hi)),
        pairs,
        float(world["body_height_m"]),
    )


def load_true_poses(out: Path | str, season: str) -> tuple[np.ndarray, np.ndarray]:
    """True scan poses of a session: ``(utime int64 [S], T_world_sensor float64 [S, 4, 4])``.

    These are the poses the scans were ray cast from; the ground-truth CSV holds noisy ones.
    """
    s = season_name(season)
    folder = sim_dir(out) / "poses"
    path = folder / f"{s}_utime.npy"
    if not path.exists():
        raise DatasetError(f"{path}: not found (is {out} a simulated world?)")
    return read_npy(path), read_npy(folder / f"{s}_T_world_sensor.npy")


__all__ = [
    "ObjectRecord",
    "WorldTruth",
    "load_true_poses",
    "load_truth",
    "write_truth",
]
