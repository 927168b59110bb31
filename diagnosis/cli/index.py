"""``mapdiag index STACKS --checkpoint RUN/best.safetensors --out INDEX``: the retrieval
database of a trained descriptor over the map session, with its calibrated temperature."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from retrieval.index import IndexConfig
    from retrieval.index_map import MapIndexConfig
    from toolkit.core.config import add_arguments as add_config

    parser.add_argument("stacks", type=Path, help="a `mapdiag preprocess` output folder")
    parser.add_argument(
        "--checkpoint", type=Path, required=True, help="descriptor checkpoint (.safetensors)"
    )
    parser.add_argument("--out", type=Path, required=True, help="index folder to write")
    parser.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto")
    parser.add_argument(
        "--overwrite", action="store_true", help="replace what --out holds (another index)"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_config(parser, MapIndexConfig)
    add_config(parser, IndexConfig)


def run(args: argparse.Namespace) -> int:
    from retrieval.index import IndexConfig
    from retrieval.index_map import MapIndexConfig, index_map
    from toolkit.core.config import from_args

    made = index_map(
        args.stacks,
        args.checkpoint,
        args.out,
        from_args(IndexConfig, args),
        from_args(MapIndexConfig, args),
        device=args.device,
        overwrite=args.overwrite,
        progress=not args.no_progress,
    )
    index = made.index
    print(
        f"index in {made.out}: {len(index)} x {index.dim} descriptors, {index.kind} "
        f"{index.config.metric}, spacing {index.header['spacing_m']:g} m"
    )
    print(
        f"temperature {made.temperature:.4g} ({index.config.metric} units): mean entropy "
        f"{made.val_mean_entropy_nat:.3f} nat over {made.val_queries} validation images"
    )
    return 0
