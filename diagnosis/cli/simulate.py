"""``mapdiag simulate OUT``: write the synthetic cross-season world (NCLT layout + exact truth).

Every :class:`toolkit.sim.SimConfig` field is a flag (``--change-rate 0.5``), applied on top
of the ``--size`` preset. Skips the work when ``OUT`` already holds the same world.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from toolkit.core.config import add_arguments as add_config_arguments
from toolkit.core.config import from_args, number_in
from toolkit.sim.config import SIM_PRESETS, SimConfig, sim_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", type=Path, help="dataset root to write (NCLT layout)")
    parser.add_argument(
        "--size", choices=list(SIM_PRESETS), default="small", help="world preset (default: small)"
    )
    parser.add_argument(
        "--seed", type=number_in(">= 0"), default=0, help="random seed, >= 0 (default: 0)"
    )
    parser.add_argument(
        "--overwrite", action="store_true", help="rewrite even if OUT holds a complete world"
    )
    parser.add_argument(
        "--workers",
        type=number_in(">= 1"),
        default=None,
        help="processes for the scans, >= 1 (default: auto)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    group = parser.add_argument_group(
        "world options", "override single fields of the --size preset (defaults shown: small)"
    )
    add_config_arguments(group, SimConfig)


def run(args: argparse.Namespace) -> int:
    from toolkit.sim import simulate

    config = from_args(SimConfig, args, base=sim_config(args.size))
    summary = simulate(
        args.out,
        args.size,
        args.seed,
        config=config,
        progress=not args.no_progress,
        overwrite=args.overwrite,
        workers=args.workers,
    )
    print(summary.format())
    print(f"picture: {args.out / 'sim' / 'world.png'}")
    return 0
