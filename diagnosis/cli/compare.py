"""``mapdiag compare STACKS --live SESSION --classifier CKPT --descriptor CKPT --out DIR``:
classifier vs retrieval on the same live images (scores side by side, map rank correlation)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from diagnosis.cli.detect import add_method_arguments

    parser.add_argument("stacks", type=Path, help="output folder of `mapdiag preprocess`")
    parser.add_argument("--live", required=True, help="live session to diagnose")
    parser.add_argument(
        "--classifier", type=Path, required=True, help="the map session's classifier checkpoint"
    )
    parser.add_argument("--descriptor", type=Path, required=True, help="descriptor checkpoint")
    parser.add_argument(
        "--index", type=Path, help="the map's `mapdiag index` folder (default: built in OUT/index)"
    )
    parser.add_argument("--out", type=Path, required=True, help="run folder to write")
    parser.add_argument(
        "--overwrite", action="store_true", help="replace a comparison of other settings in --out"
    )
    parser.add_argument(
        "--truth", choices=["exact", "data"], default="exact",
        help="exact (simulator object ids) or data (registration + height differencing)",
    )  # fmt: skip
    parser.add_argument(
        "--peer", action="append", choices=["dufomap"], default=[],
        help="also a detector that asks no localizer, on the same live images: dufomap (both "
        "sessions' raw scans and poses; its default setting)",
    )  # fmt: skip
    parser.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_method_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from diagnosis.change.compare import compare_localizers
    from diagnosis.cli.detect import config_from_args

    result = compare_localizers(
        args.stacks,
        args.live,
        args.out,
        classifier=args.classifier,
        descriptor=args.descriptor,
        index=args.index,
        detect_config=config_from_args(args),
        truth=args.truth,
        peers=tuple(dict.fromkeys(args.peer)),
        overwrite=args.overwrite,
        device=args.device,
        progress=not args.no_progress,
    )
    print(result.render())
    print(f"comparison written to {args.out / 'comparison.json'}")
    return 0
