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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from toolkit.core.config import check_fields, param, to_dict
from toolkit.core.errors import ConfigError
from toolkit.core.geometry import invert, transform_points
from toolkit.core.io import write_json, write_npy
from toolkit.core.runfolder import fingerprint, listing_digest, open_run
from toolkit.datasets import detect_format, list_sessions, open_session
from toolkit.datasets.scan import Session
from toolkit.datasets.writers import WRITERS, write_session
from toolkit.image.stacks import level_points
from toolkit.truth.beams import BeamPattern, beam_pattern, render_object
from toolkit.truth.objects import LibraryConfig, LibraryObject, build_library, ground_height, place

log = logging.getLogger(__name__)

PASTE_KIND = "pasted-changes"
PASTE_FORMAT = "mapdiag-paste/1"
PASTE_FILE = "paste.json"  # the truth's table of contents, in the output root
TRUTH_DIR = "paste"  # per-scan truth: <live>/<k>_ids.npy, <live>/<k>_removed.npy, <map>/<k>_ids.npy


@dataclass(frozen=True)
class PasteConfig:
    seed: int = param(0, "seed of every draw (objects, places, headings)", ">= 0")
    added: int = param(4, "objects pasted into the live session (added changes)", ">= 0")
    removed: int = param(4, "objects pasted into the map session only (removed changes)", ">= 0")
    min_range_m: float = param(
        4.0, "nearest an object is set from the scan it is placed by [m]", "> 0"
    )
    max_range_m: float = param(20.0, "farthest an object is set from that scan [m]", "> 0")
    reach_m: float = param(60.0, "scans within this distance of an object show it [m]", "> 0")
    clearance_m: float = param(0.5, "free ground kept around an object's footprint [m]", ">= 0")
    splat_m: float = param(0.1, "radius each object point covers in the range image [m]", "> 0")
    margin_m: float = param(
        0.1, "a scan return this much nearer than the object hides it [m]", ">= 0"
    )
    min_returns: int = param(
        30, "returns an object shows the scan it is placed by, at least", ">= 1"
    )
    tries: int = param(400, "draws per object before giving up", ">= 1")
    library: LibraryConfig = field(default_factory=LibraryConfig)

    def __post_init__(self) -> None:
        check_fields(self)
        if self.max_range_m <= self.min_range_m:
            raise ConfigError("PasteConfig needs max_range_m > min_range_m")
        if self.added + self.removed < 1:
            raise ConfigError("nothing to paste: added + removed must be at least 1")


@dataclass
class _Scan:
    """A scan being edited: world points, levelled-ground heights, and its pasted ids."""

    points: np.ndarray  # float32 [N, 4] sensor frame (edited in place of the original)
    pose: np.ndarray
    stamp: int
    ids: np.ndarray  # int32 [N]: 0 = the real scan's, k = pasted object k
    removed: list[np.ndarray] = field(default_factory=list)  # live only: [K, 4] x, y, z, id
    pattern: BeamPattern | None = None  # of the real scan, before anything was pasted
    _cache: tuple[np.ndarray, cKDTree] | None = None

    def world(self) -> tuple[np.ndarray, cKDTree]:
        """World points ``[N, 3]`` and a tree of their x, y (rebuilt after an edit)."""
        if self._cache is None:
            w = transform_points(self.pose, self.points[:, :3].astype(np.float64))
            self._cache = (w, cKDTree(w[:, :2]))
        return self._cache

    def edit(self, keep: np.ndarray, new: np.ndarray, oid: int) -> None:
        self.points = np.concatenate([self.points[keep], new]).astype(np.float32)
        self.ids = np.concatenate([self.ids[keep], np.full(len(new), oid, np.int32)])
        self._cache = None


@dataclass(frozen=True)
class Placed:
    """One pasted object: its id, side (added / removed), library source and pose."""

    id: int
    side: str
    source: str
    x_m: float
    y_m: float
    ground_z_m: float
    yaw_rad: float
    size_m: tuple[float, float, float]
    scans: int = 0  # scans it shows in (live scans for added, map scans for removed)
    points: int = 0  # its returns over those scans

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def _free_spot(scan: _Scan, xy: np.ndarray, radius: float, config: PasteConfig) -> float | None:
    """Ground height at world ``xy`` if the scan saw ground there and nothing on it, else None."""
    world, tree = scan.world()
    near = tree.query_ball_point(xy, radius + config.clearance_m)
    if len(near) < 10:  # ground the scan never saw (beyond its reach, or in a shadow)
        return None
    pts = world[near]
    height = pts[:, 2] - ground_height(pts, config.library.ground_cell_m)
    if (height > config.library.min_height_m).any():
        return None
    return float(np.median(pts[:, 2]))


def _draw(
    rng: np.random.Generator,
    side: str,
    target: list[_Scan],
    other: list[_Scan],
    library: Sequence[LibraryObject],
    placed: list[Placed],
    config: PasteConfig,
) -> Placed | None:
    """Draw places until one is free in the target scan and the other session's nearest."""
    other_xy = np.array([s.pose[:2, 3] for s in other])
    for _ in range(config.tries):
        scan = target[int(rng.integers(len(target)))]
        obj = library[int(rng.integers(len(library)))]
        r = rng.uniform(config.min_range_m, config.max_range_m)
        a, yaw = rng.uniform(-np.pi, np.pi), rng.uniform(-np.pi, np.pi)
        xy = scan.pose[:2, 3] + r * np.array([np.cos(a), np.sin(a)])
        if any(np.hypot(p.x_m - xy[0], p.y_m - xy[1]) < obj.radius_m + 3.0 for p in placed):
            continue
        z = _free_spot(scan, xy, obj.radius_m, config)
        nearest = other[int(np.argmin(np.hypot(*(other_xy - xy).T)))]
        if z is None or _free_spot(nearest, xy, obj.radius_m, config) is None:
            continue
        spot = place(obj, float(xy[0]), float(xy[1]), z, yaw)
        local = transform_points(invert(scan.pose), spot[:, :3].astype(np.float64))
        assert scan.pattern is not None
        shown = render_object(scan.points, local, scan.pattern, config.splat_m, config.margin_m)
        if len(shown.points) < config.min_returns:  # hidden behind what the scan sees
            continue
        return Placed(
            len(placed) + 1, side, obj.source, float(xy[0]), float(xy[1]), z, float(yaw), obj.size_m
        )
    return None


def _paste_into(
    scans: list[_Scan], world_obj: np.ndarray, oid: int, config: PasteConfig, as_truth: bool
) -> tuple[int, int]:
    """Render a world object into every scan within reach; ``as_truth`` keeps what it shows
    as removed-change truth instead of editing the scan. Returns (scans, points)."""
    shown = points = 0
    centre = world_obj[:, :2].mean(axis=0)
    intensity = float(np.median(world_obj[:, 3]))
    for scan in scans:
        if np.hypot(*(scan.pose[:2, 3] - centre)) > config.reach_m:
            continue
        local = transform_points(invert(scan.pose), world_obj[:, :3].astype(np.float64))
        assert scan.pattern is not None
        out = render_object(scan.points, local, scan.pattern, config.splat_m, config.margin_m)
        if not len(out.points):
            continue
        shown, points = shown + 1, points + len(out.points)
        new = np.c_[out.points, np.full(len(out.points), intensity, np.float32)]
        if as_truth:
            scan.removed.append(np.c_[out.points, np.full(len(out.points), oid, np.float32)])
            continue
        scan.edit(~out.hidden, new, oid)
    return shown, points


def _load(session: Session, indices: Sequence[int]) -> list[_Scan]:
    out = []
    for i in indices:
        s = session[int(i)]
        ids = np.zeros(len(s.points), np.int32)
        out.append(_Scan(s.points.copy(), s.pose, s.stamp, ids, pattern=beam_pattern(s.points)))
    return out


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
        "input": listing_digest([*src_map.paths, *src_live.paths]),
        "poses": fingerprint([src_map.poses[m_idx].tolist(), src_live.poses[l_idx].tolist()]),
    }
    with open_run(out, PASTE_KIND, key, overwrite=overwrite, reads=[data]) as run:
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
    maps, lives = _load(src_map, m_idx), _load(src_live, l_idx)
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
            p = _draw(rng, side, target, other, library, placed, config)
            if p is None:
                missing[side] += 1
                continue
            obj = place(by_source[p.source], p.x_m, p.y_m, p.ground_z_m, p.yaw_rad)
            shown, points = _paste_into(target, obj, p.id, config, as_truth=False)
            if side == "removed":
                _paste_into(lives, obj, p.id, config, as_truth=True)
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
