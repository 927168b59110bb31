"""Scan Context R@1 at 5 m on a world's scans cast in memory (no files): the quick check of
issue 17's first bar, by kind of query traversal.

Usage: ``python benchmarks/bench_hard_world_sc.py {hard,plain} SEED [EVERY] [--out DIR]
[--size small]``

Database: the map season's training traversals (all but the held-out last one), every 2nd
scan (as the demo's index, ``train_every`` 2); queries: every ``EVERY``-th scan (default 4) of
both traversals of each query season. R@1 at 5 m as ``retrieval.evaluate`` counts it (queries
with no database scan within 5 m are not counted), with a paired-bootstrap 95% interval over
queries, per season and per kind (forward / reversed, road / footpath). Writes
``sc_<world><seed>.json`` under ``--out`` (default /tmp/hard-world).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from retrieval.baselines import ScanContextDatabase
from toolkit.image.scancontext import scan_context
from toolkit.image.stacks import level_points
from toolkit.score.bootstrap import paired_bootstrap
from toolkit.sim import SEASONS, World, sim_config
from toolkit.sim.config import HARD_TRAJECTORIES, MAP_SEASON, PLAIN_TRAJECTORIES
from toolkit.sim.lidar import single_thread_blas


def interval(v: np.ndarray) -> str:
    ci = paired_bootstrap(lambda ix: v[ix].mean(axis=1), len(v), batched=True)
    return f"{100 * ci.value:.1f} [{100 * ci.low:.1f}, {100 * ci.high:.1f}] n {len(v)}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("world", choices=["hard", "plain"])
    parser.add_argument("seed", type=int)
    parser.add_argument("every", type=int, nargs="?", default=4)
    parser.add_argument("--out", type=Path, default=Path("/tmp/hard-world"))
    parser.add_argument("--size", default="small", help="world size (tiny: a smoke test)")
    args = parser.parse_args()
    extra = HARD_TRAJECTORIES if args.world == "hard" else PLAIN_TRAJECTORIES
    world = World(sim_config(args.size, **extra), args.seed)
    world.threads = 1
    started = time.perf_counter()

    def cloud(season: str, k: int, i: int) -> np.ndarray:
        with single_thread_blas():
            scan = world.scan(season, k, i)
        return level_points(scan.points(), world.traversals[season][k].poses[i])

    maps = world.traversals[MAP_SEASON]
    items = [(k, i) for k in range(len(maps) - 1) for i in range(0, len(maps[k].stamps), 2)]
    db = ScanContextDatabase.from_clouds(
        (cloud(MAP_SEASON, k, i) for k, i in items), np.stack([maps[k].poses[i] for k, i in items])
    )
    print(f"database: {len(db)} scans ({time.perf_counter() - started:.0f} s)", flush=True)
    out: dict[str, dict] = {}
    for season in SEASONS[1:]:
        hits, kinds = [], []
        for k, trip in enumerate(world.traversals[season]):
            idx = np.arange(0, len(trip.stamps), args.every)
            descs = np.stack([scan_context(cloud(season, k, int(i)), db.config) for i in idx])
            _, nn = db.search(descs, 1)
            q = trip.poses[idx, :2, 3]
            nearest = np.linalg.norm(db.xy[None] - q[:, None], axis=2).min(axis=1)
            hit = np.linalg.norm(db.xy[nn[:, 0]] - q, axis=1) <= 5.0
            hits.append(np.where(nearest <= 5.0, hit.astype(float), np.nan))
            v = trip.variant
            kind = ("rev" if v and v.reverse else "fwd") + (
                "-foot" if v and v.footpath else "-road"
            )
            kinds += [kind] * len(idx)
            print(f"{season} traversal {k} ({kind}): {interval(hits[-1][np.isfinite(hits[-1])])}")
        h = np.concatenate(hits)
        out[season] = {"hits": h.tolist(), "kinds": kinds}
        print(f"{season} Scan Context R@1 5 m: {interval(h[np.isfinite(h)])}", flush=True)
    h = np.concatenate([np.asarray(r["hits"]) for r in out.values()])
    k = np.concatenate([np.asarray(r["kinds"]) for r in out.values()])
    for kind in sorted(set(k.tolist())):
        m = (k == kind) & np.isfinite(h)
        print(f"all query seasons, {kind}: {interval(h[m])}")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"sc_{args.world}{args.seed}.json").write_text(json.dumps(out))


if __name__ == "__main__":
    main()
