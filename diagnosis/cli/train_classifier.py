"""``mapdiag train-classifier STACKS --out RUN``: train the place classifier localizer."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from diagnosis.localizer.classifier import ClassifierConfig
    from toolkit.core.config import add_arguments as add_config

    parser.add_argument("stacks", type=Path, help="output folder of `mapdiag preprocess`")
    parser.add_argument("--out", type=Path, required=True, help="run folder (checkpoints, CSV)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out")
    parser.add_argument(
        "--overwrite", action="store_true", help="replace the run in --out, starting afresh"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_config(parser, ClassifierConfig)


def run(args: argparse.Namespace) -> int:
    from diagnosis.localizer.classifier import ClassifierConfig
    from diagnosis.localizer.train_classifier import train_classifier
    from toolkit.core.config import from_args

    config = from_args(ClassifierConfig, args)
    result = train_classifier(
        args.stacks, args.out, config, resume=args.resume, overwrite=args.overwrite,
        progress=not args.no_progress,
    )  # fmt: skip
    print(
        f"best val top-1 {result.best_metric:.3f} at epoch {result.best_epoch + 1}: "
        f"{result.best_path}"
    )
    return 0
