"""Inference speed of the demo's networks by forward-pass batch size, side by side.

On a CPU a large batch is not free: at 128 px the activations of 256 images overflow the
caches, and each image costs more than in a batch of 16-64. Measured in one run, interleaved
(every network at every size in each repeat, so machine noise hits all alike): the place
classifier, the retrieval descriptor (``recipe``) and the polar localization descriptor,
untrained (speed does not depend on the weights), on one-channel 128 px images as the demo's
stacks hold. Prints ms per image per batch size, the ratio at
``toolkit.learn.runtime.INFERENCE_BATCH`` to the localizers' former batch sizes, and the
largest difference of outputs between batch sizes (none measured); then the same through the
masked-query engine, as the diagnosis asks.

    .venv/bin/python benchmarks/bench_inference_batch.py [--images 1024] [--repeats 4]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch
from bench_engine import classifier, retrieval  # this folder's engine benchmark: its localizers

from diagnosis.evidence.engine import run_queries
from diagnosis.localizer.classifier import ClassifierConfig, build_model
from retrieval.descriptor import build_descriptor
from retrieval.train_config import descriptor_config
from toolkit.image.masks import random_windows
from toolkit.learn.runtime import INFERENCE_BATCH

SIZES = (8, 16, 32, 64, 128, 256)
#: each localizer's batch size before this benchmark (the recipe descriptor is retrieval's)
FORMER = {"classifier": 256, "retrieval": 64}
NETWORK = {"classifier": "classifier", "retrieval": "recipe"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--images", type=int, default=1024)
    parser.add_argument("--repeats", type=int, default=4)
    args = parser.parse_args()
    torch.manual_seed(0)
    nets = {
        "classifier": build_model(ClassifierConfig(), 1, 300).eval(),
        "recipe": build_descriptor(descriptor_config("recipe").model, 1).eval(),
        "polar": build_descriptor(descriptor_config("polar").model, 1).eval(),
    }
    x = torch.rand(args.images, 1, 128, 128)

    def run(net: torch.nn.Module, batch: int) -> torch.Tensor:
        outs = [net(x[s : s + batch]) for s in range(0, len(x), batch)]
        return torch.cat([o[0] if isinstance(o, tuple) else o for o in outs])

    seconds: dict[tuple[str, int], list[float]] = {(n, b): [] for n in nets for b in SIZES}
    with torch.no_grad():
        for name, net in nets.items():  # same outputs whatever the batch
            ref = run(net, SIZES[0])
            for b in SIZES[1:]:
                diff = (run(net, b) - ref).abs().max().item()
                print(f"{name}: batch {b} vs {SIZES[0]}: max |difference| {diff:.1e}")
        for _ in range(args.repeats):
            for name, net in nets.items():
                for b in SIZES:
                    t0 = time.perf_counter()
                    run(net, b)
                    seconds[(name, b)].append(time.perf_counter() - t0)
    ms = {k: 1e3 * statistics.median(v) / args.images for k, v in seconds.items()}
    print(f"ms per image (median of {args.repeats}, {torch.get_num_threads()} threads):")
    for name in nets:
        print(f"  {name:10s} " + "  ".join(f"{b}: {ms[(name, b)]:.2f}" for b in SIZES))
    new = INFERENCE_BATCH
    for loc, old in FORMER.items():
        net = NETWORK[loc]
        print(f"  {net}: batch {new} vs former {old}: x{ms[(net, old)] / ms[(net, new)]:.2f}")
    engine(args.repeats)


def engine(repeats: int) -> None:
    """Masked queries through the engine (16 images x 32 windows of 50 px, its chunks of 256
    queries split by the localizer's batch), at the former batch sizes and the new one."""
    images = torch.rand(16, 1, 128, 128)
    windows = random_windows(32, 128, 128, 50, torch.Generator().manual_seed(0))
    targets = np.zeros(len(images), dtype=np.int64)
    print("masked queries through the engine, s per 512 (median):")
    for name, loc in (("classifier", classifier()), ("retrieval", retrieval())):
        old, new = FORMER[name], INFERENCE_BATCH
        times: dict[int, list[float]] = {old: [], new: []}
        for _ in range(repeats):
            for b in times:
                loc.batch_size = b
                t0 = time.perf_counter()
                run_queries(loc, images, targets, windows, "keep")
                times[b].append(time.perf_counter() - t0)
        slow, fast = statistics.median(times[old]), statistics.median(times[new])
        print(f"  {name}: batch {old} {slow:.2f} s, batch {new} {fast:.2f} s -> x{slow / fast:.2f}")


if __name__ == "__main__":
    main()
