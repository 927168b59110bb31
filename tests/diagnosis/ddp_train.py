"""Entry point for the multi-process tests: ``torchrun ... ddp_train.py KIND STACKS RUN``.

Trains the named model with the tiny settings the tests use, so the 1-process and the
N-process run differ only in how the global batch is split.
"""

from __future__ import annotations

import sys
from pathlib import Path


def classifier(stacks: Path, run: Path) -> None:
    from diagnosis.localizer.classifier import ClassifierConfig
    from diagnosis.localizer.train_classifier import train_classifier
    from toolkit.core.config import from_dict

    config = from_dict(ClassifierConfig, TINY_CLASSIFIER)
    train_classifier(stacks, run, config, progress=False)


#: No dropout (its masks are drawn per process) and group norm (batch statistics are per
#: process; CPU has no SyncBatchNorm): the two things that would differ.
TINY_CLASSIFIER = {
    "width": 8,
    "norm": "group",
    "dropout": 0.0,
    "augment": {"mask_sides": [8, 16]},
    "train": {"epochs": 2, "batch_size": 16, "device": "cpu", "threads": 1},
}

if __name__ == "__main__":
    kind, stacks, run = sys.argv[1], Path(sys.argv[2]), Path(sys.argv[3])
    {"classifier": classifier}[kind](stacks, run)
