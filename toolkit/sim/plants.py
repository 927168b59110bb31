"""Trees and bushes: static trunks, one foliage instance per leafy season, bare in winter.

Foliage by season is a *different instance* per season (seed 000: "falling leaves" is one of
NCLT's changes), so the change truth lists every crown and bush between any two seasons;
crowns sit mostly above the MNTH band (0.5-1.5 m), bushes inside it.
"""

from __future__ import annotations

import numpy as np

from toolkit.sim.objects import ObjectSet, season_mask


def sign(rng: np.random.Generator) -> float:
    """+1 or -1 with equal probability (one draw)."""
    return 1.0 if rng.random() < 0.5 else -1.0


def add_tree(objs: ObjectSet, x: float, y: float, rng: np.random.Generator, mask: int) -> None:
    """A trunk (static) and one crown instance per leafy season (bare in winter)."""
    trunk_r = rng.uniform(0.14, 0.32)
    crown_r = rng.uniform(1.6, 3.4)
    base = rng.uniform(2.2, 3.4)
    top = base + rng.uniform(3.0, 6.5)
    objs.add("trunk", [("cyl", x, y, trunk_r, 0.0, base + 0.8)], mask)
    # Spring: small leaves; summer: full crown hanging lower; autumn: thinning.
    for season, scale, z0, z1 in (
        (1, 0.6, base + 0.4, top - 0.6),
        (2, 1.0, base - 0.3, top),
        (3, 0.8, base, top - 0.3),
    ):
        if mask >> season & 1:
            objs.add("crown", [("cyl", x, y, crown_r * scale, z0, z1)], season_mask([season]))


def add_bush(objs: ObjectSet, x: float, y: float, rng: np.random.Generator) -> None:
    """Low foliage: one instance per leafy season, none in winter (bare twigs return little)."""
    r = rng.uniform(0.5, 1.1)
    h = rng.uniform(0.8, 1.5)
    for season, rs, hs in ((1, 0.7, 0.8), (2, 1.0, 1.0), (3, 0.85, 0.9)):
        objs.add("bush", [("cyl", x, y, r * rs, 0.0, h * hs)], season_mask([season]))
