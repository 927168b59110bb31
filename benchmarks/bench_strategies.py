"""Relevance feedback: queries used vs mAP for every strategy (seed 000 Fig. 7), as a table and
a figure, on a synthetic world (default: the tiny one, simulated into ``runs/bench-world``).

The classifier is trained on the map season; the live images of one season pair are diagnosed
with 24 RoIs each, every strategy spending each budget; cell mAP against the exact truth.
Queries are counted as a live run would make them (answers are replayed, see
``diagnosis.change.dsl.run_dsl``).

    python benchmarks/bench_strategies.py [--world runs/bench-world] [--size tiny] [--seed 1]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from diagnosis.change.detect import LiveConfig, live_indices
from diagnosis.localizer.classifier import ClassifierConfig, ClassifierLocalizer
from diagnosis.localizer.train_classifier import train_classifier
from diagnosis.score.experiments import PairResult, plot_strategy_curves, strategy_curve
from diagnosis.score.scoring import truths_for
from toolkit.core.config import replace
from toolkit.image.preprocess import preprocess
from toolkit.learn.training import TrainConfig
from toolkit.sim import simulate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--world", type=Path, default=Path("runs/bench-world"))
    ap.add_argument("--size", default="tiny")
    ap.add_argument("--seed", type=int, default=1, help="not the demo's seed 0")
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--live", default="2012-03-31")
    ap.add_argument("--every", type=int, default=3)
    ap.add_argument("--budgets", type=float, nargs="+", default=[0.05, 0.1, 0.2, 0.4])
    args = ap.parse_args()

    simulate(args.world, args.size, seed=args.seed, progress=False)
    stacks = preprocess(args.world, progress=False)
    cfg = replace(ClassifierConfig(), train=TrainConfig(epochs=args.epochs, device="cpu"))
    fit = train_classifier(stacks, args.world / "runs" / "classifier", cfg, resume=True)
    localizer = ClassifierLocalizer.load(fit.best_path, "cpu")
    ids = live_indices(stacks.stacks[args.live], LiveConfig(every=args.every))
    pair = PairResult(stacks.map_session, args.live, ids)
    pair.truths["exact"] = truths_for(
        stacks, stacks.map_session, args.live, ids, "exact", cache=args.world / "truth"
    )
    curves = strategy_curve(localizer, stacks, pair, args.budgets, args.world / "strategies")
    full = curves["FULL"][0]
    print(f"{len(ids)} live images x 24 RoIs = {int(full['queries'])} candidates")
    print(f"{'strategy':<22}" + "".join(f"{'budget ' + format(b, 'g'):>14}" for b in args.budgets))
    for name, rows in curves.items():
        cells = "".join(
            f"{r['cell_map']:>8.3f} ({r['cell_map'] / full['cell_map']:.2f})" for r in rows
        )
        print(f"{name:<22}{cells}")
    print("cell mAP (fraction of FULL's); FULL uses every candidate")
    path = args.world / "strategies.png"
    plot_strategy_curves(curves, f"{pair.name}: relevance feedback", path)
    print(f"figure: {path}")


if __name__ == "__main__":
    main()
