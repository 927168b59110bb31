"""Top-down picture of a simulated world: one panel per season, changes w.r.t. the map season.

Static structure is grey (buildings dark, walls / fences / hedges as thin shapes), season
objects are coloured by kind, and in every query-season panel the objects that differ from the
map season are red: filled where they were added, outlined where they were removed. The route
and the traversals' true positions are drawn on top. Matplotlib's object API (no pyplot state),
Agg backend, no metadata, so the PNG is byte-identical for the same world.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from toolkit.sim.config import MAP_SEASON, SEASON_LABELS, SEASONS
from toolkit.sim.objects import BOX, KIND_NAMES, box_corners

if TYPE_CHECKING:
    from toolkit.sim.world import World

#: Face colour per kind (RGB hex); kinds missing here are not drawn (e.g. the ground).
COLOURS = {
    "building": "#4d4d4d",
    "wall": "#7a6a5a",
    "fence": "#8c8c8c",
    "hedge": "#3f7f3f",
    "pole": "#202020",
    "shelter": "#6d6d8d",
    "trunk": "#6b4a2b",
    "crown": "#9fd49f",
    "conifer": "#2f6f4f",
    "window": "#9ec9e8",
    "kerb": "#b8b8b8",
    "railing": "#8c8c8c",
    "sign": "#d04040",
    "bollard": "#505050",
    "bike_rack": "#707070",
    "bicycle": "#e08a1e",
    "bush": "#59b359",
    "car": "#3a6fd8",
    "bench": "#e08a1e",
    "table": "#e08a1e",
    "bin": "#e08a1e",
    "planter": "#e08a1e",
    "construction_fence": "#f2c200",
    "container": "#c0762f",
    "cabin": "#b0902f",
    "material": "#a08060",
}
CHANGED = "#e3262b"


def _polygons(parts: np.ndarray) -> list[np.ndarray]:
    """Footprint polygon ``[n, 2]`` of every part (cylinders as 16-gons)."""
    out: list[np.ndarray] = []
    boxes = parts["shape"] == BOX
    corners = box_corners(parts[boxes]) if boxes.any() else np.zeros((0, 4, 2))
    ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    circle = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    k = 0
    for p, is_box in zip(parts, boxes):
        if is_box:
            out.append(corners[k])
            k += 1
        else:
            out.append(np.array([p["x"], p["y"]]) + p["a"] * circle)
    return out


def render_world(world: World, path: Path | str, dpi: int = 80) -> Path:
    """Write the top-down PNG of ``world`` to ``path`` (atomic) and return the path."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import to_rgba
    from matplotlib.figure import Figure

    from toolkit.core.io import atomic_path

    fig = Figure(figsize=(14, 14), dpi=dpi)
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 2, sharex=True, sharey=True).ravel()
    kinds = np.array([KIND_NAMES[int(k)] for k in world.kinds])
    polys = _polygons(world.parts)
    owner = world.parts["obj"]
    in_map = world.present(MAP_SEASON)
    lo, hi = world.bounds()
    roads = []
    hw = world.config.road_half_width_m
    for (i, j), (k, m) in world.roads.edges():
        a, b = world.roads.nodes[i, j], world.roads.nodes[k, m]
        d = (b - a) / np.linalg.norm(b - a)
        n = np.array([-d[1], d[0]]) * hw
        roads.append(np.array([a - d * hw + n, b + d * hw + n, b + d * hw - n, a - d * hw - n]))
    for ax, season in zip(axes, SEASONS):
        ax.add_collection(PolyCollection(roads, facecolors="#e6e6e6", edgecolors="none"))
        here = world.present(season)
        added = here & ~in_map
        removed = in_map & ~here
        show = here[owner] & np.isin(kinds[owner], list(COLOURS))
        # Crowns first (they overhang), then everything else, then the changes.
        order = np.argsort(kinds[owner] != "crown", kind="stable")
        sel = [i for i in order if show[i]]
        faces = [
            to_rgba(COLOURS[kinds[owner[i]]], 0.35 if kinds[owner[i]] == "crown" else 1.0)
            for i in sel
        ]
        ax.add_collection(
            PolyCollection([polys[i] for i in sel], facecolors=faces, edgecolors="none")
        )
        for mask, fill in ((added, True), (removed, False)):
            ids = [i for i in range(len(owner)) if mask[owner[i]] and kinds[owner[i]] != "crown"]
            if ids:
                ax.add_collection(
                    PolyCollection(
                        [polys[i] for i in ids],
                        facecolors=CHANGED if fill else "none",
                        edgecolors=CHANGED,
                        linewidths=0.8,
                    )
                )
        centre = world.roads.centre
        ax.plot(centre[:, 0], centre[:, 1], color="#1f9bd1", lw=0.8, alpha=0.6)
        for trip in world.traversals[season]:
            ax.plot(trip.poses[:, 0, 3], trip.poses[:, 1, 3], ".", color="#0b5f8a", ms=1.0)
        n_changed = int((added | removed).sum())
        title = f"{season} ({SEASON_LABELS[season]})"
        title += (
            " - map season" if season == MAP_SEASON else f" - {n_changed} objects changed vs map"
        )
        ax.set_title(title, fontsize=11)
        ax.set_aspect("equal")
        ax.set_xlim(lo[0] - 20, hi[0] + 20)
        ax.set_ylim(lo[1] - 20, hi[1] + 20)
        ax.tick_params(labelsize=8)
    fig.suptitle(
        "mapdiag synthetic world: red = differs from the map season (filled added, outlined removed)",
        fontsize=12,
    )
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", metadata={"Software": None})
    return path
