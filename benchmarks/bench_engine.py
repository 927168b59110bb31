"""Masked queries per second through the engine vs the localizer's raw forward pass.

Side by side in one run: (a) ``run_queries`` with B live images x M random windows, the masks
built on the device in chunks; (b) the same localizer's ``predict`` on an equal batch of
already-masked images built beforehand. The ratio (a)/(b) says how much the engine's
bookkeeping costs; target >= 0.8. Both localizers are measured: the small-CNN classifier and
the retrieval localizer (descriptor + flat L1 faiss), with untrained weights (speed does not
depend on them).

    python benchmarks/bench_engine.py [--images 16] [--windows 32] [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from diagnosis.evidence.engine import run_queries
from diagnosis.localizer.classifier import ClassifierConfig, ClassifierLocalizer, build_model
from retrieval.descriptor import DescriptorConfig, build_descriptor
from retrieval.index import IndexConfig, build_index
from retrieval.localizer import RetrievalLocalizer
from toolkit.core.geometry import planar_pose
from toolkit.image.masks import evidence_masks, random_windows, window_masks
from toolkit.image.places import PlaceConfig, PlaceTable

SIZE, PLACES = 128, 30


def place_table() -> PlaceTable:
    xy = np.array([[40.0 * k + 20, 20.0] for k in range(PLACES)])
    return PlaceTable.build(xy, PlaceConfig(min_images=1))


def classifier() -> ClassifierLocalizer:
    model = build_model(ClassifierConfig(), 1, PLACES)
    return ClassifierLocalizer(model, place_table(), (1, SIZE, SIZE), "cpu", batch_size=256)


def retrieval() -> RetrievalLocalizer:
    g = build_descriptor(DescriptorConfig(), 1).eval()
    n = 2000
    rng = np.random.default_rng(0)
    with torch.no_grad():
        z = g.embed(torch.rand(256, 1, SIZE, SIZE)).numpy()
    z = np.concatenate([z + 0.01 * rng.standard_normal(z.shape) for _ in range(n // 256 + 1)])[:n]
    poses = np.stack([planar_pose(40.0 * (i % PLACES) + 20, 20.0, 0.0) for i in range(n)])
    index = build_index(
        z.astype(np.float32),
        poses,
        np.arange(n) % PLACES,
        IndexConfig(kind="flat"),
        session="bench",
        image_index=np.arange(n),
        stamps=np.arange(n),
        traversals=np.zeros(n, dtype=np.int64),
    )

    def embed(x: torch.Tensor) -> torch.Tensor:
        return g.embed(x)

    return RetrievalLocalizer(
        embed, index, place_table(), (1, SIZE, SIZE), k=25, temperature=0.05, batch_size=256
    )


def median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--images", type=int, default=16)
    ap.add_argument("--windows", type=int, default=32)
    ap.add_argument("--side", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    torch.manual_seed(0)
    images = (torch.rand(args.images, 1, SIZE, SIZE) < 0.05).float()
    targets = np.zeros(args.images, dtype=np.int64)
    gen = torch.Generator().manual_seed(0)
    windows = torch.stack(
        [random_windows(args.windows, SIZE, SIZE, args.side, gen) for _ in range(args.images)]
    )
    keep = evidence_masks(window_masks(windows.reshape(-1, 4), SIZE, SIZE), "keep")
    prebuilt = images.repeat_interleave(args.windows, 0) * keep[:, None].float()
    n = args.images * args.windows
    print(f"{n} masked queries ({args.images} images x {args.windows} windows of {args.side} px)")
    print(f"{'localizer':<12}{'engine q/s':>12}{'raw q/s':>10}{'ratio':>8}  target >= 0.8")
    with torch.no_grad():
        for name, loc in (("classifier", classifier()), ("retrieval", retrieval())):
            engine = median_time(
                lambda loc=loc: run_queries(loc, images, targets, windows, "keep", chunk_size=256),
                args.repeats,
            )
            raw = median_time(lambda loc=loc: loc.predict(prebuilt), args.repeats)
            ratio = raw / engine
            verdict = "PASS" if ratio >= 0.8 else "FAIL"
            print(f"{name:<12}{n / engine:>12.0f}{n / raw:>10.0f}{ratio:>8.2f}  {verdict}")


if __name__ == "__main__":
    main()
