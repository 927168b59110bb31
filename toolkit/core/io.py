"""Atomic file output (temp file in the same folder + ``os.replace``) and small JSON helpers.

Every output of mapdiag goes through here, so an interrupted run never leaves a half-written
file where a complete one is expected. Files get the mode the user's umask gives (``0644``
under umask 022), like any file a program writes: ``tempfile.mkstemp`` would make every output
``0600`` and a report could not be shared from a web folder. A temp file is named
``.<dest>.tmp-<8 hex>[suffix]``; a process killed before its rename leaves one behind, and the
next writer of that folder removes it (:func:`remove_temps`, called by
:mod:`toolkit.core.runfolder` under the folder's lock).

A full disk is named as such: whatever the writer inside :func:`atomic_path` raises for it
(``OSError`` ENOSPC/EDQUOT, numpy's "409600 requested and 99296 written", safetensors' and
faiss' wrapped I/O errors) becomes :class:`~toolkit.core.errors.DiskFullError`
("``<file>: no space left on device``"), with the temp file removed. Arrays written through a
memory map (:func:`open_npy_memmap`) get their disk blocks allocated first: a store into an
unallocated page of a full disk kills the process with SIGBUS ("Bus error"), where the
allocation fails with ENOSPC.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import secrets
import stat
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from toolkit.core.errors import DatasetError, DiskFullError

#: What :func:`atomic_path` names its temp files (the suffix keeps e.g. ``np.save``'s ``.npy``).
TEMP_PATTERN = re.compile(r"^\..+\.tmp-[0-9a-f]{8}(\.[A-Za-z0-9]+)?$")

#: How writers that do not raise a plain ``OSError(ENOSPC)`` say the disk is full: numpy's
#: short write, Rust's io error (safetensors), faiss' ``strerror``.
_FULL_TEXT = re.compile(
    r"no space left on device|os error 28\b|StorageFull|\d+ requested and \d+ written", re.I
)
_QUOTA_TEXT = re.compile(r"disk quota exceeded|os error 122\b|QuotaExceeded", re.I)


def disk_full_reason(exc: BaseException | None) -> str | None:
    """Why ``exc`` (or what caused it) is a write that failed for lack of room -- "no space
    left on device" or "disk quota exceeded" -- or None when it is not."""
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        code = exc.errno if isinstance(exc, OSError) else None
        if code == errno.ENOSPC:
            return "no space left on device"
        if code == errno.EDQUOT:
            return "disk quota exceeded"
        text = str(exc)
        if _QUOTA_TEXT.search(text):
            return "disk quota exceeded"
        if _FULL_TEXT.search(text):
            return "no space left on device"
        exc = exc.__cause__ or exc.__context__
    return None


def _as_disk_full(exc: BaseException, dest: Path) -> BaseException:
    """``exc`` as a :class:`DiskFullError` naming ``dest`` when it is a full disk."""
    if isinstance(exc, DiskFullError):
        return exc
    reason = disk_full_reason(exc)
    return exc if reason is None else DiskFullError(dest, reason)


def _create_temp(dest: Path, suffix: str) -> Path:
    """Create an empty temp file beside ``dest`` with mode ``0666 & ~umask`` (O_EXCL)."""
    for _ in range(100):
        tmp = dest.parent / f".{dest.name}.tmp-{secrets.token_hex(4)}{suffix}"
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            continue
        os.close(fd)
        return tmp
    raise FileExistsError(f"{dest.parent}: cannot create a temp file for {dest.name}")


@contextlib.contextmanager
def atomic_path(dest: str | Path, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path next to ``dest``; on success it is renamed onto ``dest``."""
    dest = Path(dest)
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp_path = _create_temp(dest, suffix)
    except OSError as exc:  # no inode or block left for the folder or the temp file
        found = _as_disk_full(exc, dest)
        if found is exc:
            raise
        raise found from exc
    mode = stat.S_IMODE(tmp_path.stat().st_mode)  # 0666 & ~umask, as the kernel applied it
    try:
        yield tmp_path
        if stat.S_IMODE(tmp_path.stat().st_mode) != mode:  # a writer that made its own file
            os.chmod(tmp_path, mode)  # (safetensors writes 0600)
        os.replace(tmp_path, dest)
    except Exception as exc:  # safetensors/faiss/numpy each say "disk full" their own way
        found = _as_disk_full(exc, dest)
        if found is exc:
            raise
        raise found from exc
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def preallocate(path: str | Path) -> None:
    """Allocate the disk blocks of ``path`` up to its size (ENOSPC raised here, not SIGBUS
    later from a memory map); a no-op where the file system cannot (EOPNOTSUPP)."""
    if not hasattr(os, "posix_fallocate"):
        return
    fd = os.open(path, os.O_RDWR)
    try:
        size = os.fstat(fd).st_size
        if size:
            os.posix_fallocate(fd, 0, size)
    except OSError as exc:
        if exc.errno not in (errno.EOPNOTSUPP, errno.EINVAL, errno.ENOSYS):
            raise
    finally:
        os.close(fd)


def open_npy_memmap(path: str | Path, dtype: Any, shape: tuple[int, ...]) -> np.memmap:
    """A writable ``.npy`` memory map at ``path`` (a temp file of :func:`atomic_path`) with
    every block allocated: on a full disk this raises (:class:`DiskFullError` through
    :func:`atomic_path`) instead of the process dying of "Bus error" mid-write."""
    images = np.lib.format.open_memmap(path, mode="w+", dtype=dtype, shape=shape)
    try:
        preallocate(path)
    except BaseException:
        del images
        raise
    return images


def write_bytes(dest: str | Path, data: bytes) -> Path:
    with atomic_path(dest) as tmp:
        tmp.write_bytes(data)
    return Path(dest)


def write_text(dest: str | Path, text: str) -> Path:
    with atomic_path(dest) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(dest)


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def to_json(data: Any) -> str:
    return json.dumps(data, indent=2, sort_keys=True, default=_json_default, allow_nan=True) + "\n"


def write_json(dest: str | Path, data: Any) -> Path:
    return write_text(dest, to_json(data))


def read_json(path: str | Path) -> Any:
    """A JSON file; :class:`DatasetError` naming it when it is not JSON (truncated, edited)."""
    path = Path(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path}: not a valid JSON file ({exc})") from exc


def write_npy(dest: str | Path, array: np.ndarray) -> Path:
    with atomic_path(dest, suffix=".npy") as tmp:
        np.save(tmp, np.asarray(array), allow_pickle=False)
    return Path(dest)


def read_npy(path: str | Path, mmap: bool = False) -> np.ndarray:
    """Load a ``.npy`` written by :func:`write_npy` (never unpickles); :class:`DatasetError`
    naming it when it is truncated, holds objects or is not a ``.npy`` at all."""
    try:
        return np.load(path, mmap_mode="r" if mmap else None, allow_pickle=False)
    except (ValueError, EOFError) as exc:
        raise DatasetError(f"{path}: not a readable .npy array ({exc})") from exc


def is_temp(path: str | Path) -> bool:
    """Whether ``path`` is named like a temp file of :func:`atomic_path`."""
    return TEMP_PATTERN.match(Path(path).name) is not None


def remove_temps(folder: str | Path) -> list[Path]:
    """Delete the temp files a killed writer left directly in ``folder``; returns them.

    Only safe while no other writer works in ``folder`` (hold its run-folder lock).
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    stale = [p for p in folder.iterdir() if p.is_file() and is_temp(p)]
    for p in stale:
        p.unlink(missing_ok=True)
    return stale
