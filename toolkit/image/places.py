"""Place classes: a grid partition of world XY into square cells (seeds 000 and 001: 40 m).

A *cell* is a grid square ``(ix, iy)``; a *place* (class) is a cell with at least
``min_images`` training images. Class ids are ``0 .. P-1`` in the order of the sorted cells,
and the :class:`PlaceTable` is saved beside the data so every localizer answers over the same
place list and their ranks are comparable. Poses outside every class get label ``-1``.
"""

from __future__ import annotations

import csv
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from toolkit.core.config import check_fields, from_dict, param, to_dict
from toolkit.core.errors import DatasetError
from toolkit.core.io import write_text


@dataclass(frozen=True)
class PlaceConfig:
    cell_m: float = param(40.0, "side of a square place cell [m] (seeds 000/001: 40 m)", "> 0")
    origin_x_m: float = param(0.0, "world x of a cell corner [m]")
    origin_y_m: float = param(0.0, "world y of a cell corner [m]")
    min_images: int = param(
        20, "a cell is a place class with at least this many map images", ">= 1"
    )

    def __post_init__(self) -> None:
        check_fields(self)
        if not self.cell_m > 0:
            raise ValueError(f"cell_m must be positive, got {self.cell_m}")
        if self.min_images < 1:
            raise ValueError(f"min_images must be >= 1, got {self.min_images}")


def cell_of(xy: np.ndarray, config: PlaceConfig) -> np.ndarray:
    """Grid cell ``int64 [N, 2]`` (ix, iy) of world positions ``[N, 2]`` (metres)."""
    xy = np.asarray(xy, dtype=np.float64)[..., :2]
    origin = np.array([config.origin_x_m, config.origin_y_m])
    return np.floor((xy - origin) / config.cell_m).astype(np.int64)


def boundary_distance(xy: np.ndarray, config: PlaceConfig) -> np.ndarray:
    """Distance ``[N]`` (m) from each position to the nearest edge of its cell.

    Scans near an edge see mostly the neighbouring cell, which caps any place classifier's
    accuracy; this lets results be reported with and without them.
    """
    xy = np.asarray(xy, dtype=np.float64)[..., :2]
    origin = np.array([config.origin_x_m, config.origin_y_m])
    local = np.mod(xy - origin, config.cell_m)
    return np.minimum(local, config.cell_m - local).min(axis=-1)


def _cell_key(cells: np.ndarray) -> np.ndarray:
    """One int64 per cell, ordered like the lexicographic order of (ix, iy)."""
    cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    return cells[:, 0] * (1 << 32) + (cells[:, 1] + (1 << 31))


@dataclass(frozen=True)
class PlaceTable:
    """The place classes: ``cells[k]`` is the grid cell of class ``k``.

    Attributes:
        config: the grid.
        cells: int64 ``[P, 2]`` (ix, iy), sorted lexicographically.
        counts: int64 ``[P]`` map images per class when the table was built.
    """

    config: PlaceConfig
    cells: np.ndarray
    counts: np.ndarray

    def __len__(self) -> int:
        return len(self.cells)

    @property
    def ids(self) -> np.ndarray:
        """Class ids ``0 .. P-1``."""
        return np.arange(len(self.cells))

    @property
    def centers(self) -> np.ndarray:
        """World XY ``[P, 2]`` of each class's cell centre."""
        origin = np.array([self.config.origin_x_m, self.config.origin_y_m])
        return origin + (self.cells + 0.5) * self.config.cell_m

    @classmethod
    def build(cls, xy: np.ndarray, config: PlaceConfig) -> PlaceTable:
        """Classes from map positions ``[N, 2]``: the cells holding >= ``min_images`` of them."""
        cells = cell_of(xy, config)
        if len(cells) == 0:
            raise DatasetError("cannot build places from zero map images")
        uniq, counts = np.unique(cells, axis=0, return_counts=True)
        keep = counts >= config.min_images
        if not keep.any():
            raise DatasetError(
                f"no {config.cell_m} m cell holds {config.min_images} map images "
                f"(largest holds {counts.max()}); lower min_images or enlarge cell_m"
            )
        return cls(config, uniq[keep].astype(np.int64), counts[keep].astype(np.int64))

    def labels(self, xy: np.ndarray) -> np.ndarray:
        """Class id ``int64 [N]`` of each world position, ``-1`` where no class covers it."""
        query = _cell_key(cell_of(xy, self.config))
        table_keys = _cell_key(self.cells)  # sorted, since cells are sorted lexicographically
        pos = np.searchsorted(table_keys, query).clip(0, len(table_keys) - 1)
        return np.where(table_keys[pos] == query, pos, -1).astype(np.int64)

    def to_header(self) -> dict[str, Any]:
        """JSON-able form, stored in checkpoints so a model carries its place list."""
        return {
            "place_config": to_dict(self.config),
            "place_cells": self.cells.tolist(),
            "place_counts": self.counts.tolist(),
        }

    @classmethod
    def from_header(cls, header: Mapping[str, Any]) -> PlaceTable:
        return cls(
            from_dict(PlaceConfig, header["place_config"]),
            np.asarray(header["place_cells"], dtype=np.int64).reshape(-1, 2),
            np.asarray(header["place_counts"], dtype=np.int64),
        )

    def same_places(self, other: PlaceTable) -> bool:
        """Whether two tables define the same classes on the same grid."""
        return self.config == other.config and np.array_equal(self.cells, other.cells)

    def save(self, path: str | Path) -> Path:
        """Write the table as CSV (one header line of grid parameters, then one row per class)."""
        c = self.config
        lines = [
            f"# cell_m={c.cell_m} origin_x_m={c.origin_x_m} origin_y_m={c.origin_y_m} "
            f"min_images={c.min_images}",
            "place,ix,iy,center_x_m,center_y_m,map_images",
        ]
        for k, ((ix, iy), (cx, cy), n) in enumerate(zip(self.cells, self.centers, self.counts)):
            lines.append(f"{k},{ix},{iy},{cx:.3f},{cy:.3f},{n}")
        return write_text(path, "\n".join(lines) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> PlaceTable:
        path = Path(path)
        if not path.exists():
            raise DatasetError(f"{path}: place table not found (run `mapdiag preprocess`)")
        with path.open() as f:
            head = f.readline()
            if not head.startswith("#"):
                raise DatasetError(f"{path}: not a mapdiag place table (missing header)")
            params = dict(item.split("=") for item in head[1:].split())
            rows = list(csv.DictReader(f))
        config = PlaceConfig(
            cell_m=float(params["cell_m"]),
            origin_x_m=float(params["origin_x_m"]),
            origin_y_m=float(params["origin_y_m"]),
            min_images=int(params["min_images"]),
        )
        if [int(r["place"]) for r in rows] != list(range(len(rows))):
            raise DatasetError(f"{path}: place ids must be 0..P-1 in order")
        cells = np.array([[int(r["ix"]), int(r["iy"])] for r in rows], dtype=np.int64)
        counts = np.array([int(r["map_images"]) for r in rows], dtype=np.int64)
        return cls(config, cells.reshape(-1, 2), counts)
