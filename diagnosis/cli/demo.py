"""``mapdiag demo``: the synthetic world end to end, written as a report with figures."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from diagnosis.demo_settings import DemoConfig
    from toolkit.core.config import add_arguments as add_config

    parser.add_argument("--out", type=Path, default=Path("runs/demo"), help="run folder")
    parser.add_argument(
        "--quick", action="store_true", help="tiny world, few epochs (about 2 minutes)"
    )
    parser.add_argument(
        "--overwrite", action="store_true", help="replace a demo of other settings in --out"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_config(parser, DemoConfig)


def run(args: argparse.Namespace) -> int:
    import time

    from diagnosis.demo import DemoConfig, demo_config, run_demo
    from diagnosis.report.demo_report import summary_text
    from toolkit.core.config import from_args

    t0 = time.perf_counter()
    config = from_args(DemoConfig, args, base=demo_config("quick" if args.quick else "full"))
    result = run_demo(args.out, config, progress=not args.no_progress, overwrite=args.overwrite)
    print(summary_text(result.metrics))
    print(f"\nreport: {result.report}\nmetrics: {result.out / 'metrics.json'}")
    print(f"wall time {time.perf_counter() - t0:.0f} s")
    return 0
