"""The classifier update against retraining from scratch, side by side in one run.

On a synthetic world whose query seasons are driven twice (default: the small one, seed 0,
simulated into ``runs/bench-update-world``): the map season's classifier (the demo's
settings), then for one new season the diagnosis's 20% selection of its update half, and
three ways to bring the classifier up to date with it:

* ``head``: the default update (head fine-tuned on cached body features, map replay);
* ``all``: the whole network fine-tuned (mask augmentation, batch-norm recompute);
* ``scratch``: a fresh network trained with the base schedule on the map data plus the
  same selected images (seed 000's naive domain adaptation).

Each is timed in wall-clock and process CPU seconds (the machine may be shared: CPU time is
the steadier figure), and each updated classifier's top-1 on the evaluation half is printed,
so cost and benefit stand side by side. The bar: an update costs <= 25% of ``scratch``.

    python benchmarks/bench_update.py [--world DIR | --data DIR] [--size small] [--seed 0]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from diagnosis.localizer.classifier import ClassifierConfig, ClassifierLocalizer
from diagnosis.localizer.train_classifier import train_classifier
from diagnosis.update.classifier import ClassifierUpdateConfig, ClassifierUpdater
from diagnosis.update.evaluate import localized
from diagnosis.update.halves import split_halves
from diagnosis.update.place_evidence import place_evidence
from diagnosis.update.selection import SelectConfig, select_images
from toolkit.core.config import replace
from toolkit.image.preprocess import preprocess
from toolkit.learn.training import TrainConfig
from toolkit.sim import sim_config, simulate


def timed(step):  # type: ignore[no-untyped-def]
    wall, cpu = time.perf_counter(), time.process_time()
    value = step()
    return value, time.perf_counter() - wall, time.process_time() - cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--world", type=Path, default=Path("runs/bench-update-world"))
    ap.add_argument("--data", type=Path, help="an existing world (query seasons driven twice)")
    ap.add_argument("--size", default="small")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--new", default="2012-03-31", help="the new season")
    ap.add_argument("--survey-fraction", "--budget", type=float, default=0.2)
    ap.add_argument("--epochs", type=int, default=6, help="base classifier epochs (the demo's)")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    if args.data is None:
        cfg = sim_config(args.size, query_traversals=2)
        simulate(args.world, args.size, seed=args.seed, config=cfg, progress=False)
    world = args.data or args.world
    stacks = preprocess(world, progress=False)
    base = ClassifierConfig()
    clf_cfg = replace(
        base,
        train=TrainConfig(epochs=args.epochs, seed=args.seed, device="cpu"),
        split=replace(base.split, train_every=2),
    )
    runs = world / "runs"
    fit = train_classifier(stacks, runs / "classifier", clf_cfg, resume=True, progress=False)
    localizer = ClassifierLocalizer.load(fit.best_path, "cpu")
    stack = stacks.stacks[args.new]
    halves = split_halves(stack)
    evidence = place_evidence(localizer, stack, halves.update)
    sel = select_images(
        halves, SelectConfig(survey_fraction=args.survey_fraction), stack.places, evidence
    )
    before = localized(localizer, stack, halves.evaluate).mean()
    print(
        f"{stacks.map_session} -> {args.new}: diagnosis selects {len(sel.indices)} of "
        f"{len(halves.update)} update images in {len(sel.places)} places; top-1 on the "
        f"evaluation half ({len(halves.evaluate)} images) before any update {before:.3f}"
    )
    ways = {
        "head": ClassifierUpdateConfig(device="cpu"),
        "all": ClassifierUpdateConfig(trainable="all", epochs=2, lr=2e-3, device="cpu"),
        "scratch": ClassifierUpdateConfig(
            from_scratch=True, replay_every=clf_cfg.split.train_every, new_repeat=1, device="cpu"
        ),
    }
    rows = {}
    for name, way in ways.items():
        run_dir = runs / f"bench-{name}-{time.time_ns()}"
        updater = ClassifierUpdater(stacks, fit.best_path, way)
        result, wall, cpu = timed(lambda: updater.update(args.new, sel.indices, run_dir))  # noqa: B023
        acc = localized(ClassifierLocalizer.load(result.last_path, "cpu"), stack, halves.evaluate)
        rows[name] = (wall, cpu, float(np.mean(acc)), updater)
    scratch_wall, scratch_cpu = rows["scratch"][0], rows["scratch"][1]
    print(
        f"{'way':<9}{'epochs':>7}{'wall s':>9}{'cpu s':>9}{'wall ratio':>12}{'cpu ratio':>11}{'top-1':>8}"
    )
    for name, (wall, cpu, acc, updater) in rows.items():
        epochs = updater.tuned_config().train.epochs
        print(
            f"{name:<9}{epochs:>7}{wall:>9.1f}{cpu:>9.1f}{wall / scratch_wall:>12.3f}"
            f"{cpu / scratch_cpu:>11.3f}{acc:>8.3f}"
        )
    print("ratio = cost / cost of retraining from scratch (bar: <= 0.25); the update's")
    print("wall time includes computing the body features of its images once")


if __name__ == "__main__":
    main()
