"""Which movable instance stands in which slot in which season: the controllable change.

Definition of ``change_rate`` (what the knob means exactly): between consecutive seasons
(WI -> SP -> SU -> AU), ``round(change_rate * n)`` of the ``n`` movable instances of one
category present in the earlier season are gone in the later one, and as many new instances
(new ids, freshly drawn shapes) appear in slots that were free in *both* seasons (so a car never
"changes" into a look-alike in the same spot). A moved bench is therefore one instance removed
and one added elsewhere. Fewer arrive only when too few slots are free.
"""

from __future__ import annotations

import numpy as np

from toolkit.sim.config import SEASONS
from toolkit.sim.objects import ObjectSet

#: Furniture types and their probabilities (benches dominate campus furniture).
FURNITURE = (("bench", 0.5), ("table", 0.2), ("bin", 0.15), ("planter", 0.15))


def occupancy_schedule(
    n_slots: int, occupancy: float, change_rate: float, rng: np.random.Generator
) -> list[tuple[int, int, int]]:
    """Instances as ``(slot, first season, last season)`` (season indices, inclusive)."""
    if n_slots == 0:
        return []
    first = rng.choice(n_slots, size=round(occupancy * n_slots), replace=False)
    live: dict[int, int] = {int(s): 0 for s in np.sort(first)}
    done: list[tuple[int, int, int]] = []
    for k in range(1, len(SEASONS)):
        present = np.array(sorted(live), dtype=np.int64)
        n_change = round(change_rate * len(present))
        none = np.zeros(0, dtype=np.int64)
        leave = rng.choice(present, size=n_change, replace=False) if n_change else none
        free = np.setdiff1d(np.arange(n_slots), present)
        arrive = (
            rng.choice(free, size=min(n_change, len(free)), replace=False) if n_change else none
        )
        for s in sorted(int(v) for v in leave):
            done.append((s, live.pop(s), k - 1))
        for s in sorted(int(v) for v in arrive):
            live[s] = k
    done += [(s, k0, len(SEASONS) - 1) for s, k0 in live.items()]
    return sorted(done, key=lambda r: (r[1], r[0]))


def _mask(first: int, last: int) -> int:
    return sum(1 << k for k in range(first, last + 1))


def add_cars(
    objs: ObjectSet,
    slots: list[tuple[float, float, float]],
    occupancy: float,
    change_rate: float,
    rng: np.random.Generator,
) -> None:
    """Parked cars: body (0.2-0.95 m) + cabin (to 1.4-1.85 m), drawn per instance."""
    for slot, k0, k1 in occupancy_schedule(len(slots), occupancy, change_rate, rng):
        x, y, yaw = slots[slot]
        length, width = rng.uniform(3.9, 5.1), rng.uniform(1.7, 1.95)
        height = rng.uniform(1.4, 1.85)
        yaw = yaw + rng.normal(0.0, np.radians(2.0)) + (np.pi if rng.random() < 0.5 else 0.0)
        shift = rng.normal(0.0, 0.2)
        x, y = x + shift * np.cos(yaw), y + shift * np.sin(yaw)
        back = -0.08 * length
        cx, cy = x + back * np.cos(yaw), y + back * np.sin(yaw)
        parts = [
            ("box", x, y, length, width, yaw, 0.2, 0.95),
            ("box", cx, cy, 0.55 * length, 0.92 * width, yaw, 0.95, height),
        ]
        objs.add("car", parts, _mask(k0, k1))


def add_furniture(
    objs: ObjectSet,
    slots: list[tuple[float, float, float]],
    occupancy: float,
    change_rate: float,
    rng: np.random.Generator,
) -> None:
    """Benches (seat + backrest to 0.9 m), picnic tables (0.78 m), bins (1.0 m), planters (0.9 m)."""
    names = [f[0] for f in FURNITURE]
    probs = [f[1] for f in FURNITURE]
    for slot, k0, k1 in occupancy_schedule(len(slots), occupancy, change_rate, rng):
        x, y, yaw = slots[slot]
        kind = str(rng.choice(names, p=probs))
        yaw = yaw + rng.normal(0.0, np.radians(5.0))
        c, s = np.cos(yaw), np.sin(yaw)
        parts: list[tuple]
        if kind == "bench":
            parts = [
                ("box", x, y, 1.8, 0.55, yaw, 0.0, 0.48),
                ("box", x + 0.25 * s, y - 0.25 * c, 1.8, 0.08, yaw, 0.48, 0.9),
            ]
        elif kind == "table":
            parts = [("box", x, y, 1.8, 1.5, yaw, 0.0, 0.78)]
        elif kind == "bin":
            parts = [("cyl", x, y, 0.3, 0.0, 1.0)]
        else:
            parts = [("box", x, y, 1.0, 1.0, yaw, 0.0, 0.9)]
        objs.add(kind, parts, _mask(k0, k1))
