"""Cell-level scoring: the protocol's three change sides sorted once per image vs once per side.

The protocol (``diagnosis.score.protocol``) scores every change map on the occupied cells for
``all``, ``added`` and ``removed`` changes, and every no-localizer baseline likewise; the demo
makes ~100k such per-image rankings. Side by side in one run, on the demo's geometry (128 px
maps over 256 x 256 truth cells, with its occupied and changed fractions): (a) ``cell_level``
per side, each image's ranked cells sorted once per side; (b) ``cell_levels`` with the three
sides, the cells any side ranks sorted once. Both must give identical APs; the ratio (a)/(b)
is the speed-up. ``removed`` ranks every cell the live scan leaves empty (98% of them), so
that sort dominates and the gain is the two small ones.

    .venv/bin/python benchmarks/bench_scoring.py [--images 120] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from toolkit.score.metrics import ChangeSide, cell_level, cell_levels
from toolkit.truth.cells import CellTruth

SIDES: tuple[ChangeSide, ...] = ("all", "added", "removed")


def truth(changed: np.ndarray, live: np.ndarray, mapped: np.ndarray) -> CellTruth:
    return CellTruth(
        changed=changed, live_height=live.astype(np.float32),
        map_height=mapped.astype(np.float32), live_occupied=live, map_occupied=mapped,
        live_seen=np.ones_like(live), map_seen=np.ones_like(live), cell_m=0.3, source="data",
        th_percent=20.0, tolerance_cells=0, scan_index=0, stamp=0, registration=None,
        T_world_sensor=np.eye(4),
    )  # fmt: skip


def world(images: int, seed: int = 0) -> tuple[np.ndarray, list[CellTruth]]:
    """Change maps and truths with the demo's fractions (seed 0 WI->SP, exact truth): 1.7% of
    the cells live-occupied, 1.6% map-occupied (mostly the same), 14% of the occupied changed."""
    rng = np.random.default_rng(seed)
    truths = []
    for _ in range(images):
        both = rng.random((256, 256)) < 0.014
        live = both | (rng.random((256, 256)) < 0.003)
        mapped = both | (rng.random((256, 256)) < 0.002)
        changed = (live | mapped) & (rng.random((256, 256)) < 0.14)
        truths.append(truth(changed, live, mapped))
    maps = np.round(rng.random((images, 128, 128)), 3)  # ties, as quantised evidence has
    return maps, truths


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--images", type=int, default=120)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    maps, truths = world(args.images)

    def per_side() -> list[np.ndarray]:
        return [cell_level(maps, truths, cells="occupied", side=s).ap for s in SIDES]

    def shared() -> list[np.ndarray]:
        return [s.ap for s in cell_levels(maps, truths, [("occupied", s) for s in SIDES])]

    for a, b in zip(per_side(), shared(), strict=True):
        if not np.array_equal(a, b, equal_nan=True):
            raise SystemExit("the shared sort changed an AP")
    times: dict[str, list[float]] = {"per side": [], "shared": []}
    for _ in range(args.repeats):
        for name, f in (("per side", per_side), ("shared", shared)):
            t0 = time.perf_counter()
            f()
            times[name].append(time.perf_counter() - t0)
    slow, fast = (statistics.median(times[k]) for k in ("per side", "shared"))
    print(f"{args.images} images x 3 sides, median of {args.repeats}: per side {slow:.2f} s, "
          f"sorted once {fast:.2f} s -> x{slow / fast:.2f} (identical APs)")  # fmt: skip


if __name__ == "__main__":
    main()
