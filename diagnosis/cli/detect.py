"""``mapdiag detect STACKS --live SESSION``: change maps of a live session with a localizer."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from diagnosis.change.detect import DetectConfig
    from toolkit.image.preprocess import PreprocessResult

#: The short spellings of ``--dsl-*`` flags: hand-written flag -> the generated one's dest.
ALIASES = {"--strategy": "dsl_strategy", "--budget": "dsl_query_fraction"}


def add_arguments(parser: argparse.ArgumentParser) -> None:

    parser.add_argument("stacks", type=Path, help="output folder of `mapdiag preprocess`")
    parser.add_argument("--live", required=True, help="live session to diagnose")
    parser.add_argument("--localizer", choices=["classifier", "retrieval"], default="classifier")
    parser.add_argument(
        "--checkpoint", type=Path, help="model checkpoint (required but for --method dufomap)"
    )
    parser.add_argument(
        "--map", help="--method dufomap: the map session (default: the checkpoint's map, else "
        "the stacks' map session)",
    )  # fmt: skip
    parser.add_argument("--index", type=Path, help="retrieval: the map's `mapdiag index` folder")
    parser.add_argument("--out", type=Path, required=True, help="detection folder to write")
    parser.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    parser.add_argument(
        "--overwrite", action="store_true", help="replace what --out holds (another detection)"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_method_arguments(parser)


def add_method_arguments(parser: argparse.ArgumentParser) -> None:
    """``--preset``, ``--strategy`` / ``--budget`` and every ``DetectConfig`` flag."""
    from diagnosis.change.detect import DetectConfig
    from toolkit.core.config import add_arguments as add_config
    from toolkit.core.config import number_in

    add_preset_argument(parser)
    parser.add_argument(
        "--strategy", help="the same as --dsl-strategy (selects --method dsl)"
    )  # fmt: skip
    parser.add_argument(
        "--budget", type=number_in("(0, 1]", float), help="the same as --dsl-query-fraction (selects --method dsl)"
    )  # fmt: skip
    group = parser.add_argument_group(
        "detector settings", "--dsl-* flags (and --strategy, --budget) select --method dsl; a "
        "flag the chosen method or evidence kind does not read is refused, naming what reads it",
    )  # fmt: skip
    add_config(group, DetectConfig)


def add_preset_argument(parser: argparse.ArgumentParser) -> None:
    from diagnosis.change.wfm import WFM_PRESETS

    parser.add_argument(
        "--preset", choices=sorted(WFM_PRESETS), default=None,
        help="WFM settings to start from: default (the localizer's features against the map "
        "twins, with what the live sensor saw through), full-visibility (the default with the "
        "twins' own free space and 4 nearby live scans' too: measured best, slower) or paper "
        "(seed 001 literally); --wfm-* flags override it (default: default)",
    )  # fmt: skip


def _resolve_aliases(args: argparse.Namespace) -> dict[str, str]:
    """``--strategy``/``--budget`` into ``--dsl-strategy``/``--dsl-query-fraction``; both spellings
    with different values are refused. Returns generated flag -> the alias the user typed."""
    from diagnosis.change.dsl import strategy_name
    from toolkit.core.errors import ConfigError

    typed = {}
    for flag, dest in ALIASES.items():
        short = getattr(args, flag[2:], None)
        if short is None:
            continue
        long = getattr(args, dest, None)
        same = (lambda v: strategy_name(v)) if dest == "dsl_strategy" else (lambda v: v)
        if long is not None and same(long) != same(short):
            raise ConfigError(
                f"{flag} {short} and --{dest.replace('_', '-')} {long} disagree: {flag} is "
                "the same setting, give one of them"
            )
        setattr(args, dest, short)
        if long is None:
            typed["--" + dest.replace("_", "-")] = flag
    return typed


def config_from_args(args: argparse.Namespace) -> DetectConfig:
    """The detection settings: the ``--preset``'s WFM, then every flag the user gave; a flag
    the chosen method or evidence kind does not read is refused (it would change nothing)."""
    from diagnosis.change import dsl, wfm
    from diagnosis.change.detect import DetectConfig
    from toolkit.core.config import FieldError, from_args, given, replace
    from toolkit.core.errors import ConfigError

    typed = _resolve_aliases(args)
    flags = {path: typed.get(flag, flag) for path, flag in given(DetectConfig, args).items()}
    if args.method is None and any(path.startswith("dsl.") for path in flags):
        args.method = "dsl"  # --dsl-* flags (and --strategy, --budget) select the DSL
    base = replace(DetectConfig(), wfm=wfm.wfm_preset(args.preset or "default"))
    try:
        config = from_args(DetectConfig, args, base=base)
    except FieldError as exc:  # name the spelling the user typed
        if exc.flag in typed:
            raise exc.for_flag(typed[exc.flag]) from None
        raise
    method, other = config.method, "wfm" if config.method == "dsl" else "dsl"
    if method == "dsl" and args.preset is not None:
        raise ConfigError(f"--preset {args.preset} sets the WFM detector: --method dsl reads none")
    unused = {path: f"--method {other}" for path in flags if path.startswith(f"{other}.")}
    if method != "dufomap":
        unused.update({p: "--method dufomap" for p in flags if p.startswith("dufomap.")})
    else:
        return config  # it reads --dufomap-*, --live-* and the --wfm-* windows (region level)
    settings = (
        wfm.unused_settings(config.wfm) if method == "wfm" else dsl.unused_settings(config.dsl)
    )
    unused.update({f"{method}.{path}": reader for path, reader in settings.items()})
    for path, reader in unused.items():
        if path in flags:
            kind = getattr(config, method).evidence.kind
            raise ConfigError(
                f"{flags[path]} does nothing in this detection (--method {method}, "
                f"--{method}-evidence-kind {kind}): it is read by {reader}"
            )
    return config


def run(args: argparse.Namespace) -> int:
    from diagnosis.change.detect import detect
    from diagnosis.localizer.maps import load_localizer
    from toolkit.core.errors import ConfigError
    from toolkit.image.preprocess import open_stacks
    from toolkit.learn.training import init_distributed, resolve_device

    config = config_from_args(args)
    stacks = open_stacks(args.stacks)
    if args.live not in stacks.stacks:
        raise ConfigError(f"no live session {args.live!r} in {args.stacks} ({list(stacks.stacks)})")
    if config.method == "dufomap":
        return _run_dufomap(args, config, stacks)
    if args.checkpoint is None:
        raise ConfigError("--checkpoint is required (the localizer's), but for --method dufomap")
    dist = init_distributed(resolve_device(args.device))
    localizer, map_session = load_localizer(
        args.localizer,
        args.checkpoint,
        index=args.index,
        places_csv=args.stacks / "places.csv",
        device=args.device,
    )
    detection = detect(
        localizer,
        stacks.stacks[args.live],
        config,
        args.out,
        map_session=map_session,
        map_stack=stacks.stacks.get(map_session),
        dist=dist,
        overwrite=args.overwrite,
        progress=not args.no_progress,
    )
    if dist.is_main:
        acc = detection.meta["localizer_accuracy"]
        print(
            f"{config.method}: {len(detection.maps)} change maps of {args.live} (map "
            f"{map_session or '?'}), {args.localizer} top-1 {acc['top1']:.3f} -> {args.out}"
        )
    return 0


def _run_dufomap(args: argparse.Namespace, config: DetectConfig, stacks: PreprocessResult) -> int:
    from diagnosis.change.dufomap_detect import detect_dufomap
    from toolkit.learn.checkpoint import read_header

    recorded = ""  # the classifier's header names its map session
    if args.checkpoint is not None and args.localizer == "classifier":
        recorded = str(read_header(args.checkpoint).get("map_session", ""))
    map_session = args.map or recorded or stacks.map_session
    detection = detect_dufomap(
        stacks, args.live, map_session, args.out, config=config.dufomap, live=config.live,
        wfm=config.wfm, overwrite=args.overwrite, progress=not args.no_progress,
    )  # fmt: skip
    print(
        f"dufomap: {len(detection.maps)} change maps of {args.live} (map {map_session}), "
        f"{detection.meta['seconds_per_image']:.2f} s per image -> {args.out}"
    )
    return 0
