"""Dataset readers, registered by format name; all return :class:`toolkit.datasets.scan.Session`.

``open_session(format, root, name, **options)`` is the one entry point. Each reader is a pair
(open function, session lister) in :data:`READERS`; CLI choices and conformance tests come from
that dict, so a new format is one entry here.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from toolkit.core.errors import ConfigError, DatasetError
from toolkit.datasets import kitti, mulran, nclt, pcd
from toolkit.datasets.scan import Session
from toolkit.datasets.simstate import check_simulation_finished, simulation_state

__all__ = [
    "READERS",
    "Reader",
    "check_simulation_finished",
    "detect_format",
    "list_sessions",
    "open_session",
    "simulation_state",
]


@dataclass(frozen=True)
class Reader:
    """One registered format: how to open a session, how to list a root's sessions, and the
    layout it expects (quoted when a root holds none)."""

    open: Callable[..., Session]
    list_sessions: Callable[[Path], list[str]]
    doc: str
    layout: str


READERS: dict[str, Reader] = {
    "nclt": Reader(
        nclt.open_nclt,
        nclt.list_sessions,
        "NCLT velodyne_sync + ground_truth CSV",
        "<root>/<date>/velodyne_sync/<utime>.bin and <root>/ground_truth/groundtruth_<date>.csv",
    ),
    "kitti": Reader(
        kitti.open_kitti,
        kitti.list_sessions,
        "KITTI odometry velodyne/*.bin + poses",
        "<root>/sequences/<name>/velodyne/NNNNNN.bin or <root>/<name>/velodyne/NNNNNN.bin",
    ),
    "mulran": Reader(
        mulran.open_mulran,
        mulran.list_sessions,
        "MulRan Ouster/*.bin + global_pose.csv",
        "<root>/<name>/sensor_data/Ouster/<ns>.bin and <root>/<name>/global_pose.csv",
    ),
    "pcd": Reader(
        pcd.open_pcd,
        pcd.list_sessions,
        "folder of .pcd/.ply clouds + a pose file",
        "<root>/<name>/*.pcd or *.ply and a pose file",
    ),
}


def _check_root(root: Path) -> None:
    if not root.exists():
        raise DatasetError(f"{root}: does not exist")
    if not root.is_dir():
        raise DatasetError(f"{root}: not a folder (a dataset root is a folder of sessions)")
    check_simulation_finished(root)  # a world whose simulator was killed is not a dataset


def _check_format(format: str) -> Reader:
    if format not in READERS:
        raise ConfigError(f"unknown dataset format {format!r}; known formats: {sorted(READERS)}")
    return READERS[format]


def open_session(format: str, root: str | Path, name: str, **options: Any) -> Session:
    """Open session ``name`` of a dataset in ``format`` under ``root``.

    Raises:
        ConfigError: unknown format or an option the reader does not take (valid ones listed).
        DatasetError: the files are missing or unusable (the message names them), or ``root``
            is a simulated world whose simulation was interrupted.
    """
    reader = _check_format(format)
    params = inspect.signature(reader.open).parameters
    valid = sorted(k for k, p in params.items() if p.kind is p.KEYWORD_ONLY)
    unknown = sorted(set(options) - set(valid))
    if unknown:
        raise ConfigError(f"format {format!r} takes no option(s) {unknown}; valid options: {valid}")
    root = Path(root)
    _check_root(root)
    return reader.open(root, name, **options)


def list_sessions(format: str, root: str | Path) -> list[str]:
    """Names of the sessions of ``format`` found under ``root`` (at least one).

    Raises:
        DatasetError: ``root`` does not exist or holds no session of this layout (the message
            quotes the layout expected and names the format the folder looks like, if any).
    """
    reader = _check_format(format)
    root = Path(root)
    _check_root(root)
    found = reader.list_sessions(root)
    if not found:
        other = _first_format(root)
        hint = f"; it looks like format {other!r}" if other else ""
        raise DatasetError(f"{root}: no {format} session found (expected {reader.layout}){hint}")
    return found


def _first_format(root: Path) -> str | None:
    for name, reader in READERS.items():
        try:
            if reader.list_sessions(root):
                return name
        except (OSError, DatasetError):
            continue
    return None


def detect_format(root: str | Path) -> str:
    """The first registered format that finds at least one session under ``root``.

    Raises:
        DatasetError: ``root`` does not exist, or matches no registered layout.
    """
    root = Path(root)
    _check_root(root)
    found = _first_format(root)
    if found is None:
        raise DatasetError(f"{root}: no known dataset layout found (formats: {sorted(READERS)})")
    return found
