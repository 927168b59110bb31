"""Descriptor speed on CPU, and recall@1 of every localizer per query season and query yaw.

Without ``--stacks``: speed (below). With ``--stacks S --checkpoint C``: recall@1 at 5 m of
the descriptor, Scan Context and raw BEV on every query set of ``S`` (the map season's
held-out traversal, then each query season), every query item's answer kept so each figure
has a paired-bootstrap interval over its queries; with ``--yaws`` the same with every query
turned about the sensor by each angle (the yaw sweep: a traversal driven the other way sees
its places turned by 180 deg).

    .venv/bin/python benchmarks/bench_descriptor.py --stacks RUN/data/stacks/cpu \
        --checkpoint RUN/runs/descriptor-*/best.safetensors --yaws 0 45 90 135 180 --every 4

Speed:

1. Extraction: ``embed_stack`` (memory-mapped stack -> ``Z``) with the small backbone at
   128 px, batch 64.
2. Training: steps/s of the real loop (the body of :meth:`DescriptorTraining.step`: gather
   the pairs from the on-disk stack, augment both members, forward/backward of G and D) against
   :meth:`DescriptorTraining.update` on a batch already in memory and augmented
   (forward/backward only).
   Target: ratio >= 0.8 (data loading is not the bottleneck). The two are interleaved step by
   step and medians are compared, so load from other jobs on a shared machine hits both
   alike; the gather and augmentation times are printed too.

The stack is synthetic (``tests.synthetic``): speed does not depend on what the pixels show.

    .venv/bin/python benchmarks/bench_descriptor.py [--steps 12] [--batch 32] [--size 128]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from retrieval.descriptor import DescriptorConfig, build_descriptor
from retrieval.embed import embed_stack
from retrieval.train import (
    DescriptorData,
    DescriptorTraining,
    descriptor_config,
    pair_augmentation,
)
from tests.synthetic import place_pattern_stack
from toolkit.learn import augment
from toolkit.learn.training import Dist, epoch_generator, set_seed


def extraction(stack, repeats: int) -> float:  # type: ignore[no-untyped-def]
    """Images/s of ``embed_stack`` (best of ``repeats``)."""
    model = build_descriptor(DescriptorConfig(), stack.shape[0])
    embed_stack(model, stack, np.arange(64), batch_size=64)  # warm-up
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        embed_stack(model, stack, batch_size=64)
        best = min(best, time.perf_counter() - t0)
    return len(stack) / best


def training(stack, steps: int, batch: int) -> dict[str, float]:  # type: ignore[no-untyped-def]
    """Median seconds per step of the real loop and of update-only on an in-memory batch.

    The real step is timed in its parts (the body of :meth:`DescriptorTraining.step`):
    gather from the stack, augment, update. Medians, because the machines are shared and a
    few steps stall when other jobs run.
    """
    config = descriptor_config(train={"batch_size": batch, "device": "cpu"})
    set_seed(0)
    task = DescriptorTraining(config, DescriptorData.from_stack(stack, config), Dist())
    pairs, gen = task.data.pairs, epoch_generator(0, 0, 2)
    cands = pairs.draw(gen)
    _, h, w = stack.shape
    # The in-memory batch is augmented once, so both sides train on images alike.
    first = pair_augmentation(config, batch, h, w, gen)
    fixed = (
        augment.apply(task.images(pairs.anchors[:batch]), first[0]),
        augment.apply(task.images(cands[:batch]), first[1]),
    )
    times: dict[str, list[float]] = {"gather": [], "augment": [], "real": [], "memory": []}
    for k in range(steps + 2):  # 2 warm-up steps of each
        pick = np.random.default_rng(k).choice(len(pairs), batch, replace=False)
        orig, cand = pairs.anchors[pick], cands[pick]
        aug = pair_augmentation(config, batch, h, w, gen)
        t0 = time.perf_counter()
        x_orig, x_cand = task.images(orig), task.images(cand)
        t1 = time.perf_counter()
        x_orig, x_cand = augment.apply(x_orig, aug[0]), augment.apply(x_cand, aug[1])
        t2 = time.perf_counter()
        task.update(x_orig, x_cand, orig, cand)
        t3 = time.perf_counter()
        task.update(*fixed, pairs.anchors[:batch], cands[:batch])
        t4 = time.perf_counter()
        if k >= 2:
            times["gather"].append(t1 - t0)
            times["augment"].append(t2 - t1)
            times["real"].append(t3 - t0)
            times["memory"].append(t4 - t3)
    return {key: float(np.median(v)) for key, v in times.items()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=12, help="timed training steps of each")
    parser.add_argument("--batch", type=int, default=32, help="global batch (pairs)")
    parser.add_argument("--size", type=int, default=128, help="image side [px]")
    parser.add_argument("--repeats", type=int, default=3, help="extraction runs (best kept)")
    parser.add_argument("--stacks", help="recall mode: a mapdiag preprocess folder")
    parser.add_argument("--checkpoint", help="recall mode: the descriptor (best.safetensors)")
    parser.add_argument("--yaws", type=float, nargs="+", default=[0.0], help="query yaws [deg]")
    parser.add_argument("--every", type=int, default=4, help="every k-th query image")
    parser.add_argument("--no-baselines", action="store_true", help="the descriptor only")
    parser.add_argument("--json", help="also write the hits and intervals here")
    args = parser.parse_args()
    if args.stacks:
        from diagnosis.localizer.season_table import render_table, season_table

        table = season_table(
            args.stacks,
            args.checkpoint,
            yaws_deg=args.yaws,
            every=args.every,
            baselines=not args.no_baselines,
            json_path=args.json,
        )
        print(render_table(table))
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        stack = place_pattern_stack(
            Path(tmp) / "map",
            n_places=8,
            per_place=16,
            traversals=3,
            shape=(1, args.size, args.size),
        )
        ips = extraction(stack, args.repeats)
        t = training(stack, args.steps, args.batch)
    real, memory = 1.0 / t["real"], 1.0 / t["memory"]
    rows = [
        ("torch threads", f"{torch.get_num_threads()}"),
        (f"extraction, small, {args.size} px, batch 64", f"{ips:8.1f} images/s"),
        (f"train step, real loop (batch {args.batch} pairs)", f"{real:8.2f} steps/s"),
        ("train step, batch in memory", f"{memory:8.2f} steps/s"),
        ("ratio real / in memory (target >= 0.8)", f"{real / memory:8.2f}"),
        ("  gather from the stack per step", f"{1000 * t['gather']:8.1f} ms"),
        ("  augmentation per step", f"{1000 * t['augment']:8.1f} ms"),
        ("training images/s (real loop, 2 per pair)", f"{2 * args.batch * real:8.1f}"),
    ]
    width = max(len(r[0]) for r in rows)
    for name, value in rows:
        print(f"{name:<{width}}  {value}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
