"""``mapdiag info DATA``: formats, sessions, scans, extent, places and skipped scans."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from toolkit.core.config import number_in
    from toolkit.datasets import READERS

    parser.add_argument("data", type=Path, help="dataset root")
    parser.add_argument("--format", choices=sorted(READERS), help="dataset format (detected)")
    parser.add_argument(
        "--cell", type=number_in("> 0", float), default=40.0, help="place cell size [m]"
    )
    parser.add_argument(
        "--min-images", type=number_in(">= 1"), default=20, help="images for a place class"
    )
    parser.add_argument(
        "--check", action="store_true", help="read every scan to find bad ones (slow)"
    )


def run(args: argparse.Namespace) -> int:
    from toolkit.datasets.info import describe

    report = describe(
        args.data,
        format=args.format,
        cell_m=args.cell,
        min_images=args.min_images,
        check=args.check,
    )
    print(report.render())
    return 0
