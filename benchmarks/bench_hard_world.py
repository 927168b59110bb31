"""Place recognition on the plain trajectories and the hard ones, side by side (issue 17).

Usage: ``python benchmarks/bench_hard_world.py [--seeds 0 2] [--worlds plain hard]
[--every 2] [--yaw 0 0.5] [--preset recipe] [--epochs 5] [--z-max-m Z]
[--root /tmp/hard-world/bench] [--keep-scans]``

The localization descriptor of the README's hard-world table (tall stacks, its own preset, no
classifier): ``--worlds hard --seeds 2 3 --z-max-m 6 --preset localization --yaw``.

For each world (``plain``: every traversal drives the whole route forward, 1-2 m apart, the
small world before issue 17; ``hard``: the hard-world options of ``toolkit.sim.variants`` as
``HARD`` below sets them) and seed, as the demo does it: simulate the small world, preprocess,
train the place classifier (the demo's 6 epochs, every 2nd map image; once per ``--yaw``
probability of the random-yaw augmentation) and the descriptor (``--preset`` at ``--epochs``;
the stacks keep heights up to ``--z-max-m``, default the change band's), index the
map season, then per query set (the map season's held-out traversal, each query season, every
``--every``-th image in a place class):

- R@1 at 5 m of the descriptor, raw BEV L1 and Scan Context (the recall protocol of
  ``retrieval.evaluate``: queries without a database image within 5 m are not counted), and
  what a random database image scores (the share of the database within 5 m);
- the classifier's top-1 place accuracy, also on the query images turned by 180 deg (the
  place as a traversal driven the other way sees it);

each with a paired-bootstrap 95% interval over queries (``toolkit.score.bootstrap``). The hard
world also gets R@1 per kind of query traversal (forward / reversed, road / footpath) pooled
over the query seasons. Writes ``results.json`` and ``results.md`` under ``--root`` and
prints the table; each world's simulation wall time is in it. ``--step`` runs one step (the
trainings in parallel processes on a loaded machine); ``all`` then reuses what they made.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from diagnosis.localizer.classifier import ClassifierConfig, ClassifierLocalizer
from diagnosis.localizer.localization import query_sets
from diagnosis.localizer.maps import index_for_session
from diagnosis.localizer.protocol import place_columns
from diagnosis.localizer.train_classifier import train_classifier
from retrieval.baselines import (
    ScanContextDatabase,
    build_raw_bev_index,
    image_ranker,
    rank_all,
    scan_context_ranker,
)
from retrieval.evaluate import default_exclusion, recall_at_n
from retrieval.localizer import RetrievalLocalizer
from retrieval.train import descriptor_config, train_descriptor
from retrieval.train_config import PRESETS
from toolkit.datasets import open_session
from toolkit.image.preprocess import PreprocessConfig, preprocess
from toolkit.learn.augment import rotate_yaw
from toolkit.learn.training import TrainConfig
from toolkit.score.bootstrap import paired_bootstrap
from toolkit.sim import World, sim_config, simulate
from toolkit.sim.config import HARD_TRAJECTORIES, PLAIN_TRAJECTORIES
from toolkit.sim.pipeline import load_world

RADIUS_M = 5.0


def world_config(name: str, size: str = "small") -> Any:
    """The world with the trajectories before issue 17 (``plain``) or the hard ones."""
    return sim_config(size, **(PLAIN_TRAJECTORIES if name == "plain" else HARD_TRAJECTORIES))


def per_query_hits(
    query_xy: np.ndarray,
    retrieved: np.ndarray,
    db_xy: np.ndarray,
    session: str,
    traversals: np.ndarray,
    db_sessions: list[str],
    db_traversals: np.ndarray,
) -> np.ndarray:
    """float ``[Q]``: 1 / 0 where query ``q``'s top-1 is within 5 m, NaN where no database
    item is (``recall_at_n`` of that query alone, the protocol of the tables)."""
    out = np.full(len(query_xy), np.nan)
    for q in range(len(query_xy)):
        ex = default_exclusion(session, traversals[q : q + 1], db_sessions, db_traversals)
        res = recall_at_n(query_xy[q : q + 1], retrieved[q : q + 1], db_xy, (RADIUS_M,), 1,
                          exclusion=ex)  # fmt: skip
        out[q] = res.values[0, 0]
    return out


def interval(values: np.ndarray) -> dict[str, float]:
    """Mean of the non-NaN ``values`` with its paired-bootstrap 95% interval over queries."""
    v = values[np.isfinite(values)]
    if not len(v):
        return {"value": float("nan"), "low": float("nan"), "high": float("nan"), "n": 0}
    ci = paired_bootstrap(lambda idx: v[idx].mean(axis=1), len(v), batched=True)
    return {"value": ci.value, "low": ci.low, "high": ci.high, "n": len(v)}


def train(
    stacks: Any, run: Path, seed: int, args: argparse.Namespace, step: str = "all"
) -> tuple[dict[float, Path], Path | None]:
    """The demo's classifier (once per yaw probability) and the descriptor of ``--preset``:
    best checkpoints (``step``: only the classifiers or only the descriptor)."""
    base = ClassifierConfig()
    clfs = {}
    for p in args.yaw if step in ("all", "classifier") else []:
        cfg = replace(
            base,
            train=TrainConfig(epochs=6, seed=seed),
            split=replace(base.split, train_every=2),
            augment=replace(base.augment, yaw_probability=p),
        )
        fit = train_classifier(stacks, run / f"classifier-yaw{p:g}", cfg, resume=True,
                               overwrite="stale", progress=False)  # fmt: skip
        clfs[p] = fit.best_path
    if step == "classifier":
        return clfs, None
    desc_cfg = descriptor_config(args.preset, train={"epochs": args.epochs, "seed": seed},
                                 split={"train_every": 2})  # fmt: skip
    desc = train_descriptor(stacks, run / f"descriptor-{args.preset}", desc_cfg, resume=True,
                            overwrite="stale", progress=False)  # fmt: skip
    return clfs, desc.best_path


def evaluate(stacks: Any, clfs: dict[float, Path], desc: Path, run: Path, every: int) -> dict:
    """Per query set: per-query outcomes of every localizer (see the module docstring)."""
    map_name = stacks.map_session
    index = index_for_session(stacks, desc, map_name, run / "index", progress=False)
    loc = RetrievalLocalizer.from_files(desc, index, stacks.out / "places.csv", "cpu")
    db = loc.index
    map_stack = stacks.stacks[map_name]
    items = np.asarray(db.image_index)
    raw = build_raw_bev_index(map_stack, items)
    data, fmt = stacks.source
    sc_db = ScanContextDatabase.from_stack(open_session(fmt, data, map_name), map_stack, items)
    classifiers = {p: ClassifierLocalizer.load(path, "cpu") for p, path in clfs.items()}
    from diagnosis.localizer.localization import _raw_neighbours

    out: dict[str, Any] = {}
    for qs in query_sets(stacks, _split(db), every):
        stack = qs.stack
        rankers = {
            "descriptor": image_ranker(loc.neighbours, stack, 40),
            "raw BEV": image_ranker(_raw_neighbours(raw), stack, 40),
            "Scan Context": scan_context_ranker(
                sc_db, open_session(fmt, data, stack.session), stack, 40
            ),
        }
        xy = stack.xy[qs.indices]
        trav = stack.traversals[qs.indices]
        rec: dict[str, Any] = {"traversal": trav.tolist()}
        for name, ranker in rankers.items():
            got = rank_all(ranker, qs.indices)
            rec[name] = per_query_hits(xy, got, db.xy, stack.session, trav,
                                       list(db.item_sessions), db.traversals).tolist()  # fmt: skip
        near = np.linalg.norm(db.xy[None] - xy[:, None], axis=2) <= RADIUS_M
        rec["random"] = near.mean(axis=1).tolist()
        images = torch.from_numpy(stack.float_images(qs.indices))
        targets = stack.places[qs.indices]
        turned = rotate_yaw(images, math.pi)  # the place as a reversed traversal sees it
        for p, clf in classifiers.items():
            cols = np.asarray(place_columns(clf.places, targets))
            with torch.no_grad():
                pdv = {tag: clf.predict(b) for tag, b in (("", images), (" turned 180", turned))}
            for tag, probs in pdv.items():
                top = probs.argmax(dim=1).numpy()
                rec[f"classifier yaw {p:g}{tag}"] = (top == cols).astype(float).tolist()
            # Both turns at test time (the mean PDV of the image and of it turned by 180 deg):
            # the same for a query and for the query turned, so one column says both.
            top = (pdv[""] + pdv[" turned 180"]).argmax(dim=1).numpy()
            rec[f"classifier yaw {p:g} both turns"] = (top == cols).astype(float).tolist()
        out[qs.name] = rec
    return out


def _split(db: Any) -> Any:
    from toolkit.core.config import from_dict
    from toolkit.learn.splits import SplitConfig

    return from_dict(SplitConfig, db.header.get("split", {}))


def run_world(name: str, seed: int, args: argparse.Namespace) -> dict[str, Any] | None:
    root = args.root / f"{name}-{seed}"
    cfg = world_config(name, args.size)
    started = time.perf_counter()
    if args.data is not None:  # a world simulated before: only if it is this one
        data = args.data
        if load_world(data).digest() != World(cfg, seed).digest():
            raise SystemExit(f"{data}: not the {name} {args.size} world of seed {seed}")
        sim_s, skipped = float("nan"), True
    else:
        data = root / "data"
        sim = simulate(data, args.size, seed, config=cfg, progress=False)
        sim_s, skipped = time.perf_counter() - started, bool(sim.skipped)
    band = PreprocessConfig() if args.z_max_m is None else PreprocessConfig(z_max_m=args.z_max_m)
    tag = "" if args.z_max_m is None else f"-z{args.z_max_m:g}"
    stacks = preprocess(data, root / f"stacks{tag}", band, progress=False)
    runs = root / f"runs{tag}"
    if args.step != "all":  # one step of a world run in parallel processes
        if args.step != "preprocess":
            train(stacks, runs, seed, args, args.step)
        return None
    clfs, desc = train(stacks, runs, seed, args)
    assert desc is not None
    sets = evaluate(stacks, clfs, desc, runs, args.every)
    world = World(cfg, seed)
    kinds = {
        (s, k): t.variant for s, trips in world.traversals.items() for k, t in enumerate(trips)
    }
    if not args.keep_scans and args.data is None:
        for season in world.traversals:
            shutil.rmtree(data / season / "velodyne_sync", ignore_errors=True)
    return {"sim_wall_s": sim_s, "skipped": skipped, "sets": sets,
            "variants": {f"{s}/{k}": (None if v is None else v.__dict__) for (s, k), v in kinds.items()}}  # fmt: skip


def summarise(results: dict[str, Any]) -> str:
    lines = []
    for key, res in results.items():
        lines.append(f"\n### {key} (simulated in {res['sim_wall_s']:.0f} s)\n")
        methods = [m for m in next(iter(res["sets"].values())) if m != "traversal"]
        lines.append("| query set | " + " | ".join(methods) + " |")
        lines.append("|---" * (len(methods) + 1) + "|")
        for qs, rec in res["sets"].items():
            cells = []
            for m in methods:
                c = interval(np.asarray(rec[m], dtype=float))
                cells.append(
                    f"{100 * c['value']:.1f} [{100 * c['low']:.1f}, {100 * c['high']:.1f}] (n {c['n']})"
                )
            lines.append(f"| {qs} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 2])
    parser.add_argument("--worlds", nargs="+", default=["plain", "hard"])
    parser.add_argument("--every", type=int, default=2)
    parser.add_argument(
        "--yaw",
        type=float,
        nargs="*",
        default=[0.0, 0.5],
        help="the classifier's random-yaw probabilities (none: no classifier)",
    )
    parser.add_argument(
        "--preset",
        default="recipe",
        choices=sorted(PRESETS),
        help="the descriptor's training preset",
    )
    parser.add_argument("--epochs", type=int, default=5, help="the descriptor's epochs")
    parser.add_argument(
        "--z-max-m",
        type=float,
        default=None,
        help="the stacks keep heights up to this [m] (default: the change band)",
    )
    parser.add_argument("--root", type=Path, default=Path("/tmp/hard-world/bench"))
    parser.add_argument("--keep-scans", action="store_true")
    parser.add_argument("--size", default="small", help="world size (tiny: a smoke test)")
    parser.add_argument("--data", type=Path, default=None, help="that world, simulated before")
    parser.add_argument(
        "--step",
        default="all",
        choices=["all", "preprocess", "classifier", "descriptor"],
        help="run only this step (then run 'all', which reuses what the steps made)",
    )
    args = parser.parse_args()
    args.root.mkdir(parents=True, exist_ok=True)
    path = args.root / "results.json"
    results = json.loads(path.read_text()) if path.exists() else {}
    for seed in args.seeds:
        for name in args.worlds:
            band = "" if args.z_max_m is None else f", 0.5-{args.z_max_m:g} m"
            key = f"{name} seed {seed}, {args.preset}{band}"
            record = run_world(name, seed, args)
            if record is None:
                continue
            results[key] = record
            path.write_text(json.dumps(results))
            (args.root / "results.md").write_text(summarise(results))
            print(summarise({key: results[key]}), flush=True)


if __name__ == "__main__":
    main()
