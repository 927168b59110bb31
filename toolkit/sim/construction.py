"""The construction site that appears after the map season (seed 000: "building construction").

Season by season (indices into SEASONS): 0 WI a lawn with a few trees; 1 SP the trees are
gone, a construction fence (2 m) surrounds the site, material piles (0.8-1.3 m) lie inside;
2 SU fences, containers (ISO 20 ft) and a site cabin; 3 AU fences and cabin, the containers
moved (new instances elsewhere in the site).
"""

from __future__ import annotations

import numpy as np

from toolkit.sim.lot import Lot, inset_quad
from toolkit.sim.objects import ObjectSet, season_mask
from toolkit.sim.plants import add_tree


def construction_site(lot: Lot, objs: ObjectSet, rng: np.random.Generator) -> np.ndarray | None:
    """Place a site of ~30 x 20 m in ``lot`` and fill it (module docstring).

    Returns:
        the site's footprint ``[4, 2]`` (world xy), or None when the block had no room.
    """
    for _ in range(20):
        length, width = rng.uniform(24.0, 34.0), rng.uniform(16.0, 24.0)
        cu, cv = lot.random_point(rng, border_m=min(length, width) / 2 + 1.0)
        if lot.place([(cu, cv, length, width, 0.0)], margin=1.0):
            break
    else:
        return None
    site = Lot(
        np.array(
            [
                lot.to_world(cu + su * length / 2, cv + sv * width / 2)[:2]
                for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1))
            ]
        )
    )
    later = season_mask([1, 2, 3])
    for _ in range(int(rng.integers(2, 5))):
        u, v = site.random_point(rng, 2.0)
        if site.place([(u, v, 3.0, 3.0, 0.0)], margin=0.0):
            x, y, _ = site.to_world(u, v)
            add_tree(objs, x, y, rng, season_mask([0]))
    gate = int(rng.integers(4))
    for k, (a, b) in enumerate(site.edges()):
        d = b - a
        n = float(np.linalg.norm(d))
        yaw = float(np.arctan2(d[1], d[0]))
        pieces = [(0.0, n)] if k != gate else [(0.0, 0.4 * n), (0.4 * n + 5.0, n)]
        parts = []
        for s0, s1 in pieces:
            c = a + d / n * (s0 + s1) / 2
            parts.append(site.box((float(c[0]), float(c[1]), s1 - s0, 0.05, yaw), 0.0, 2.0))
        objs.add("construction_fence", parts, later)
    inner = Lot(inset_quad(np.array([site.to_world(*q)[:2] for q in site.quad]), 1.5))

    def drop(kind: str, size: tuple[float, float, float], mask: int) -> None:
        for _ in range(20):
            rect = (
                *inner.random_point(rng, 1.0),
                size[0],
                size[1],
                float(rng.choice([0.0, np.pi / 2])),
            )
            if inner.place([rect], margin=0.6):
                objs.add(kind, [inner.box(rect, 0.0, size[2])], mask)
                return

    for _ in range(int(rng.integers(2, 4))):
        drop(
            "material",
            (rng.uniform(2.0, 4.0), rng.uniform(1.5, 3.0), rng.uniform(0.8, 1.3)),
            season_mask([1]),
        )
    drop("cabin", (6.0, 3.0, 2.8), season_mask([2, 3]))
    # ISO 20 ft container: 6.06 x 2.44 x 2.59 m.
    for season in (2, 3):
        for _ in range(int(rng.integers(1, 4))):
            drop("container", (6.06, 2.44, 2.59), season_mask([season]))
    return np.array([site.to_world(*q)[:2] for q in site.quad])
