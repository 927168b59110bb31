"""``mapdiag multimap STACKS --classifier CKPT --out RUN``: multi-map mutual diagnosis (seed
001, Sec. II): one classifier per session, the same queries to all, the place x map table of
inconsistency and the (place, map) pairs to re-survey. ``--by evidence`` (issue 19) scores
each map by the change evidence of the queries against its own twins, on each place's own
ground, instead of its classifier's answers (``--by pixels``: the raw twin pixels)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from diagnosis.change.multimap import BY, MultiMapConfig
    from diagnosis.evidence.registry import EvidenceConfig
    from toolkit.core.config import add_arguments as add_config
    from toolkit.core.config import number_in

    parser.add_argument("stacks", type=Path, help="output folder of `mapdiag preprocess`")
    parser.add_argument(
        "--classifier", type=Path, required=True,
        help="base classifier checkpoint; the other sessions' are fine-tuned from it",
    )  # fmt: skip
    parser.add_argument(
        "--out", type=Path, required=True,
        help="run folder of its own (fine-tuned classifiers, multimap.json, manifest)",
    )  # fmt: skip
    parser.add_argument("--sessions", nargs="+", help="the maps (default: every session)")
    parser.add_argument(
        "--query", help="query session (default: the map session's held-out traversal)"
    )
    parser.add_argument(
        "--finetune-epochs",
        type=number_in(">= 1"),
        default=2,
        help="epochs of each fine-tuning (default: 2)",
    )
    parser.add_argument(
        "--overwrite", action="store_true",
        help="replace a multimap of other sessions or settings in --out",
    )  # fmt: skip
    parser.add_argument(
        "--by", choices=BY, default="localization",
        help="what each map answers: localization (its classifier's top-1, the seed's), evidence"
        " (the queries' change evidence against its twins, m^2 on each place's ground, through"
        " its classifier; --evidence-* flags) or pixels (the raw twin pixel difference there)"
        " (default: localization)",
    )  # fmt: skip
    parser.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_config(parser, MultiMapConfig)
    add_config(
        parser.add_argument_group("--by evidence: the evidence kind (as detect's --wfm-evidence-*)"),
        EvidenceConfig, prefix="evidence_",
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from diagnosis.change.multimap import MultiMapConfig, multimap_run
    from diagnosis.evidence.registry import EvidenceConfig
    from toolkit.core.config import from_args
    from toolkit.core.errors import ConfigError

    given = sorted(k for k, v in vars(args).items() if k.startswith("evidence_") and v is not None)
    if given and args.by != "evidence":
        flag = "--" + given[0].replace("_", "-")
        raise ConfigError(f"{flag} is read only with --by evidence (got --by {args.by})")
    result = multimap_run(
        args.stacks,
        args.classifier,
        args.out,
        sessions=args.sessions,
        query=args.query,
        finetune_epochs=args.finetune_epochs,
        config=from_args(MultiMapConfig, args),
        by=args.by,
        evidence=from_args(EvidenceConfig, args, prefix="evidence_") if given else None,
        overwrite=args.overwrite,
        device=args.device,
        progress=not args.no_progress,
    )
    print(f"queries: {result.query_set} ({int(result.counts.sum())} images)")
    print(result.render())
    print(f"table written to {args.out / 'multimap.json'}")
    return 0
