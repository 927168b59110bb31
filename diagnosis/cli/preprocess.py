"""``mapdiag preprocess DATA``: rasterise every session to an image stack + the place table."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from toolkit.core.config import add_arguments as add_config
    from toolkit.datasets import READERS
    from toolkit.image.preprocess import PreprocessConfig

    parser.add_argument("data", type=Path, help="dataset root (e.g. the output of simulate)")
    parser.add_argument("--out", type=Path, help="stack folder (default DATA/stacks/<preset>)")
    parser.add_argument("--format", choices=sorted(READERS), help="dataset format (detected)")
    parser.add_argument("--sessions", nargs="+", help="sessions to process (default: all)")
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="rebuild everything, even up-to-date stacks or a folder made with other settings",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_config(parser, PreprocessConfig)


def run(args: argparse.Namespace) -> int:
    from toolkit.core.config import from_args
    from toolkit.datasets.scan import SkipReport
    from toolkit.image.preprocess import PreprocessConfig, preprocess

    config = from_args(PreprocessConfig, args)
    result = preprocess(
        args.data,
        args.out,
        config,
        format=args.format,
        sessions=args.sessions,
        overwrite=args.overwrite,
        progress=not args.no_progress,
    )
    bev = result.bev
    assert bev is not None  # preprocess always rasterises BEV images
    print(
        f"stacks in {result.out}  ({bev.size}x{bev.size} px at {bev.resolution_m} m, "
        + (
            f"heights above each scan's terrain on {bev.terrain_cell_m:g} m cells)"
            if bev.terrain_cell_m
            else f"height offset {bev.height_offset_m:.2f} m)"
        )
    )
    print(f"{'session':<14}{'images':>8}{'in places':>11}{'skipped':>9}")
    for name, stack in result.stacks.items():
        placed = int((stack.places >= 0).sum())
        print(f"{name:<14}{len(stack):>8}{placed:>11}{len(stack.meta['skipped']):>9}")
    for name, stack in result.stacks.items():
        skips = SkipReport.from_list(stack.meta["skipped"])
        if skips.total:
            print(f"  {skips.summary(name)}  (all in {stack.path / 'meta.json'})")
    print(
        f"{len(result.places)} places ({result.places.config.cell_m:g} m cells, map session "
        f"{result.map_session})"
    )
    return 0
