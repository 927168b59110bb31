"""``mapdiag train-descriptor STACKS --out RUN``: train the ConLocGAN-style retrieval descriptor
(seed 002) on the map session; the run folder's ``best.safetensors`` is the descriptor."""

from __future__ import annotations

import argparse
import os
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from retrieval.train import PRESETS, DescriptorTrainConfig
    from toolkit.core.config import add_arguments as add_config

    parser.add_argument("stacks", type=Path, help="output folder of `mapdiag preprocess`")
    parser.add_argument("--out", type=Path, required=True, help="run folder (checkpoints, CSV)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out")
    parser.add_argument(
        "--overwrite", action="store_true", help="replace the run in --out, starting afresh"
    )
    parser.add_argument(
        "--preset", choices=sorted(PRESETS), default="default", help="named settings to start from"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument(
        "--device",
        dest="train_device",
        choices=["auto", "cpu", "cuda"],
        default=None,
        help="auto = cuda when present (same as --train-device)",
    )
    add_config(parser, DescriptorTrainConfig)


def run(args: argparse.Namespace) -> int:
    from retrieval.train import DescriptorTrainConfig, descriptor_config, train_descriptor
    from toolkit.core.config import from_args

    config = from_args(DescriptorTrainConfig, args, base=descriptor_config(args.preset))
    result = train_descriptor(
        args.stacks, args.out, config, resume=args.resume, overwrite=args.overwrite,
        progress=not args.no_progress,
    )  # fmt: skip
    if int(os.environ.get("RANK", "0")) == 0:
        p = result.pairs
        print(
            f"pairs: {p['with_candidates']} of {p['images']} training images have a candidate "
            f"match (mean {p['mean_candidates']:.1f} candidates)"
        )
        print(
            f"best val recall@1 ({config.val_radius_m:g} m) {result.best_metric:.3f} at epoch "
            f"{result.best_epoch + 1}: {result.best_path}"
        )
    return 0
