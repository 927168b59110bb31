"""PCD / PLY folder reader: one cloud per file (read with open3d) plus one pose file.

Layout::

    <root>/<name>/*.pcd | *.ply      e.g. BALM's full0.pcd ... full176.pcd
    pose file                        in <root>/<name>/ or <root>/ (search below)

Scans: any PCD/PLY that ``open3d.t.io.read_point_cloud`` reads; x, y, z (float32) and the
intensity attribute if the file has one (first of :data:`INTENSITY_FIELDS`, values as stored:
BALM 0..~2000, Argoverse uint8 0..255), else 0. Other attributes (normals, laser ids) are
dropped. **Points are returned in the file's frame unchanged**: this reader assumes it already
is x forward, y left, z up (true of BALM's body frame and Argoverse's ego frame).

Pairing: file ``full112.pcd`` takes pose row 112, the last integer in the file name, so a
sparse subset of a long log keeps its poses (``index_from="order"`` pairs the i-th file in
name order with row i instead).

Pose file, auto-detected by its numbers per line (comma or space separated, trailing commas
allowed); poses are taken as ``T_world_sensor`` with no frame change:

- 4 per line: 4x4 blocks of 4 lines per scan. Rows 0-2 = ``[R | t]`` scan -> world; row 3 =
  ``[0, 0, 0, 1]`` or, as in BALM's ``alidarPose.csv``, ``[0, 0, 0, timestamp_s]`` (BALM
  ``benchmark_realworld.cpp`` ``read_pose()``).
- 16 per line: one row-major 4x4 per line (same row-3 rule).
- 12 or 13 per line: KITTI 3x4 lines, optionally with a leading time in seconds.

Search, first hit wins: ``pose_file=`` (absolute, or relative to ``<root>/<name>``, then
``<root>``); then in ``<root>/<name>`` and then ``<root>``: :data:`POSE_FILE_NAMES` (``{name}``
is the session name), then the single ``*pose*.txt`` / ``*pose*.csv`` if exactly one exists.
No pose file is a :class:`DatasetError` unless ``without_poses=True`` (identity poses, **for
descriptor/speed work only**).

Stamps (int microseconds): the pose file's times when it has them, else
``row * scan_period_s``; with ``without_poses`` ``position * scan_period_s`` (the numbers in
the names then only order the files: they may be timestamps, as in Argoverse's).
"""

from __future__ import annotations

import logging
import re
from pathlib import Path
from typing import Literal

import numpy as np

from toolkit.core.errors import ConfigError, DatasetError, ScanError
from toolkit.datasets.kitti import read_numbered_rows
from toolkit.datasets.scan import Session, far_positions, leave_out, position_error, validate_points

log = logging.getLogger(__name__)

SUFFIXES = (".pcd", ".ply")
#: Attribute names that carry intensity in PCD/PLY files of common tools (PCL, Open3D,
#: CloudCompare's ``scalar_Intensity``, SemanticKITTI-style ``remission``).
INTENSITY_FIELDS = (
    "intensity",
    "intensities",
    "reflectance",
    "remission",
    "scalar_Intensity",
    "scalar_intensity",
)
POSE_FILE_NAMES = ("poses.txt", "poses.csv", "alidarPose.csv", "{name}.txt", "{name}.csv")


def read_cloud(path: Path | str) -> np.ndarray:
    """Read one ``.pcd`` / ``.ply`` as float32 ``[N, 4]`` (x, y, z, intensity), file frame.

    Raises:
        ScanError: not a .pcd/.ply, missing, unreadable/truncated (open3d returns no points),
            empty, or NaN/inf coordinates.
    """
    import open3d as o3d  # heavy: imported on first use, never at package import

    path = Path(path)
    if path.suffix.lower() not in SUFFIXES:
        raise ScanError(path, f"not a point cloud file (expected one of {list(SUFFIXES)})")
    if not path.is_file():
        raise ScanError(path, "file not found")
    # open3d reports failures as console warnings and returns an empty cloud; we raise instead.
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        cloud = o3d.t.io.read_point_cloud(path)
    if "positions" not in cloud.point:
        raise ScanError(
            path, "open3d read no points (empty, truncated or not a valid PCD/PLY file)"
        )
    xyz = cloud.point.positions.numpy().reshape(-1, 3)
    out = np.zeros((len(xyz), 4), dtype=np.float32)
    out[:, :3] = xyz
    for field in INTENSITY_FIELDS:
        if field in cloud.point:
            out[:, 3] = cloud.point[field].numpy().reshape(len(xyz), -1)[:, 0]
            break
    return validate_points(out, path)


def cloud_index(path: Path) -> int:
    """The pose row a file pairs with: the last integer in its name (``full112.pcd`` -> 112)."""
    digits = re.findall(r"\d+", path.stem)
    if not digits:
        raise DatasetError(
            f"{path}: no number in the file name to pair it with a pose row "
            "(rename the files so each name ends in its pose row; library: index_from='order' "
            "pairs the files with the rows in name order)"
        )
    return int(digits[-1])


def _split_row3(blocks: np.ndarray, path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """``[K, 4, 4]`` blocks -> (poses with row 3 = [0,0,0,1], times_s or None)."""
    row3 = blocks[:, 3, :]
    bad = np.flatnonzero(np.abs(row3[:, :3]).max(axis=1) > 0)
    if len(bad):
        raise DatasetError(
            f"{path}: 4x4 pose {bad[0]} has last row {row3[bad[0]].tolist()}, expected "
            "[0, 0, 0, 1] or [0, 0, 0, timestamp_s]"
        )
    stamp = row3[:, 3]
    times = None if np.all(stamp[np.isfinite(stamp)] == 1.0) else stamp.copy()
    poses = blocks.copy()
    poses[:, 3, 3] = 1.0
    return poses, times


def read_pose_file(path: Path | str) -> tuple[np.ndarray, np.ndarray | None]:
    """Read a pose file in any layout of the module docstring.

    Returns:
        ``(T_world_sensor float64 [K, 4, 4], times_s float64 [K] or None)``; row k = scan k.
        A pose with a NaN or infinite value is all NaN (that scan has no pose).
    Raises:
        DatasetError: ragged rows, an unknown width, a 4-line file whose line count is not a
            multiple of 4, a bad last row, or a position beyond ``MAX_POSITION_M`` (naming
            the line).
    """
    path = Path(path)
    rows, line_of = read_numbered_rows(path)
    widths = sorted({len(r) for r in rows})
    if len(widths) != 1 or widths[0] not in (4, 12, 13, 16):
        raise DatasetError(
            f"{path}: expected 4 (4x4 blocks), 12/13 (KITTI 3x4) or 16 (4x4) numbers per line, "
            f"got {widths or 'no rows'}"
        )
    table = np.asarray(rows, dtype=np.float64)
    width = widths[0]
    if width == 4 and len(table) % 4:
        raise DatasetError(f"{path}: {len(table)} lines is not a multiple of 4 (4x4 blocks)")
    if width in (4, 16):
        poses, times = _split_row3(table.reshape(-1, 4, 4), path)
    else:
        poses = np.tile(np.eye(4), (len(table), 1, 1))
        poses[:, :3, :] = table[:, -12:].reshape(-1, 3, 4)
        times = table[:, 0].copy() if width == 13 else None
    bad = ~np.isfinite(poses).all(axis=(1, 2))
    if times is not None:
        bad |= ~np.isfinite(times)
        times[bad] = np.nan
    poses[bad] = np.nan
    far = far_positions(poses[:, :3, 3])
    if len(far):
        # the line holding the translation: row 0 of a 4x4 block, or the pose's own line
        where = line_of[::4] if width == 4 else line_of
        label = "line" if width != 4 else "4x4 pose starting at line"
        raise DatasetError(f"{path}: {position_error(poses[:, :3, 3], far, where, label)}")
    return poses, times


def find_pose_file(root: Path, name: str, pose_file: str | Path | None) -> Path:
    """The pose file of session ``name``, by the search order in the module docstring."""
    folders = (root / name, root)
    if pose_file is not None:
        given = Path(pose_file)
        for cand in (given,) if given.is_absolute() else tuple(d / given for d in folders):
            if cand.is_file():
                return cand
        raise DatasetError(f"{given}: pose_file not found (relative to {folders[0]} or {root})")
    names = [n.format(name=name) for n in POSE_FILE_NAMES]
    for folder in folders:
        for n in names:
            if (folder / n).is_file():
                return folder / n
        globbed = sorted(
            p
            for p in folder.iterdir()
            if p.is_file() and re.fullmatch(r".*pose.*\.(txt|csv)", p.name, re.I)
        )
        if len(globbed) == 1:
            return globbed[0]
        if len(globbed) > 1:
            raise DatasetError(
                f"{folder}: several pose files {[g.name for g in globbed]}; rename the right one "
                "poses.txt (found first) or move the others away (library: pose_file=FILE)"
            )
    raise DatasetError(
        f"{root / name}: no pose file (looked for {names} and *pose*.txt|csv in {root / name} "
        f"and {root}); put the session's poses at {root / name / 'poses.txt'} (library: "
        "pose_file=FILE, or without_poses=True for identity poses, descriptor/speed work only)"
    )


def list_sessions(root: Path | str) -> list[str]:
    """Sub-folders of ``root`` holding at least one ``.pcd`` / ``.ply`` file."""
    root = Path(root)
    if not root.is_dir():
        return []
    return sorted(
        d.name
        for d in root.iterdir()
        if d.is_dir() and any(f.suffix.lower() in SUFFIXES for f in d.iterdir())
    )


def open_pcd(
    root: Path | str,
    name: str,
    *,
    strict: bool = False,
    pose_file: str | Path | None = None,
    index_from: Literal["name", "order"] = "name",
    without_poses: bool = False,
    scan_period_s: float = 0.1,
    traversal_gap_s: float = 300.0,
) -> Session:
    """Open a folder of PCD/PLY scans with a pose file as a :class:`Session`.

    Args:
        root: folder holding ``<name>/`` (and possibly the pose file).
        name: the scan folder, e.g. ``"scans"`` (``"."`` for ``root`` itself).
        strict: raise :class:`ScanError` for a scan without a pose row (and later bad scans).
        pose_file: explicit pose file (see the module docstring for layouts).
        index_from: ``"name"`` (last integer in the file name) or ``"order"`` (name order).
        without_poses: no pose file: identity poses, for descriptor/speed work only.
        scan_period_s: stamp spacing (s) when the pose file has no times.
        traversal_gap_s: a time gap above this between scans starts a new traversal.
    """
    root = Path(root)
    if index_from not in ("name", "order"):
        raise ConfigError(f"index_from={index_from!r}; valid: 'name', 'order'")
    folder = root / name
    if not folder.is_dir():
        raise DatasetError(f"{folder}: not found (sessions under {root}: {list_sessions(root)})")
    files = sorted(f for f in folder.iterdir() if f.suffix.lower() in SUFFIXES)
    if not files:
        raise DatasetError(f"{folder}: no .pcd or .ply files")
    if index_from == "name":
        files.sort(key=cloud_index)
        rows = np.asarray([cloud_index(f) for f in files], dtype=np.int64)
        dup = np.flatnonzero(np.diff(rows) == 0)
        if len(dup):
            raise DatasetError(
                f"{files[dup[0]]} and {files[dup[0] + 1].name} pair with the same pose row "
                f"{rows[dup[0]]}; rename one of them (library: index_from='order' pairs the files "
                "with the rows in name order)"
            )
    else:
        rows = np.arange(len(files), dtype=np.int64)

    reasons: list[str | None] = [None] * len(files)
    poses = np.tile(np.eye(4), (len(files), 1, 1))
    times_s = None
    if not without_poses:
        path = find_pose_file(root, name, pose_file)
        table, times_s = read_pose_file(path)
        posed = rows < len(table)
        for k in np.flatnonzero(~posed):
            reasons[k] = f"no pose row {rows[k]} in {path.name} ({len(table)} poses)"
        for k in np.flatnonzero(posed):
            if not np.isfinite(table[rows[k]]).all():
                reasons[k] = f"pose {rows[k]} in {path.name} has NaN or infinite values"
        posed = np.asarray([r is None for r in reasons])
        poses[posed] = table[rows[posed]]
        log.info("%s: poses from %s", name, path)
    keep, skipped = leave_out(files, reasons, strict, name)
    if len(keep) == 0:
        raise DatasetError(f"{folder}: none of the {len(files)} scans has a pose")
    if times_s is not None:
        stamps = np.rint(times_s[rows[keep]] * 1e6).astype(np.int64)
    else:  # without poses the numbers in the names only order the files (they may be stamps)
        steps = rows[keep] if not without_poses else np.arange(len(keep))
        stamps = np.rint(steps * scan_period_s * 1e6).astype(np.int64)
    return Session(
        name,
        "pcd",
        [files[i] for i in keep],
        stamps,
        poses[keep],
        read_cloud,
        strict=strict,
        skipped=skipped,
        traversal_gap_s=traversal_gap_s,
        root=root,
    )
