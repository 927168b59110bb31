"""Cell-level scoring: the protocol's three change sides, each image's cells ranked by one sort
of its pixels, vs the definition (each side's cells sorted on their own).

The protocol (``diagnosis.score.protocol``) scores every change map on the occupied cells for
``all``, ``added`` and ``removed`` changes, and every no-localizer baseline likewise; the demo
makes ~100k such per-image rankings. Side by side in one run, on the demo's geometry (128 px
maps over 256 x 256 truth cells, with its occupied and changed fractions): (a) per side, the
side's kept cells sorted (the reference definition, ``both_aps`` of the resampled scores);
(b) the cells any side ranks sorted once, the way before this (one sort of ~64k cells per
image); (c) ``cell_levels``: the 16k pixels sorted once and each pixel's cells taken in that
order (``toolkit.score.metrics.cells_descending``). All must give identical APs; the ratios
are the speed-ups. ``removed`` ranks every cell the live scan leaves empty (98% of them), so
its sort dominates (a) and (b).

Then the region level's bootstrap (``toolkit.score.bootstrap.pooled_ap_ratio``, two per
scored map): 1000 resamples of the images, each pool of windows ranked on its own (the
definition), vs the windows sorted once and each draw's images counted as weights; the
intervals must agree to 1e-12.

    .venv/bin/python benchmarks/bench_scoring.py [--images 120] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from toolkit.score.ap import average_precision, both_aps, descending, ranked_aps
from toolkit.score.bootstrap import pooled_ap_ratio
from toolkit.score.metrics import ChangeSide, cell_levels, resample, scored_cells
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
        out = np.full((len(SIDES), len(truths)), np.nan)
        for i, t in enumerate(truths):
            scores = resample(maps[i], 256)
            for v, side in enumerate(SIDES):
                keep, positives = scored_cells(t, "occupied", side)
                if positives[keep].any():
                    out[v, i] = both_aps(scores[keep], positives[keep])[0]
        return list(out)

    def cells_once() -> list[np.ndarray]:
        out = np.full((len(SIDES), len(truths)), np.nan)
        for i, t in enumerate(truths):
            scores = resample(maps[i], 256).ravel()
            kept = [tuple(m.ravel() for m in scored_cells(t, "occupied", s)) for s in SIDES]
            ranked = np.flatnonzero(np.logical_or.reduce([k for k, _ in kept]))
            order = ranked[descending(scores[ranked])]
            for v, (keep, positives) in enumerate(kept):
                r = order[keep[order]]
                if positives[r].any():
                    out[v, i] = ranked_aps(scores[r], positives[r])[0]
        return list(out)

    def pixels_once() -> list[np.ndarray]:
        return [s.ap for s in cell_levels(maps, truths, [("occupied", s) for s in SIDES])]

    ways = {"per side": per_side, "cells once": cells_once, "pixels once": pixels_once}
    reference = per_side()
    for name, f in ways.items():
        for a, b in zip(reference, f(), strict=True):
            if not np.array_equal(a, b, equal_nan=True):
                raise SystemExit(f"{name} changed an AP")
    times: dict[str, list[float]] = {k: [] for k in ways}
    for _ in range(args.repeats):
        for name, f in ways.items():
            t0 = time.perf_counter()
            f()
            times[name].append(time.perf_counter() - t0)
    med = {k: statistics.median(v) for k, v in times.items()}
    print(
        f"{args.images} images x 3 sides, median of {args.repeats}: "
        + ", ".join(f"{k} {v:.2f} s" for k, v in med.items())
        + f" -> pixels once x{med['cells once'] / med['pixels once']:.2f} over cells once, "
        f"x{med['per side'] / med['pixels once']:.2f} over per side (identical APs)"
    )

    region(args.images, args.repeats)


def region_by_definition(
    s: np.ndarray, y: np.ndarray, ref: np.ndarray, resamples: int, seed: int = 0
) -> tuple[float, float, float]:
    """The region ratio one resample at a time, each pool ranked on its own."""

    def ratio(idx: np.ndarray) -> float:
        yy = y[idx].ravel()
        den = average_precision(ref[idx].ravel(), yy) if yy.any() else 0.0
        return average_precision(s[idx].ravel(), yy) / den if den > 0 else float("nan")

    rng = np.random.default_rng(seed)
    draws = np.array([ratio(rng.integers(0, len(s), len(s))) for _ in range(resamples)])
    low, high = np.percentile(draws[np.isfinite(draws)], [2.5, 97.5])
    return ratio(np.arange(len(s))), float(low), float(high)


def region(images: int, repeats: int, windows: int = 32) -> None:
    """The region ratio's bootstrap on ``images`` x ``windows`` (the demo's 32) scores."""
    rng = np.random.default_rng(1)
    s, ref = rng.random((2, images, windows))
    y = rng.random((images, windows)) < 0.1 + 0.3 * s  # a detector better than the reference
    a = region_by_definition(s, y, ref, 1000)
    b = pooled_ap_ratio(s, y, ref, resamples=1000).as_tuple()
    if not np.allclose(a, b, rtol=1e-12, atol=0):
        raise SystemExit(f"the sorted-once bootstrap changed the interval: {a} vs {b}")
    times: dict[str, list[float]] = {"definition": [], "sorted once": []}
    for _ in range(repeats):
        for name, f in (
            ("definition", lambda: region_by_definition(s, y, ref, 1000)),
            ("sorted once", lambda: pooled_ap_ratio(s, y, ref, resamples=1000)),
        ):
            t0 = time.perf_counter()
            f()
            times[name].append(time.perf_counter() - t0)
    slow, fast = (statistics.median(times[k]) for k in ("definition", "sorted once"))
    print(f"region ratio, {images} images x {windows} windows, 1000 resamples, median of "
          f"{repeats}: definition {slow:.3f} s, sorted once {fast:.3f} s -> x{slow / fast:.1f} "
          f"(intervals equal to 1e-12)")  # fmt: skip


if __name__ == "__main__":
    main()
