"""``mapdiag update STACKS --map S --new S``: re-survey the places the diagnosis flags."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from diagnosis.update.classifier import ClassifierUpdateConfig
    from diagnosis.update.retrieval import IndexUpdateConfig
    from diagnosis.update.selection import SelectConfig
    from toolkit.core.config import add_arguments as add_config
    from toolkit.core.config import number_in

    parser.add_argument("stacks", type=Path, help="output folder of `mapdiag preprocess`")
    parser.add_argument("--map", required=True, help="the map session to update")
    parser.add_argument("--new", required=True, help="the new season (driven at least twice)")
    parser.add_argument("--localizer", choices=["classifier", "retrieval"], default="classifier")
    parser.add_argument(
        "--checkpoint", type=Path, required=True,
        help="classifier: the base or the map's classifier; retrieval: the descriptor",
    )  # fmt: skip
    parser.add_argument(
        "--index", type=Path,
        help="retrieval: the map session's database, made with --checkpoint (default: built)",
    )  # fmt: skip
    parser.add_argument(
        "--other-classifier", type=Path, action="append", default=[],
        help="a classifier of another map (repeat): multi-map evidence for the diagnosis",
    )  # fmt: skip
    parser.add_argument(
        "--detection", type=Path,
        help="`mapdiag detect` folder of the new season on these stacks (evidence)",
    )  # fmt: skip
    parser.add_argument("--out", type=Path, required=True, help="run folder to write")
    parser.add_argument(
        "--eval-traversals", type=number_in(">= 1"), help="last traversals held out (default 1)"
    )
    parser.add_argument("--overwrite", action="store_true", help="replace another run in --out")
    parser.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_config(parser, SelectConfig)
    add_config(
        parser.add_argument_group("classifier update"), ClassifierUpdateConfig, prefix="classifier_"
    )
    add_config(parser.add_argument_group("database update"), IndexUpdateConfig, prefix="database_")


def run(args: argparse.Namespace) -> int:
    from diagnosis.localizer.classifier import ClassifierLocalizer
    from diagnosis.update.classifier import ClassifierUpdateConfig
    from diagnosis.update.pipeline import UpdateConfig, update_map
    from diagnosis.update.retrieval import IndexUpdateConfig
    from diagnosis.update.selection import SelectConfig
    from toolkit.core.config import from_args, replace
    from toolkit.learn.checkpoint import read_header

    config = UpdateConfig(
        selection=from_args(SelectConfig, args),
        classifier=from_args(ClassifierUpdateConfig, args, prefix="classifier_"),
        database=from_args(IndexUpdateConfig, args, prefix="database_"),
    )
    if args.eval_traversals is not None:
        config = replace(config, eval_traversals=args.eval_traversals)
    others = {}
    for path in args.other_classifier:
        others[str(read_header(path).get("map_session") or path)] = ClassifierLocalizer.load(
            path, args.device
        )
    result = update_map(
        args.stacks,
        args.out,
        localizer=args.localizer,
        checkpoint=args.checkpoint,
        map_session=args.map,
        new_session=args.new,
        config=config,
        index=args.index,
        others=others,
        detection=args.detection,
        overwrite=args.overwrite,
        device=args.device,
        progress=not args.no_progress,
    )
    print(result.render())
    return 0
