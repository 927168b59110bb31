"""Typed errors: every message names the file or value at fault and what is wrong with it."""

from __future__ import annotations

from pathlib import Path


class MapdiagError(Exception):
    """Base class of the errors a user can cause (the CLI prints these as one line)."""


class ConfigError(MapdiagError, ValueError):
    """An unknown option, a bad value or an inconsistent combination of options."""


class DatasetError(MapdiagError, ValueError):
    """A dataset-level problem: missing files, an unknown layout, a pose table that is unusable."""


class ScanError(MapdiagError, ValueError):
    """One scan cannot be used; ``path`` names the file, ``reason`` says why."""

    def __init__(self, path: Path | str, reason: str) -> None:
        self.path = Path(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


class TrainingError(MapdiagError):
    """Training cannot go on: it diverged (a non-finite loss or weights), naming the run folder
    and the epoch."""


class DiskFullError(MapdiagError, OSError):
    """Writing ``path`` failed for lack of room on its disk (or quota); nothing was left behind
    (the temp file is removed)."""

    def __init__(self, path: Path | str, reason: str = "no space left on device") -> None:
        super().__init__(f"{path}: {reason}")
        self.path = Path(path)
        self.filename = str(path)

    def __str__(self) -> str:
        return str(self.args[0])
