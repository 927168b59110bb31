"""``mapdiag train-change STACKS --out RUN [--map-session S] [--preset joint]``: train the change
network of the ``learned`` evidence on one map season alone (issue 19); ``detect
--wfm-evidence-kind learned --wfm-evidence-model RUN/change.safetensors`` then uses it."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from diagnosis.evidence.learn_change import CHANGE_NET_PRESETS, ChangeNetConfig
    from toolkit.core.config import add_arguments as add_config

    parser.add_argument("stacks", type=Path, help="output folder of `mapdiag preprocess`")
    parser.add_argument("--out", type=Path, required=True, help="run folder (change.safetensors)")
    parser.add_argument(
        "--map-session", help="the map season trained on (default: the stacks' map session)"
    )
    parser.add_argument(
        "--classifier", type=Path,
        help="a head network (--backbone head) reads this classifier's feature maps",
    )  # fmt: skip
    parser.add_argument(
        "--overwrite", action="store_true", help="replace a run of other settings in --out"
    )
    parser.add_argument(
        "--preset", choices=sorted(CHANGE_NET_PRESETS), default="features",
        help="settings the flags below start from: features (the contrastive per-cell features) "
        "or joint (one network reads a live image with its map views and their free space)",
    )  # fmt: skip
    add_config(parser, ChangeNetConfig)


def run(args: argparse.Namespace) -> int:
    from diagnosis.evidence.learn_change import ChangeNetConfig, preset_config, train_change_net
    from diagnosis.localizer.maps import load_localizer
    from toolkit.core.config import from_args
    from toolkit.core.errors import ConfigError
    from toolkit.image.preprocess import open_stacks

    config = from_args(ChangeNetConfig, args, base=preset_config(args.preset))
    stacks = open_stacks(args.stacks)
    session = args.map_session or stacks.map_session
    if session not in stacks.stacks:
        raise ConfigError(f"no session {session!r} in {args.stacks} ({list(stacks.stacks)})")
    localizer = None
    if args.classifier is not None:
        localizer, _ = load_localizer("classifier", args.classifier, device="cpu")
    path = train_change_net(
        stacks.stacks[session], config, args.out, localizer=localizer,
        overwrite=True if args.overwrite else False,
    )  # fmt: skip
    print(f"change network of {session}: {path}")
    return 0
