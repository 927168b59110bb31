"""``mapdiag localize STACKS``: place accuracy and recall@N tables for the localizers."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from diagnosis.localizer.localization import LocalizeConfig
    from toolkit.core.config import add_arguments as add_config

    parser.add_argument("stacks", type=Path, help="output folder of `mapdiag preprocess`")
    parser.add_argument("--classifier", type=Path, help="classifier checkpoint (best.safetensors)")
    parser.add_argument("--descriptor", type=Path, help="descriptor checkpoint")
    parser.add_argument("--index", type=Path, help="index folder of `mapdiag index`")
    parser.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    parser.add_argument("--json", type=Path, help="also write the tables as JSON here")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_config(parser, LocalizeConfig)


def run(args: argparse.Namespace) -> int:
    from diagnosis.localizer.localization import LocalizeConfig, evaluate_localization
    from toolkit.core.config import from_args
    from toolkit.core.errors import ConfigError
    from toolkit.core.io import write_json

    if args.classifier is None and (args.descriptor is None or args.index is None):
        raise ConfigError("give --classifier, or --descriptor with --index (or all three)")
    report = evaluate_localization(
        args.stacks,
        classifier=args.classifier,
        descriptor=args.descriptor,
        index=args.index,
        config=from_args(LocalizeConfig, args),
        device=args.device,
        progress=not args.no_progress,
    )
    print(report.render())
    if args.json:
        write_json(args.json, report.to_dict())
        print(f"tables written to {args.json}")
    return 0
