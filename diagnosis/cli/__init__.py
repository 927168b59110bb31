"""The one console script, ``mapdiag``, with one subcommand per pipeline step.

Each command lives in its own module exposing ``add_arguments(parser)`` and ``run(args) -> int``;
a command body parses, calls the library function that notebooks call too, and renders the
result. Only the chosen command's module is imported, so ``mapdiag --help`` stays fast.
A user error (a bad flag, :class:`toolkit.core.errors.MapdiagError`, a file the system refuses) is
one line on stderr and exit status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence
from typing import NoReturn

#: subcommand -> (module, one-line help). CLI choices come from this dict.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("diagnosis.cli.demo", "the synthetic world end to end, with a report"),
    "simulate": ("diagnosis.cli.simulate", "write the synthetic cross-season world (NCLT layout)"),
    "preprocess": ("diagnosis.cli.preprocess", "turn sessions into on-disk BEV image stacks"),
    "info": ("diagnosis.cli.info", "describe a dataset: sessions, scans, extent, places"),
    "localize": ("diagnosis.cli.localize", "place accuracy and recall@N of the localizers"),
    "train-classifier": ("diagnosis.cli.train_classifier", "train the place classifier localizer"),
    "train-descriptor": ("diagnosis.cli.train_descriptor", "train the retrieval descriptor"),
    "index": ("diagnosis.cli.index", "build the retrieval database of a trained descriptor"),
    "train-change": (
        "diagnosis.cli.train_change",
        "train the learned change evidence's network on a map season alone",
    ),
    "detect": ("diagnosis.cli.detect", "change maps of a live session (WFM or DSL)"),
    "score": ("diagnosis.cli.score", "score change maps against ground truth"),
    "compare": ("diagnosis.cli.compare", "classifier vs retrieval on the same live images"),
    "multimap": ("diagnosis.cli.multimap", "multi-map mutual diagnosis: which map fails where"),
    "update": ("diagnosis.cli.update", "re-survey the places the diagnosis flags, update the map"),
    "paste-changes": (
        "diagnosis.cli.paste_changes",
        "paste real objects into real posed scans: change truth on real data",
    ),
}


class _Parser(argparse.ArgumentParser):
    """argparse whose usage errors are one line naming the flag and value (no usage block)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="mapdiag",
        description="Find where a LiDAR map has changed and where a localizer fails.",
    )
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    parser.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_text) in COMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def _command_parser(name: str) -> argparse.ArgumentParser:
    module = importlib.import_module(COMMANDS[name][0])
    parser = _Parser(prog=f"mapdiag {name}", description=COMMANDS[name][1])
    module.add_arguments(parser)
    return parser


def version() -> str:
    """The installed distribution's version (importlib.metadata), or the source tree's."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("mapdiag")
    except PackageNotFoundError:  # a source tree that was never installed
        return "unknown (not installed: pip install -e .)"


def _configure_logging(verbose: bool, quiet: bool) -> None:
    level = logging.DEBUG if verbose else logging.WARNING if quiet else logging.INFO
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")


def main(argv: Sequence[str] | None = None) -> int:
    from toolkit.core.errors import MapdiagError

    argv = list(sys.argv[1:] if argv is None else argv)
    top = _parser()
    # Split "mapdiag [global flags] COMMAND [command flags]".
    globals_, rest = [], argv
    while rest and rest[0].startswith("-") and rest[0] not in ("-h", "--help"):
        globals_.append(rest[0])
        rest = rest[1:]
    if "--version" in globals_ and not rest:
        print(f"mapdiag {version()}")
        return 0
    if not rest or rest[0] in ("-h", "--help"):
        top.print_help()
        return 0 if rest else 2
    name = rest[0]
    if name not in COMMANDS:
        top.error(f"unknown command {name!r}; choose from {', '.join(COMMANDS)}")
    flags = top.parse_args([*globals_, name])
    if flags.version:
        print(f"mapdiag {version()}")
        return 0
    _configure_logging(flags.verbose, flags.quiet)
    parser = _command_parser(name)
    args = parser.parse_args(rest[1:])
    module = importlib.import_module(COMMANDS[name][0])
    try:
        return int(module.run(args) or 0)
    except MapdiagError as exc:
        return _fail(name, "error", str(exc), 2)
    except FileNotFoundError as exc:
        return _fail(name, "error", f"{exc.filename or exc}: file not found", 2)
    except OSError as exc:  # permissions, a folder where a file belongs, a full disk, ...
        where = f"{exc.filename}: " if exc.filename else ""
        return _fail(name, "error", f"{where}{exc.strerror or exc}", 2)
    except KeyboardInterrupt:
        return _fail(name, "interrupted", "", 130)
    except Exception as exc:  # a bug, not a user error: still one line; -v shows the traceback
        if _interrupted(exc):  # Ctrl-C inside a library (open3d's import) surfaces as its error
            return _fail(name, "interrupted", "", 130)
        if flags.verbose:
            raise
        text = f"{type(exc).__name__}: {exc} (a bug: rerun with -v and report the traceback)"
        return _fail(name, "internal error", text, 1)


def _interrupted(exc: BaseException) -> bool:
    """Whether a KeyboardInterrupt is among the causes of ``exc``."""
    seen: BaseException | None = exc
    while seen is not None:
        if isinstance(seen, KeyboardInterrupt):
            return True
        seen = seen.__cause__ or seen.__context__
    return False


def _fail(name: str, kind: str, text: str, status: int) -> int:
    """One line on stderr (a message spanning lines is joined), and the exit status."""
    line = " ".join(text.split())
    print(f"mapdiag {name}: {kind}{': ' + line if line else ''}", file=sys.stderr)
    return status


if __name__ == "__main__":
    raise SystemExit(main())
