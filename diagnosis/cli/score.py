"""``mapdiag score DETECTION``: AP of change maps against ground truth, with baselines."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from diagnosis.score.scoring import ScoreConfig
    from toolkit.core.config import add_arguments as add_config

    parser.add_argument("detection", type=Path, help="folder written by `mapdiag detect`")
    parser.add_argument("--stacks", type=Path, required=True, help="the preprocess folder")
    parser.add_argument(
        "--truth", choices=["exact", "data"], default="exact",
        help="exact (simulator object ids) or data (registration + height differencing)",
    )  # fmt: skip
    parser.add_argument("--map-session", help="map session (default: the detection's)")
    parser.add_argument("--out", type=Path, help="metrics JSON (default DETECTION/scores.json)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_config(parser, ScoreConfig)


def run(args: argparse.Namespace) -> int:
    from diagnosis.change.detect import Detection
    from diagnosis.score.scoring import (
        ScoreConfig,
        nothing_to_score,
        render_scores,
        score_detection,
        truths_for,
    )
    from toolkit.core.config import from_args, replace
    from toolkit.core.errors import ConfigError
    from toolkit.core.io import write_json
    from toolkit.core.runfolder import record_entry
    from toolkit.image.preprocess import open_stacks

    config = from_args(ScoreConfig, args)
    detection = Detection.load(args.detection)
    stacks = open_stacks(args.stacks)
    map_session = args.map_session or detection.meta.get("map_session")
    if not map_session:
        raise ConfigError("the detection records no map session: pass --map-session")
    live = detection.meta["live_session"]
    if live == map_session:
        raise ConfigError(
            f"{args.detection}: the live session {live} is the map session: nothing changed "
            "between them, so there is no changed cell to score (every AP would be NaN); "
            "score a detection of another season, or pass --map-session <another session>"
        )
    if live in stacks.stacks:
        detection.check_stack(stacks.stacks[live])
    truths = truths_for(
        stacks, map_session, live, detection.image_ids, args.truth, config.truth,
        cache=args.detection, progress=not args.no_progress,
    )  # fmt: skip
    why = nothing_to_score(truths)
    if why:
        raise ConfigError(
            f"{args.detection}: nothing to score against the {args.truth} truth of "
            f"{map_session} -> {live}: {why}, so every AP is undefined (NaN)"
        )
    oracle = (
        truths
        if args.truth == "data"
        else truths_for(
            stacks,
            map_session,
            live,
            detection.image_ids,
            "data",
            replace(config.truth, unchanged_kinds=()),  # the data truth knows no kinds
            cache=args.detection,
            progress=not args.no_progress,
        )
    )
    scores = score_detection(detection, truths, stacks=stacks, oracle_truths=oracle, config=config)
    without = f"-{config.truth.without}" if config.truth.without else ""
    out = args.out or args.detection / f"scores_{args.truth}{without}.json"
    write_json(out, scores)
    record_entry(out.parent, out.name)  # a detection's own scores go when it is replaced
    print(render_scores(f"{map_session} -> {live} ({args.truth} truth)", scores))
    print(f"scores written to {out}")
    return 0
