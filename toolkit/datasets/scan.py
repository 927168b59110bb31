"""The one scan type and the one session type that every reader returns.

A :class:`Session` is one traversal log (an NCLT date, a KITTI sequence, a simulated season):
scan stamps and poses are known up front (``session.poses`` never reads a cloud), clouds are
loaded lazily by ``session[i]``. Iterating a session skips a bad scan with a logged warning and
records it in ``session.skipped`` (``strict=True`` raises instead), so one corrupt file in a long
log costs that file only.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from toolkit.core.errors import DatasetError, ScanError
from toolkit.core.geometry import transform_points, yaw_of

log = logging.getLogger(__name__)

#: Loads the raw cloud of one file as float32 ``[N, 4]`` in the z-up sensor frame.
PointLoader = Callable[[Path], np.ndarray]
#: Loads per-point object ids (simulator truth) for one file, or returns None.
LabelLoader = Callable[[Path], "np.ndarray | None"]
#: Largest ``|x|``, ``|y|``, ``|z|`` of a pose (metres) any reader accepts: 10,000 km holds
#: every UTM coordinate (northings < 10,000 km, as MulRan's global frame uses) and every
#: earth-centred one (< 6,400 km); a pose further out is a unit or parsing error (a pose of
#: 1e9 m used to be accepted and garbled ``mapdiag info``).
MAX_POSITION_M = 1e7


def far_positions(positions: np.ndarray) -> np.ndarray:
    """Indices of the rows of ``positions`` (``[K, 3]`` metres) beyond :data:`MAX_POSITION_M`
    (NaN rows are not among them: readers treat those as missing poses)."""
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    with np.errstate(invalid="ignore"):
        return np.flatnonzero((np.abs(positions) > MAX_POSITION_M).any(axis=1))


def position_error(
    positions: np.ndarray, far: np.ndarray, where: Sequence[object] | np.ndarray, label: str = "row"
) -> str:
    """What is wrong with the far rows ``far`` of ``positions``: ``where[k]`` names row ``k``
    (a line number, a file) after ``label``; the first one is quoted, the count given."""
    k = int(far[0])
    x, y, z = (float(v) for v in np.asarray(positions, dtype=np.float64).reshape(-1, 3)[k])
    more = f" (and {len(far) - 1} more)" if len(far) > 1 else ""
    return (
        f"{label} {where[k]}{more}: pose position x, y, z = {x:.6g}, {y:.6g}, {z:.6g} m is "
        f"beyond {MAX_POSITION_M:.0e} m (10,000 km) of the origin: not a pose in metres"
    )


@dataclass(frozen=True, eq=False)
class Scan:
    """One LiDAR scan.

    Attributes:
        points: float32 ``[N, 4]`` (x, y, z, intensity), metres, sensor frame (x forward,
            y left, z up, right-handed).
        pose: float64 ``[4, 4]`` ``T_world_sensor``.
        stamp: acquisition time, integer microseconds.
        session: name of the session the scan belongs to.
        labels: int64 ``[N]`` id of the object each point hit (simulated data), else None.
        path: the file it was read from, if any.
    """

    points: np.ndarray
    pose: np.ndarray
    stamp: int
    session: str
    labels: np.ndarray | None = None
    path: Path | None = None

    @property
    def xyz(self) -> np.ndarray:
        """``[N, 3]`` view of the coordinates."""
        return self.points[:, :3]

    def world_xyz(self) -> np.ndarray:
        """``[N, 3]`` float64 points in the world frame."""
        return transform_points(self.pose, self.points[:, :3].astype(np.float64))


def validate_points(points: np.ndarray, path: Path | str) -> np.ndarray:
    """Check a loaded cloud and return it as float32 ``[N, 4]``; raise :class:`ScanError` if bad.

    ``[N, 3]`` clouds get a zero intensity column.
    """
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] not in (3, 4):
        raise ScanError(path, f"expected an [N, 3] or [N, 4] point array, got shape {points.shape}")
    if points.shape[0] == 0:
        raise ScanError(path, "empty scan (0 points)")
    if points.shape[1] == 3:
        points = np.concatenate([points, np.zeros((len(points), 1), points.dtype)], axis=1)
    points = points.astype(np.float32, copy=False)
    finite = np.isfinite(points)
    if not finite.all():
        bad = int((~finite.all(axis=1)).sum())
        raise ScanError(path, f"{bad} of {len(points)} points have NaN or infinite values")
    return points


@dataclass(frozen=True)
class Skipped:
    """A scan left out of a session, and why."""

    path: Path
    reason: str


def split_traversals(stamps_us: np.ndarray, gap_s: float) -> np.ndarray:
    """Traversal index per scan: a new traversal starts after a time gap above ``gap_s``."""
    stamps_us = np.asarray(stamps_us, dtype=np.int64)
    if len(stamps_us) == 0:
        return np.zeros(0, dtype=np.int64)
    gaps = np.diff(stamps_us) > gap_s * 1e6
    return np.concatenate([[0], np.cumsum(gaps)]).astype(np.int64)


class Session:
    """An ordered, lazily loaded sequence of scans with their poses.

    Args:
        name: session name (e.g. ``"2012-01-22"``, ``"09"``).
        format: the reader's format name.
        paths: one file per scan.
        stamps: int64 ``[S]`` microseconds.
        poses: float64 ``[S, 4, 4]`` ``T_world_sensor``.
        load: reads one file into float32 ``[N, 4]`` (sensor frame).
        load_labels: optional per-point object ids (simulator truth).
        strict: raise on a bad scan while iterating instead of skipping it.
        skipped: scans already left out while opening (e.g. no pose for their stamp).
        traversal_gap_s: a time gap longer than this starts a new traversal.
        root: the dataset root it was opened from.
    """

    def __init__(
        self,
        name: str,
        format: str,
        paths: Sequence[Path],
        stamps: np.ndarray,
        poses: np.ndarray,
        load: PointLoader,
        *,
        load_labels: LabelLoader | None = None,
        strict: bool = False,
        skipped: Sequence[Skipped] = (),
        traversal_gap_s: float = 300.0,
        root: Path | None = None,
    ) -> None:
        stamps = np.asarray(stamps, dtype=np.int64)
        poses = np.asarray(poses, dtype=np.float64)
        if not (len(paths) == len(stamps) == len(poses)):
            raise ValueError(
                f"session {name}: {len(paths)} paths, {len(stamps)} stamps, {len(poses)} poses"
            )
        if poses.shape[1:] != (4, 4):
            raise ValueError(f"session {name}: poses must be [S, 4, 4], got {poses.shape}")
        check_poses(name, paths, poses)
        self.name = name
        self.format = format
        self.root = root
        self.paths = [Path(p) for p in paths]
        self.stamps = stamps
        self.poses = poses
        self.traversals = split_traversals(stamps, traversal_gap_s)
        self.strict = strict
        self.skipped: list[Skipped] = list(skipped)
        self._load = load
        self._load_labels = load_labels

    def __len__(self) -> int:
        return len(self.paths)

    def __repr__(self) -> str:
        return (
            f"Session({self.format}:{self.name}, {len(self)} scans, "
            f"{int(self.traversals.max(initial=-1)) + 1} traversal(s), {len(self.skipped)} skipped)"
        )

    @property
    def positions(self) -> np.ndarray:
        """``[S, 3]`` sensor positions in the world frame."""
        return self.poses[:, :3, 3]

    @property
    def yaws(self) -> np.ndarray:
        """``[S]`` sensor headings (radians)."""
        return yaw_of(self.poses)

    def __getitem__(self, index: int) -> Scan:
        return self.read(index)

    def read(self, index: int, labels: bool = True) -> Scan:
        """Scan ``index``; ``labels=False`` leaves its per-point object ids unread (``None``):
        a second file per scan that only truth needs, not images or registration."""
        if not -len(self) <= index < len(self):
            raise IndexError(f"scan {index} out of range for {self!r}")
        index = index % len(self)
        path = self.paths[index]
        try:
            points = validate_points(self._load(path), path)
        except ScanError:
            raise
        except (OSError, ValueError) as exc:
            raise ScanError(path, str(exc)) from exc
        ids = self._load_labels(path) if labels and self._load_labels is not None else None
        if ids is not None and len(ids) != len(points):
            raise ScanError(path, f"{len(ids)} object ids for {len(points)} points")
        return Scan(
            points=points,
            pose=self.poses[index],
            stamp=int(self.stamps[index]),
            session=self.name,
            labels=ids,
            path=path,
        )

    def iter_indexed(self, labels: bool = True) -> Iterator[tuple[int, Scan]]:
        """``(index, scan)`` for every readable scan (object ids read unless ``labels`` is
        False); bad scans are logged and skipped."""
        for i in range(len(self)):
            try:
                scan = self.read(i, labels)
            except ScanError as exc:
                if self.strict:
                    raise
                log.warning("skipping %s", exc)
                self.skipped.append(Skipped(exc.path, exc.reason))
                continue
            yield i, scan

    def __iter__(self) -> Iterator[Scan]:
        for _, scan in self.iter_indexed():
            yield scan

    def subset(self, indices: Sequence[int] | np.ndarray) -> Session:
        """A session holding only the scans at ``indices`` (in that order)."""
        idx = np.asarray(indices, dtype=np.int64)
        sub = Session(
            self.name,
            self.format,
            [self.paths[i] for i in idx],
            self.stamps[idx],
            self.poses[idx],
            self._load,
            load_labels=self._load_labels,
            strict=self.strict,
            root=self.root,
        )
        sub.traversals = self.traversals[idx]
        return sub


def check_poses(name: str, paths: Sequence[Path], poses: np.ndarray) -> None:
    """Refuse a session pose that is not finite or is beyond :data:`MAX_POSITION_M`.

    Readers leave out scans without a pose and check positions where they read them (naming
    the line); this is the last guard, for every reader alike, naming the scan.
    """
    finite = np.isfinite(poses).all(axis=(1, 2))
    if not finite.all():
        k = int(np.flatnonzero(~finite)[0])
        raise DatasetError(
            f"session {name}: the pose of scan {paths[k]} has NaN or infinite values"
        )
    far = far_positions(poses[:, :3, 3])
    if len(far):
        why = position_error(poses[:, :3, 3], far, [str(p) for p in paths], "scan")
        raise DatasetError(f"session {name}: {why}")


def leave_out(
    files: Sequence[Path], reasons: Sequence[str | None], strict: bool, session: str = ""
) -> tuple[np.ndarray, list[Skipped]]:
    """Indices of the files with no reason against them, and a :class:`Skipped` per other file.

    Why: a scan without a pose (or stamp) is left out when the session opens, logged by name
    and listed in ``session.skipped``; ``strict=True`` raises :class:`ScanError` naming it.
    """
    skipped = []
    for f, reason in zip(files, reasons):
        if reason is not None:
            if strict:
                raise ScanError(f, reason)
            skipped.append(Skipped(Path(f), reason))
    if skipped:
        log.warning("%s", SkipReport(skipped).summary(session))
    keep = np.asarray([i for i, r in enumerate(reasons) if r is None], dtype=np.int64)
    return keep, skipped


@dataclass
class SkipReport:
    """The scans left out of a session, file by file with the reason: the one account of
    skips that ``mapdiag info``, the logs and a stack's ``meta.json`` share."""

    entries: list[Skipped] = field(default_factory=list)

    @classmethod
    def of(cls, session: Session) -> SkipReport:
        """Every scan ``session`` left out so far (at opening and while reading), once each."""
        seen: dict[Path, Skipped] = {}
        for s in session.skipped:
            seen.setdefault(s.path, s)
        return cls(list(seen.values()))

    @classmethod
    def from_list(cls, rows: Sequence[dict[str, str]]) -> SkipReport:
        """The inverse of :meth:`to_list` (e.g. a stack's ``meta.json`` ``skipped``)."""
        return cls([Skipped(Path(r["path"]), r["reason"]) for r in rows])

    @property
    def total(self) -> int:
        return len(self.entries)

    @property
    def reasons(self) -> dict[str, int]:
        """Count per reason."""
        out: dict[str, int] = {}
        for s in self.entries:
            out[s.reason] = out.get(s.reason, 0) + 1
        return out

    def to_list(self) -> list[dict[str, str]]:
        return [{"path": str(s.path), "reason": s.reason} for s in self.entries]

    def summary(self, session: str = "", limit: int = 10) -> str:
        """One log line: the count and the files (the first ``limit``) with their reasons."""
        head = f"{session}: " if session else ""
        by_reason: dict[str, list[str]] = {}
        for s in self.entries:
            by_reason.setdefault(s.reason, []).append(s.path.name)
        parts = []
        for reason, names in by_reason.items():
            shown = ", ".join(names[:limit])
            more = f" and {len(names) - limit} more" if len(names) > limit else ""
            parts.append(f"{shown}{more} ({reason})")
        return f"{head}{self.total} scan(s) left out: " + "; ".join(parts)

    def render(self, indent: str = "") -> list[str]:
        """One line per skipped file, for ``mapdiag info`` and ``mapdiag preprocess``."""
        return [f"{indent}skipped {s.path}: {s.reason}" for s in self.entries]
