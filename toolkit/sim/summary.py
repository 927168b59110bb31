"""What a simulation wrote, as one result dataclass, and how it is computed from the scans."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from toolkit.sim.config import MAP_SEASON, SEASON_LABELS, SEASONS
from toolkit.sim.objects import KIND_NAMES

if TYPE_CHECKING:
    from toolkit.sim.world import World

#: Place cells of seeds 000/001: a 40 m x 40 m grid over world xy; a cell is a place when the
#: map season has at least MIN_PLACE_IMAGES scans in it.
PLACE_CELL_M = 40.0
MIN_PLACE_IMAGES = 20
#: The MNTH height band of seeds 000/001 [m above ground]: changes matter inside it; and the
#: wide MNTH image of seed 001 (256 x 256 cells of 0.3 m, a 76.8 m window).
BAND_M = (0.5, 1.5)
BEV_CELL_M, BEV_HALF_M = 0.3, 38.4


@dataclass(frozen=True)
class SimSummary:
    """What :func:`simulate` wrote (``wall_time_s`` and ``skipped`` describe this call only).

    Fractions are of all returns of a season's scans; ``changed`` means the hit object is not
    in the map season (or is a pedestrian), ``band`` restricts to returns 0.5-1.5 m above the
    ground inside the 76.8 m MNTH window, ``cell`` to the 0.3 m cells of that window that
    hold a return in the band (a cell is changed when it holds a changed return).
    """

    out: Path
    size: str
    seed: int
    body_height_m: float
    scans: dict[str, int]
    traversals: dict[str, int]
    places: int
    cells_visited: int
    objects: int
    objects_by_kind: dict[str, int]
    changed_objects: dict[str, int]
    changed_by_kind: dict[str, dict[str, int]]
    changed_point_fraction: dict[str, float]
    changed_point_fraction_band: dict[str, float]
    changed_cell_fraction_band: dict[str, float]
    pedestrian_point_fraction: dict[str, float]
    points_per_scan: float
    wall_time_s: float = 0.0
    skipped: bool = False

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["out"] = str(self.out)
        return data

    def format(self) -> str:
        """A short human-readable table."""
        lines = [
            f"world {self.out} (size {self.size}, seed {self.seed}, body origin "
            f"{self.body_height_m:.2f} m above ground){' [already complete]' if self.skipped else ''}",
            f"  {self.objects} objects, {self.places} places ({PLACE_CELL_M:.0f} m cells with >= "
            f"{MIN_PLACE_IMAGES} map-season scans; {self.cells_visited} cells visited), "
            f"{self.points_per_scan:.0f} points per scan",
            "  session      label  traversals  scans  changed objects  changed pts"
            "  in band  band cells",
        ]
        for s in SEASONS:
            key = f"{MAP_SEASON}/{s}"
            lines.append(
                f"  {s}   {SEASON_LABELS[s]}   {self.traversals[s]:>10d}  {self.scans[s]:>5d}"
                f"  {self.changed_objects.get(key, 0):>15d}  {self.changed_point_fraction[s]:>10.1%}"
                f"  {self.changed_point_fraction_band[s]:>7.1%}"
                f"  {self.changed_cell_fraction_band[s]:>10.1%}"
            )
        lines.append(f"  wall time {self.wall_time_s:.1f} s")
        return "\n".join(lines)


def summarise(world: World, out: Path, size: str, stats: dict[str, np.ndarray]) -> SimSummary:
    cfg = world.config
    xy = np.concatenate([t.poses[:, :2, 3] for t in world.traversals[MAP_SEASON]])
    _, counts = np.unique(np.floor(xy / PLACE_CELL_M).astype(np.int64), axis=0, return_counts=True)
    kinds = np.array([KIND_NAMES[int(k)] for k in world.kinds])
    names, n_kind = np.unique(kinds, return_counts=True)
    changed_objects: dict[str, int] = {}
    changed_by_kind: dict[str, dict[str, int]] = {}
    for a in SEASONS:
        for b in SEASONS:
            if a != b:
                changed_objects[f"{a}/{b}"] = int((world.present(a) ^ world.present(b)).sum())
        diff = world.present(a) ^ world.present(MAP_SEASON)
        k, c = np.unique(kinds[diff], return_counts=True)
        changed_by_kind[a] = {str(n): int(v) for n, v in zip(k, c)}

    def frac(s: str, num: int, den: int) -> float:
        total = stats[s][:, den].sum()
        return float(stats[s][:, num].sum() / total) if total else 0.0

    all_points = sum(int(v[:, 0].sum()) for v in stats.values())
    all_scans = sum(len(v) for v in stats.values())
    return SimSummary(
        out=out,
        size=size,
        seed=world.seed,
        body_height_m=cfg.body_height_m,
        scans={s: len(stats[s]) for s in SEASONS},
        traversals={s: len(world.traversals[s]) for s in SEASONS},
        places=int((counts >= MIN_PLACE_IMAGES).sum()),
        cells_visited=len(counts),
        objects=world.n_objects,
        objects_by_kind={str(n): int(c) for n, c in zip(names, n_kind)},
        changed_objects=changed_objects,
        changed_by_kind=changed_by_kind,
        changed_point_fraction={s: frac(s, 1, 0) for s in SEASONS},
        changed_point_fraction_band={s: frac(s, 3, 2) for s in SEASONS},
        changed_cell_fraction_band={s: frac(s, 6, 5) for s in SEASONS},
        pedestrian_point_fraction={s: frac(s, 4, 0) for s in SEASONS},
        points_per_scan=all_points / max(all_scans, 1),
    )
