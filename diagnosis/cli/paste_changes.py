"""``mapdiag paste-changes DATA --out OUT``: semi-real change truth on a real posed session.

Real objects cut from the scans are pasted into the live scans (added changes, their shadow
carved, resampled to the sensor's rings) and into the map scans only (removed changes); the
result is written in DATA's format with the exact truth beside it, so ``mapdiag preprocess
OUT``, ``detect`` and ``score --truth exact`` run on it unchanged
(:func:`toolkit.truth.paste.paste_changes`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from toolkit.core.errors import ConfigError


def scan_list(text: str) -> list[int]:
    """``"0,2,4"``, ``"0:6"`` (Python's half-open range) or ``"0:6:2"`` -> scan indices."""
    out: list[int] = []
    try:
        for part in text.split(","):
            part = part.strip()
            if ":" in part:
                bounds = [int(v) for v in part.split(":")]
                if len(bounds) not in (2, 3):
                    raise ValueError(part)
                out.extend(range(*bounds))
            elif part:
                out.append(int(part))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a scan list (e.g. 0,2,4 or 0:6 or 0:6:2)"
        ) from None
    if not out or min(out) < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: give at least one scan index, each >= 0")
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from toolkit.core.config import add_arguments as add_config
    from toolkit.datasets.writers import WRITERS
    from toolkit.truth.paste import PasteConfig

    parser.add_argument("data", type=Path, help="dataset root with posed scans")
    parser.add_argument(
        "--out", type=Path, required=True, help="folder to write (a new dataset root)"
    )
    parser.add_argument("--format", choices=sorted(WRITERS), help="dataset format (detected)")
    parser.add_argument(
        "--session", help="session split into map and live scans (default: the only one); "
        "with --live-session, the map session",
    )  # fmt: skip
    parser.add_argument("--live-session", help="a second session to use whole as the live one")
    parser.add_argument(
        "--map-scans", type=scan_list, help="scan indices of the map (default: even scans)"
    )
    parser.add_argument(
        "--live-scans", type=scan_list, help="scan indices of the live scans (default: odd scans)"
    )
    parser.add_argument("--map-name", default="map", help="map session name in OUT (default: map)")
    parser.add_argument(
        "--live-name", default="live", help="live session name in OUT (default: live)"
    )
    parser.add_argument(
        "--overwrite", action="store_true", help="replace a paste of other settings"
    )
    add_config(parser, PasteConfig)


def run(args: argparse.Namespace) -> int:
    from toolkit.core.config import from_args
    from toolkit.truth.paste import PasteConfig, paste_changes

    for flag in ("map_name", "live_name"):
        name = getattr(args, flag)
        if not name or "/" in name or name.startswith(".") or name in ("paste", "stacks"):
            raise ConfigError(f"--{flag.replace('_', '-')} {name!r}: not a usable session name")
    config = from_args(PasteConfig, args)
    summary = paste_changes(
        args.data,
        args.out,
        format=args.format,
        session=args.session,
        live_session=args.live_session,
        map_scans=args.map_scans,
        live_scans=args.live_scans,
        names=(args.map_name, args.live_name),
        config=config,
        overwrite=args.overwrite,
    )
    print(summary.format_text())
    print(
        f"next: mapdiag preprocess {args.out} --map-session {args.map_name} "
        "--places-min-images 1, then detect --live "
        f"{args.live_name} and score --truth exact"
    )
    return 0
