"""Dataset readers, registered by format name; all return :class:`toolkit.scan.Session`.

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

from toolkit.datasets import kitti, mulran, nclt, pcd
from toolkit.errors import ConfigError, DatasetError
from toolkit.scan import Session


@dataclass(frozen=True)
class Reader:
    """One registered format: how to open a session and how to list a root's sessions."""

    open: Callable[..., Session]
    list_sessions: Callable[[Path], list[str]]
    doc: str


READERS: dict[str, Reader] = {
    "nclt": Reader(nclt.open_nclt, nclt.list_sessions, "NCLT velodyne_sync + ground_truth CSV"),
    "kitti": Reader(kitti.open_kitti, kitti.list_sessions, "KITTI odometry velodyne/*.bin + poses"),
    "mulran": Reader(
        mulran.open_mulran, mulran.list_sessions, "MulRan Ouster/*.bin + global_pose.csv"
    ),
    "pcd": Reader(pcd.open_pcd, pcd.list_sessions, "folder of .pcd/.ply clouds + a pose file"),
}


def open_session(format: str, root: str | Path, name: str, **options: Any) -> Session:
    """Open session ``name`` of a dataset in ``format`` under ``root``.

    Raises:
        ConfigError: unknown format or an option the reader does not take (valid ones listed).
        DatasetError: the files are missing or unusable (the message names them).
    """
    if format not in READERS:
        raise ConfigError(f"unknown dataset format {format!r}; known formats: {sorted(READERS)}")
    reader = READERS[format]
    params = inspect.signature(reader.open).parameters
    valid = sorted(k for k, p in params.items() if p.kind is p.KEYWORD_ONLY)
    unknown = sorted(set(options) - set(valid))
    if unknown:
        raise ConfigError(f"format {format!r} takes no option(s) {unknown}; valid options: {valid}")
    root = Path(root)
    if not root.exists():
        raise DatasetError(f"{root}: dataset root does not exist")
    return reader.open(root, name, **options)


def list_sessions(format: str, root: str | Path) -> list[str]:
    """Names of the sessions of ``format`` found under ``root``."""
    if format not in READERS:
        raise ConfigError(f"unknown dataset format {format!r}; known formats: {sorted(READERS)}")
    return READERS[format].list_sessions(Path(root))


def detect_format(root: str | Path) -> str:
    """The first registered format that finds at least one session under ``root``."""
    root = Path(root)
    for name, reader in READERS.items():
        try:
            if reader.list_sessions(root):
                return name
        except (OSError, DatasetError):
            continue
    raise DatasetError(f"{root}: no known dataset layout found (formats: {sorted(READERS)})")
