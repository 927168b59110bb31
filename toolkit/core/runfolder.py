"""Run folders: each written whole or not at all, keyed by what made it, one writer at a time.

Every step that writes a folder of results -- an image stack, a preprocess output, a training
run, a detection, a descriptor index, the demo -- opens it with :func:`open_run`::

    with open_run(folder, "detection", key, overwrite=overwrite) as run:
        if not run.done:
            run.begin()
            ...write the files (each atomically, with toolkit.core.io)...
            run.commit()

and every reader checks it with :func:`read_manifest`. What that gives every kind alike:

* **One writer at a time.** A file lock (``folder/.lock``) serialises concurrent writers.
* **Keyed.** ``key`` holds everything the result depends on: the full configuration and the
  content fingerprints of the inputs (poses and scan lists, checkpoints, other run folders'
  :func:`content_id`). ``manifest.json`` records it.
* **Whole or nothing.** :meth:`Run.begin` writes the manifest marked incomplete (with the key);
  :meth:`Run.commit` writes it complete, listing every file with its size (and sha256 up to
  :data:`HASH_LIMIT` bytes), after everything else. Readers refuse an incomplete folder (its
  writer was killed or is still running) and a *mixed* one (a listed file changed or went
  missing since the commit), by name.
* **Never silently replaced.** A folder holding a result of another key (or another kind) is
  refused with :class:`ConfigError` naming the first field that differs and both values,
  unless ``overwrite``. ``overwrite=True`` removes what the manifest says mapdiag wrote (and
  says what) and starts afresh; ``overwrite="stale"`` (for pipelines whose own folder already
  guards the user's results, e.g. the demo) keeps a result of the same key and replaces any
  other. An interrupted run that wrote nothing but its manifest (a check failed after it
  began) is no result: any configuration may start there.
* **Only its own.** mapdiag deletes or overwrites only what it wrote, known by its manifest;
  a folder holding files without one is refused even with ``overwrite`` (it is the user's),
  and so is an output folder that is, holds or sits inside one of the run's inputs
  (``reads``), before anything is written.
* **No debris.** Temp files a killed writer left (``toolkit.core.io`` names them) are removed when
  the next writer takes the lock.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import shutil
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from toolkit.core.errors import ConfigError, DatasetError
from toolkit.core.io import is_temp, read_json, remove_temps, to_json, write_json

log = logging.getLogger(__name__)

MANIFEST = "manifest.json"
LOCK = ".lock"
#: Files up to this size are content-hashed in the manifest; larger ones (image stacks, big
#: checkpoints) are checked by size, their content being pinned by the key that made them.
HASH_LIMIT = 8 << 20
Overwrite = bool | Literal["stale"]
#: The lists of the open :func:`watch_begun` blocks (each gets every folder that begins).
_WATCHERS: list[list[Path]] = []


def fingerprint(key: Any) -> str:
    """sha256 of the canonical JSON of ``key`` (sorted keys; numpy values as plain numbers)."""
    return hashlib.sha256(to_json(key).encode()).hexdigest()


def file_digest(path: str | Path) -> str:
    """sha256 of a file's content, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with Path(path).open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def listing_digest(paths: Iterable[str | Path], digest: Any = None) -> str:
    """sha256 over a file list: each file's name, size and modification time, in order.

    What identifies a scan list cheaply: a scan rewritten (fixed, replaced) changes its stamp
    even at the same size; hashing every scan's content would read the whole dataset.
    """
    digest = digest or hashlib.sha256()
    for p in paths:
        path = Path(p)
        st = path.stat() if path.exists() else None
        size, mtime = (st.st_size, st.st_mtime_ns) if st else (-1, -1)
        digest.update(f"{path.name}:{size}:{mtime}\n".encode())
    return str(digest.hexdigest())


def key_difference(old: Any, new: Any, prefix: str = "") -> tuple[str, Any, Any] | None:
    """The first field (dotted path) where two JSON-like keys differ, with both values."""
    if isinstance(old, Mapping) and isinstance(new, Mapping):
        for name in sorted(set(old) | set(new), key=str):
            path = f"{prefix}.{name}" if prefix else str(name)
            if name not in old or name not in new:
                return path, old.get(name), new.get(name)
            found = key_difference(old[name], new[name], path)
            if found:
                return found
        return None
    a, b = plain_json(old), plain_json(new)
    return None if a == b else (prefix or "key", a, b)


def plain_json(value: Any) -> Any:
    """``value`` as it reads back from JSON (tuples as lists, numpy values as numbers)."""
    return json.loads(to_json(value))


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def describe_difference(found: tuple[str, Any, Any]) -> str:
    field, old, new = found
    return f"{field} {_short(old)} there, {_short(new)} asked"


def _entries(folder: Path) -> list[Path]:
    """What a folder holds besides the lock and temp files."""
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.name != LOCK and not is_temp(p))


def check_apart(out: str | Path, reads: Iterable[str | Path], flag: str = "the output") -> None:
    """Refuse an output folder that is, holds or sits inside one of the inputs ``reads``.

    Writing there would mix results into a user's data, and replacing them (``--overwrite``)
    would delete it. Checked before anything is created.
    """
    target = Path(out).resolve()
    for read in reads:
        source = Path(read).resolve()
        if target == source:
            how = "is"
        elif source in target.parents:
            how = "is inside"
        elif target in source.parents:
            how = "holds"
        else:
            continue
        raise ConfigError(
            f"{out}: {flag} {how} the input {read}; write the result to a folder of its own"
        )


def _foreign_refusal(folder: Path, kind: str, entries: list[Path]) -> ConfigError:
    shown = ", ".join(p.name for p in entries[:3]) + (", ..." if len(entries) > 3 else "")
    return ConfigError(
        f"{folder}: holds files mapdiag did not write ({shown}; no {MANIFEST}), so it is not "
        f"a {kind} folder of mapdiag's and is left alone (even with --overwrite); write to "
        "a new or empty folder"
    )


def owned_entries(folder: Path, manifest: Mapping[str, Any]) -> list[Path]:
    """What in ``folder`` mapdiag wrote, by its manifest: the top-level entries a complete
    one lists (``entries``, else its files); everything but the lock for an interrupted one
    (its writer began on an empty folder or on one of its own)."""
    present = _entries(folder)
    if "entries" in manifest:
        names = set(manifest["entries"]) | {MANIFEST}
    elif not manifest.get("complete"):
        return present
    else:  # a manifest from before entries were recorded: its files and nested run folders
        names = set(manifest.get("files", ())) | {MANIFEST}
        names |= {p.name for p in present if p.is_dir() and (p / MANIFEST).is_file()}
    return [p for p in present if p.name in names]


def _file_record(path: Path) -> dict[str, Any]:
    size = path.stat().st_size
    record: dict[str, Any] = {"size": size}
    if size <= HASH_LIMIT:
        record["sha256"] = file_digest(path)
    return record


def _mismatch(folder: Path, files: Mapping[str, Any]) -> str | None:
    """Why the files on disk are not the ones ``files`` lists (None when they are)."""
    for name, record in files.items():
        path = folder / name
        if not path.is_file():
            return f"{name} is missing"
        size = path.stat().st_size
        if size != record["size"]:
            return f"{name} is {size} bytes, not the {record['size']} written"
        if "sha256" in record and file_digest(path) != record["sha256"]:
            return f"{name} changed since the folder was written"
    return None


def read_manifest(folder: str | Path, kind: str, hint: str = "") -> dict[str, Any]:
    """The complete manifest of a ``kind`` folder; refuses missing, incomplete or mixed ones.

    ``hint`` ends the error message (e.g. which command writes such a folder).
    """
    folder = Path(folder)
    tail = f" ({hint})" if hint else ""
    path = folder / MANIFEST
    if not path.is_file():
        raise DatasetError(f"{folder}: not a complete {kind} (no {MANIFEST}){tail}")
    manifest = dict(read_json(path))
    if manifest.get("kind") != kind:
        raise DatasetError(f"{folder}: holds a {manifest.get('kind')}, not a {kind}")
    if not manifest.get("complete"):
        raise DatasetError(
            f"{folder}: incomplete {kind}: its writer was interrupted or is still running"
            f"{tail or ' (run the step again)'}"
        )
    why = _mismatch(folder, manifest.get("files", {}))
    if why:
        raise DatasetError(f"{folder}: mixed {kind}: {why}{tail}")
    return manifest


def record_entry(folder: str | Path, name: str) -> None:
    """Add ``name`` (a file or folder mapdiag just wrote into the complete run folder
    ``folder``, e.g. the scores ``score`` adds to a detection) to what its manifest says
    mapdiag owns, so that replacing the folder removes it too. No manifest: nothing to do."""
    from filelock import FileLock

    folder = Path(folder)
    path = folder / MANIFEST
    if not path.is_file():
        return
    with FileLock(str(folder / LOCK), is_singleton=True):
        manifest = dict(read_json(path))
        entries = manifest.get("entries")
        if entries is None or name in entries:
            return  # an older manifest owns its folder's files already
        manifest["entries"] = sorted([*entries, name])
        write_json(path, manifest)


def content_id(folder: str | Path, kind: str) -> str:
    """What identifies a complete folder's content: its key and its files, hashed."""
    return str(read_manifest(folder, kind)["content"])


@dataclass
class Run:
    """An open run folder (see the module docstring); made by :func:`open_run`.

    Attributes:
        previous: the manifest found on opening (None when there was none, or it was
            cleared); ``done``: it is complete, of the same key, and its files are intact.
    """

    folder: Path
    kind: str
    key: dict[str, Any]
    previous: dict[str, Any] | None
    done: bool
    inputs: dict[str, Any] | None = None
    begun: bool = False
    #: Top-level names found beside a committed result that its manifest does not list
    #: (a user's additions): never listed as ours, never removed.
    foreign: set[str] = field(default_factory=set)

    def begin(self) -> None:
        """Mark the folder incomplete (readers refuse it) before changing any file."""
        self._write({"complete": False})
        self.begun = True
        for begun in _WATCHERS:
            begun.append(self.folder)
        self.done = False

    def commit(self, files: Iterable[str] | None = None, **extra: Any) -> dict[str, Any]:
        """Write the complete manifest last: the key, ``extra``, and ``files`` (names relative
        to the folder; default: every file directly in it)."""
        if not self.begun:
            raise RuntimeError(f"{self.folder}: commit() without begin()")
        names = sorted(files) if files is not None else [p.name for p in _entries(self.folder)]
        names = [n for n in names if n != MANIFEST and (self.folder / n).is_file()]
        records = {n: _file_record(self.folder / n) for n in names}
        content = fingerprint({"key": self.key, "inputs": self.inputs, "files": records})
        entries = sorted({p.name for p in _entries(self.folder)} - self.foreign)
        manifest = self._write(
            {"complete": True, "files": records, "entries": entries, "content": content, **extra}
        )
        self.previous, self.done, self.begun = manifest, True, False
        return manifest

    def _write(self, fields: dict[str, Any]) -> dict[str, Any]:
        manifest = {"kind": self.kind, "key": self.key, "fingerprint": fingerprint(self.key)}
        if self.inputs is not None:
            manifest["inputs"] = self.inputs
        manifest.update(fields)
        write_json(self.folder / MANIFEST, manifest)
        return manifest


@contextlib.contextmanager
def watch_begun() -> Iterator[list[Path]]:
    """The folders whose run :meth:`Run.begin` marks while the block runs, in order: what a
    pipeline stage computed afresh (empty: every result it needed was up to date)."""
    begun: list[Path] = []
    _WATCHERS.append(begun)
    try:
        yield begun
    finally:
        del _WATCHERS[next(k for k, w in enumerate(_WATCHERS) if w is begun)]


def _refusal(folder: Path, kind: str, why: str) -> ConfigError:
    return ConfigError(f"{folder}: {why}; pass --overwrite to replace it, or write elsewhere")


def clear(folder: Path, manifest: Mapping[str, Any], kind: str) -> None:
    """Remove what mapdiag wrote in ``folder`` (:func:`owned_entries`), saying what; anything
    else there is left alone."""
    owned = owned_entries(folder, manifest)
    if owned:
        names = ", ".join(p.name for p in owned[:6]) + (", ..." if len(owned) > 6 else "")
        log.warning("%s: replacing the %s there: removing %s", folder, kind, names)
    for entry in owned:
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()


@contextlib.contextmanager
def open_run(
    folder: str | Path,
    kind: str,
    key: Mapping[str, Any],
    *,
    inputs: Mapping[str, Any] | None = None,
    overwrite: Overwrite = False,
    reads: Iterable[str | Path] = (),
) -> Iterator[Run]:
    """Lock ``folder``, check what it holds against ``key`` and yield the :class:`Run`.

    Args:
        kind: what the folder holds ("detection", "training", ...); part of every message.
        key: what the result is made with (JSON-able); another key is refused.
        inputs: fingerprints of what it is made from, where new inputs should simply
            rebuild it (a stack of a session whose poses changed): another value makes the
            result stale (not ``done``), not refused.
        overwrite: False refuses a folder of another key; True replaces a folder of ours
            (never a foreign one); "stale" keeps the same key, replaces another.
        reads: the run's input folders and files; the output may not be, hold or sit
            inside any of them (:func:`check_apart`).
    Raises:
        ConfigError: the folder holds another key or kind, or files mapdiag did not write,
            or it overlaps an input.
    """
    from filelock import FileLock, Timeout

    folder = Path(folder)
    plain: dict[str, Any] = plain_json(dict(key))
    check_apart(folder, reads)
    if not (folder / MANIFEST).is_file():  # refused before a lock file is left in it
        foreign = _entries(folder)
        if foreign:
            raise _foreign_refusal(folder, kind, foreign)
    folder.mkdir(parents=True, exist_ok=True)
    lock = FileLock(str(folder / LOCK), is_singleton=True)
    try:
        lock.acquire(blocking=False)
    except Timeout:
        log.info("%s: waiting for another writer to finish", folder)
        lock.acquire()
    try:
        for stale in remove_temps(folder):
            log.info("removed %s (left by an interrupted writer)", stale)
        run = _inspect(folder, kind, plain, overwrite)
        run.inputs = None if inputs is None else plain_json(dict(inputs))
        if run.done and run.previous is not None and run.previous.get("inputs") != run.inputs:
            run.done = False
        yield run
    finally:
        lock.release()


def _inspect(folder: Path, kind: str, key: dict[str, Any], overwrite: Overwrite) -> Run:
    path = folder / MANIFEST
    previous = dict(read_json(path)) if path.is_file() else None
    if previous is None:
        entries = _entries(folder)
        if entries:  # appeared since the check before the lock
            raise _foreign_refusal(folder, kind, entries)
        return Run(folder, kind, key, None, False)
    if not previous.get("complete") and [p.name for p in _entries(folder)] == [MANIFEST]:
        # Begun, then stopped before writing anything (e.g. a check failed): no result.
        path.unlink()
        return Run(folder, kind, key, None, False)
    foreign = {p.name for p in _entries(folder)} - {p.name for p in owned_entries(folder, previous)}
    if overwrite is True:
        clear(folder, previous, kind)
        return Run(folder, kind, key, None, False, foreign=foreign)
    if previous.get("kind") != kind:
        if overwrite != "stale":
            raise _refusal(folder, kind, f"holds a {previous.get('kind')}, not a {kind}")
        clear(folder, previous, kind)
        return Run(folder, kind, key, None, False, foreign=foreign)
    found = key_difference(previous.get("key"), key)
    if found:
        if overwrite != "stale":
            state = "" if previous.get("complete") else "an interrupted "
            what = f"holds {state or 'a '}{kind} of a different configuration"
            raise _refusal(folder, kind, f"{what} ({describe_difference(found)})")
        log.info("%s: replacing a %s of another key (%s)", folder, kind, found[0])
        clear(folder, previous, kind)
        return Run(folder, kind, key, None, False, foreign=foreign)
    done = bool(previous.get("complete")) and _mismatch(folder, previous.get("files", {})) is None
    return Run(folder, kind, key, previous, done, foreign=foreign)
