"""Semi-real change truth on real posed scans: paste real objects (Chamelion's approach,
url-kaist/chamelion ``pseudo_generator/generate_changes.py``; issue 18).

``paste_changes(data, out, ...)`` splits a real session into a *map* and a *live* session (or
takes two sessions), cuts an object library from the real scans (:mod:`toolkit.truth.objects`)
and sets objects down on free, observed ground at world positions drawn from ``seed``:

- *added* objects go into every live scan within ``reach_m``, resampled to that scan's beam
  pattern with their occlusion shadow carved (:func:`toolkit.truth.beams.render_object`);
- *removed* objects go into the map scans only, the same way: the live scans never had them,
  so nothing has to be inpainted. What the map would show of them from a live pose (the same
  rendering against the live scan) is kept as truth.

The result is written in the input's own format (:mod:`toolkit.datasets.writers`) with the
exact truth beside it (``paste/``, read by :mod:`toolkit.truth.pasted`, which is what ``mapdiag
score --truth exact`` uses on such a folder), in a run folder that refuses to hold its input.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from toolkit.core.config import to_dict
from toolkit.core.errors import ConfigError
from toolkit.core.io import write_json, write_npy
from toolkit.core.runfolder import fingerprint, listing_digest, open_run
from toolkit.datasets import detect_format, list_sessions, open_session
from toolkit.datasets.scan import Session
from toolkit.datasets.writers import WRITERS, write_session
from toolkit.image.stacks import level_points
from toolkit.truth.objects import build_library, place
from toolkit.truth.placement import (
    PasteConfig,
    Placed,
    draw_place,
    load_scans,
    paste_into,
)

log = logging.getLogger(__name__)

PASTE_KIND = "pasted-changes"
PASTE_FORMAT = "mapdiag-paste/1"
PASTE_FILE = "paste.json"  # the truth's table of contents, in the output root
TRUTH_DIR = "paste"  # per-scan truth: <live>/<k>_ids.npy, <live>/<k>_removed.npy, <map>/<k>_ids.npy


@dataclass(frozen=True)
class PasteSummary:
    """What :func:`paste_changes` wrote: the sessions, the objects and the skipped draws."""

    out: Path
    format: str
    map_session: str
    live_session: str
    map_scans: int
    live_scans: int
    library: int
    objects: tuple[Placed, ...]
    missing: dict[str, int]

    def format_text(self) -> str:
        lines = [
            f"{self.out} ({self.format}): map session {self.map_session!r} ({self.map_scans} "
            f"scans), live session {self.live_session!r} ({self.live_scans} scans); "
            f"{self.library} objects in the library",
        ]
        for p in self.objects:
            lines.append(
                f"  #{p.id} {p.side:7s} {p.source:24s} at ({p.x_m:.1f}, {p.y_m:.1f}) m, "
                f"{p.size_m[0]:.1f} x {p.size_m[1]:.1f} x {p.size_m[2]:.1f} m, in {p.scans} "
                f"scans ({p.points} returns)"
            )
        for side, n in self.missing.items():
            if n:
                lines.append(f"  {n} {side} object(s) found no free ground (raise --tries?)")
        lines.append(
            "  truth: cells observed by neither session are left out of scoring "
            "(see paste.json 'unobserved')"
        )
        return "\n".join(lines)


def check_indices(label: str, idx: Sequence[int], n: int) -> None:
    """Refuse an empty or out-of-range list of ``label`` scan indices of ``n`` scans."""
    bad = [int(i) for i in idx if not 0 <= int(i) < n]
    if bad:
        raise ConfigError(f"{label} scan(s) {bad} out of range: the session has {n} scans")
    if not len(idx):
        raise ConfigError(f"no {label} scan: give at least one")


def split_scans(
    n: int, map_scans: Sequence[int] | None, live_scans: Sequence[int] | None
) -> tuple[list[int], list[int]]:
    """Map and live scan indices of one session of ``n`` scans: as given, or the even scans
    for the map and the odd ones live. Raises :class:`ConfigError` on overlap or range."""
    m = list(range(0, n, 2)) if map_scans is None else [int(i) for i in map_scans]
    live = list(range(1, n, 2)) if live_scans is None else [int(i) for i in live_scans]
    check_indices("map", m, n)
    check_indices("live", live, n)
    both = sorted(set(m) & set(live))
    if both:
        raise ConfigError(f"scan(s) {both} are both map and live: a scan is one or the other")
    return m, live


def paste_changes(
    data: str | Path,
    out: str | Path,
    *,
    format: str | None = None,
    session: str | None = None,
    live_session: str | None = None,
    map_scans: Sequence[int] | None = None,
    live_scans: Sequence[int] | None = None,
    names: tuple[str, str] = ("map", "live"),
    config: PasteConfig | None = None,
    overwrite: bool = False,
) -> PasteSummary:
    """Paste changes into real session(s) and write them with their truth (module docstring).

    Args:
        data, format: the dataset root and its format (detected when None).
        session: the session to split into map and live scans (default: the only one), or
            the map session when ``live_session`` names a second one.
        map_scans, live_scans: scan indices of the map and live halves (default: even and
            odd scans of one session; all scans of each of two sessions).
        names: the output's map and live session names.
    Raises:
        ConfigError: an unwritable format, an unknown session, bad scan indices, an empty
            object library, an output that holds the input or another run.
    """
    config = config or PasteConfig()
    data, out = Path(data), Path(out)
    fmt = format or detect_format(data)
    if fmt not in WRITERS:
        raise ConfigError(
            f"{data}: format {fmt!r} cannot be written back; paste-changes takes {sorted(WRITERS)}"
        )
    if names[0] == names[1]:
        raise ConfigError(f"the map and live sessions need two names, got {names[0]!r} twice")
    sessions = list_sessions(fmt, data)
    session = session or (sessions[0] if len(sessions) == 1 else None)
    if (
        session is None
        or session not in sessions
        or (live_session and live_session not in sessions)
    ):
        raise ConfigError(f"{data}: choose a session with --session; it has {sessions}")
    src_map = open_session(fmt, data, session)
    src_live = open_session(fmt, data, live_session) if live_session else src_map
    if live_session:
        m_idx = list(range(len(src_map))) if map_scans is None else list(map_scans)
        l_idx = list(range(len(src_live))) if live_scans is None else list(live_scans)
        check_indices("map", m_idx, len(src_map))
        check_indices("live", l_idx, len(src_live))
    else:
        m_idx, l_idx = split_scans(len(src_map), map_scans, live_scans)
    key = {
        "config": to_dict(config),
        "format": fmt,
        "sessions": [session, live_session],
        "map_scans": m_idx,
        "live_scans": l_idx,
        "names": list(names),
    }
    inputs = {  # new scans or poses make the paste stale (rebuilt), not refused
        "scans": listing_digest([*src_map.paths, *src_live.paths]),
        "poses": fingerprint([src_map.poses[m_idx].tolist(), src_live.poses[l_idx].tolist()]),
    }
    with open_run(out, PASTE_KIND, key, inputs=inputs, overwrite=overwrite, reads=[data]) as run:
        if run.done:
            return _summary_from(out)
        run.begin()
        summary = _paste(src_map, src_live, m_idx, l_idx, fmt, out, names, config)
        run.commit([PASTE_FILE])
    return summary


def _paste(
    src_map: Session,
    src_live: Session,
    m_idx: list[int],
    l_idx: list[int],
    fmt: str,
    out: Path,
    names: tuple[str, str],
    config: PasteConfig,
) -> PasteSummary:
    maps, lives = load_scans(src_map, m_idx), load_scans(src_live, l_idx)
    donors = [
        (f"{p.name}", level_points(s.points, s.pose))
        for p, s in [(src_map.paths[i], src_map[i]) for i in range(len(src_map))]
    ]
    library = build_library(donors, config.library)
    if not library:
        raise ConfigError(f"{src_map.root}: no object found above the ground to paste")
    rng = np.random.default_rng(config.seed)
    placed: list[Placed] = []
    missing = {"added": 0, "removed": 0}
    by_source = {o.source: o for o in library}
    for side, n in (("added", config.added), ("removed", config.removed)):
        target, other = (lives, maps) if side == "added" else (maps, lives)
        for _ in range(n):
            p = draw_place(rng, side, target, other, library, placed, config)
            if p is None:
                missing[side] += 1
                continue
            obj = place(by_source[p.source], p.x_m, p.y_m, p.ground_z_m, p.yaw_rad)
            shown, points = paste_into(target, obj, p.id, config, as_truth=False)
            if side == "removed":
                paste_into(lives, obj, p.id, config, as_truth=True)
            placed.append(Placed(**{**p.to_dict(), "scans": shown, "points": points}))
    for name, scans in zip(names, (maps, lives)):
        write_session(
            fmt,
            out,
            name,
            [s.points for s in scans],
            np.stack([s.pose for s in scans]),
            [s.stamp for s in scans],
        )
        for k, s in enumerate(scans):
            write_npy(out / TRUTH_DIR / name / f"{k:06d}_ids.npy", s.ids)
            if name == names[1]:
                removed = np.concatenate(s.removed) if s.removed else np.zeros((0, 4), np.float32)
                write_npy(
                    out / TRUTH_DIR / name / f"{k:06d}_removed.npy", removed.astype(np.float32)
                )
    summary = PasteSummary(
        out, fmt, names[0], names[1], len(maps), len(lives), len(library), tuple(placed), missing
    )
    write_json(out / PASTE_FILE, {
        "format": PASTE_FORMAT,
        "data_format": fmt,
        "map_session": names[0],
        "live_session": names[1],
        "source": {"root": str(src_map.root), "map": [str(src_map.paths[i]) for i in m_idx],
                   "live": [str(src_live.paths[i]) for i in l_idx]},
        "config": to_dict(config),
        "library": len(library),
        "objects": [p.to_dict() for p in placed],
        "missing": missing,
        "unobserved": "cells that neither the live scan nor its map scans observe (the "
        "visibility model of toolkit.truth.cells.seen_cells) are never changed in the truth: "
        "they are left out of scoring",
    })  # fmt: skip
    return summary


def _summary_from(out: Path) -> PasteSummary:
    from toolkit.core.io import read_json

    meta = read_json(out / PASTE_FILE)
    objects = tuple(Placed(**{**o, "size_m": tuple(o["size_m"])}) for o in meta["objects"])
    return PasteSummary(
        out, meta["data_format"], meta["map_session"], meta["live_session"],
        len(meta["source"]["map"]), len(meta["source"]["live"]), meta["library"], objects,
        meta["missing"],
    )  # fmt: skip


__all__ = [
    "PASTE_FILE",
    "PASTE_FORMAT",
    "PasteConfig",
    "PasteSummary",
    "Placed",
    "paste_changes",
    "split_scans",
]
