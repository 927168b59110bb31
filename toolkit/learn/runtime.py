"""Where and how a training process runs: seeds, the device, the torchrun process group, and
the per-epoch random order shared by every rank (so 1 and N processes see the same samples,
and a run resumed at an epoch boundary draws what an uninterrupted one would); and the batch a
trained network answers in."""

from __future__ import annotations

import os
import random
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch
import torch.distributed as torch_dist

from toolkit.core.errors import ConfigError

#: Images per forward pass when a localizer answers (not a training batch): on a CPU a batch of
#: 128 px images larger than ~64 overflows the caches: at 256 each image costs 1.6x (the
#: classifier) and 1.5-1.8x (the descriptors) what it costs at 32, and every size gives the same
#: outputs (benchmarks/bench_inference_batch.py).
INFERENCE_BATCH = 32


def set_seed(seed: int) -> None:
    """Seed Python, numpy and torch, and ask torch for deterministic kernels."""
    random.seed(seed)
    np.random.seed(seed % (2**32))  # noqa: NPY002 (legacy global RNG, for third-party code)
    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True, warn_only=True)
    if torch.backends.cudnn.is_available():
        torch.backends.cudnn.benchmark = False
        torch.backends.cudnn.deterministic = True


def resolve_device(name: str) -> torch.device:
    """``auto`` -> CUDA when available, else CPU; ``cuda`` without a GPU is a clear error."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("--device cuda was asked for, but torch sees no CUDA device")
    if name not in ("cpu", "cuda"):
        raise ConfigError(f"unknown device {name!r}; use auto, cpu or cuda")
    return torch.device(name)


@dataclass(frozen=True)
class Dist:
    """Where this process stands in a (possibly single-process) run."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def active(self) -> bool:
        return self.world_size > 1


def init_distributed(device: torch.device) -> Dist:
    """Join the ``torchrun`` process group when launched by it; a no-op otherwise."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist()
    rank = int(os.environ["RANK"])
    local = int(os.environ.get("LOCAL_RANK", "0"))
    if not torch_dist.is_initialized():
        backend = "nccl" if device.type == "cuda" else "gloo"
        if device.type == "cuda":
            torch.cuda.set_device(local)
        torch_dist.init_process_group(backend=backend)
    return Dist(rank, world, local)


def epoch_generator(seed: int, epoch: int, stream: int = 0) -> torch.Generator:
    """The generator for one epoch's order/augmentation: a function of (seed, epoch) only."""
    return torch.Generator().manual_seed(seed * 1_000_003 + epoch * 101 + stream)


def epoch_batches(
    n: int, batch_size: int, generator: torch.Generator, dist: Dist, drop_last: bool = True
) -> Iterator[np.ndarray]:
    """Indices of this rank's share of each global batch of a random permutation of ``n``.

    Every rank draws the same permutation; global batch ``b`` is split into ``world_size``
    contiguous shares, so the union over ranks is exactly the single-process batch.
    """
    if batch_size % dist.world_size:
        raise ConfigError(
            f"global batch {batch_size} does not split over {dist.world_size} processes"
        )
    order = torch.randperm(n, generator=generator).numpy()
    share = batch_size // dist.world_size
    stop = (n // batch_size) * batch_size if drop_last else n
    if stop == 0:
        raise ConfigError(f"{n} training samples are fewer than one batch of {batch_size}")
    for start in range(0, stop, batch_size):
        batch = order[start : start + batch_size]
        yield batch[dist.rank * share : (dist.rank + 1) * share]


def all_reduce_mean(values: dict[str, float], dist: Dist) -> dict[str, float]:
    """Average scalar logs over ranks (for the printed losses only)."""
    if not dist.active or not values:
        return values
    keys = sorted(values)
    t = torch.tensor([values[k] for k in keys], dtype=torch.float64)
    torch_dist.all_reduce(t)
    return {k: float(v) / dist.world_size for k, v in zip(keys, t.tolist())}


class RunningMean:
    """Running means of named losses, for the progress bar and the epoch's CSV row."""

    def __init__(self) -> None:
        self.sums: dict[str, float] = {}
        self.count = 0

    def update(self, values: dict[str, float]) -> None:
        for k, v in values.items():
            self.sums[k] = self.sums.get(k, 0.0) + float(v)
        self.count += 1

    def means(self) -> dict[str, float]:
        return {k: v / max(self.count, 1) for k, v in self.sums.items()}
