"""What ``mapdiag update`` is given, checked against the seasons it claims and fingerprinted.

An update reads three kinds of folder besides its checkpoint: the preprocess output (the
stacks), optionally a detection of the new season (evidence for the diagnosis) and, for the
retrieval localizer, the map's database. Each was made from particular sessions and stacks,
and each says so in its manifest or header; a folder made from another season or other
stacks would be used without a word and give a wrong answer (a detection of another season
points the budget at the wrong places; the new season's own database makes "before" the
new season's accuracy). So :func:`check_detection` and :func:`check_index` refuse a mismatch
by name (the folder, the field, both values), and :func:`stacks_identity`,
:func:`detection_identity` and :func:`index_identity` are the content fingerprints the update
run is keyed by, so that an input rewritten at the same path is never answered from the
result of the old one.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from diagnosis.change.detect import DETECTION_KIND, Detection
from retrieval.index import INDEX_KIND
from toolkit.core.errors import ConfigError
from toolkit.core.io import read_json, to_json
from toolkit.core.runfolder import content_id, read_manifest
from toolkit.image.preprocess import PREPROCESS_KIND, PreprocessResult


def _short(value: Any) -> str:
    """A value for a one-line message (content digests cut to 12 hex digits)."""
    if isinstance(value, str) and len(value) == 64 and all(c in "0123456789abcdef" for c in value):
        return repr(value[:12])
    return repr(value)


def stacks_identity(stacks: PreprocessResult) -> dict[str, Any]:
    """The preprocess folder's content id and the content of every session's stack."""
    return {
        "folder": content_id(stacks.out, PREPROCESS_KIND),
        "stacks": {name: stack.content for name, stack in sorted(stacks.stacks.items())},
    }


def check_detection(
    detection: Detection,
    stacks: PreprocessResult,
    map_session: str,
    new_session: str,
    folder: Path | None = None,
) -> None:
    """Refuse a detection that is not of ``new_session``'s stack in ``stacks`` against the
    map ``map_session`` (its meta, and the map stack its twins came from when recorded)."""
    meta = detection.meta
    where = folder if folder is not None else Path("the detection")
    hint = f"detect it on these stacks (`mapdiag detect {stacks.out} --live {new_session}`)"
    live = meta.get("live_session")
    if live != new_session:
        raise ConfigError(
            f"{where}: a detection of live_session {live!r}, but --new is {new_session!r}; {hint}"
        )
    made_on = meta.get("live_content")
    have = stacks.stacks[new_session].content
    if made_on is not None and made_on != have:
        raise ConfigError(
            f"{where}: made on other stacks: live_content {_short(made_on)} there, "
            f"{_short(have)} in {stacks.stacks[new_session].path}; {hint}"
        )
    recorded_map = meta.get("map_session")
    if recorded_map and recorded_map != map_session:
        raise ConfigError(
            f"{where}: a detection against map_session {recorded_map!r}, but --map is "
            f"{map_session!r}; detect with the map's localizer"
        )
    if folder is not None:
        twin = read_manifest(folder, DETECTION_KIND).get("key", {}).get("map") or {}
        _check_map_stack(folder, "its map twins", twin.get("stack"), stacks, map_session)


def _check_map_stack(
    folder: Path, what: str, there: Any, stacks: PreprocessResult, map_session: str
) -> None:
    have = stacks.stacks[map_session].content
    if isinstance(there, str) and there != have:
        raise ConfigError(
            f"{folder}: {what} came from another {map_session} stack (content "
            f"{_short(there)} there, {_short(have)} in {stacks.stacks[map_session].path})"
        )


def detection_identity(detection: Detection, folder: Path | None = None) -> str:
    """The detection folder's content id; for one in memory, a digest of its arrays and meta."""
    if folder is not None:
        return content_id(folder, DETECTION_KIND)
    digest = hashlib.sha256(to_json({"meta": detection.meta, "mode": detection.mode}).encode())
    for name in Detection.ARRAYS:
        array = np.ascontiguousarray(getattr(detection, name))
        digest.update(f"{name}:{array.dtype}:{array.shape}".encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


def check_index(
    folder: Path,
    stacks: PreprocessResult,
    map_session: str,
    new_session: str,
    descriptor_sha256: str,
    checkpoint: str | Path,
) -> None:
    """Refuse a database that is not the map's: one of another session (or holding the new
    season's images already), of another descriptor, or of another map stack."""
    manifest = read_manifest(folder, INDEX_KIND, "build it with `mapdiag index`")
    header: Mapping[str, Any] = read_json(folder / "header.json")
    sessions = list(header.get("session_names", []))
    hint = "pass the map's own database, or leave --index out to build it"
    if map_session not in sessions:
        raise ConfigError(
            f"{folder}: a database of session_names {sessions}, not of the map session "
            f"{map_session!r} (--map); {hint}"
        )
    if new_session in sessions:
        raise ConfigError(
            f"{folder}: a database that already holds images of the new season "
            f"{new_session!r} (session_names {sessions}); {hint}"
        )
    made_with = (header.get("descriptor") or {}).get("sha256")
    if made_with is not None and made_with != descriptor_sha256:
        raise ConfigError(
            f"{folder}: built with another descriptor (descriptor.sha256 {_short(made_with)} "
            f"there, {_short(descriptor_sha256)} for --checkpoint {checkpoint}); {hint}"
        )
    update = header.get("update")
    there = update.get("map_stack") if isinstance(update, Mapping) else manifest["key"].get("stack")
    _check_map_stack(folder, "its database", there, stacks, map_session)


def index_identity(folder: Path) -> str:
    """The database folder's content id."""
    return content_id(folder, INDEX_KIND)
