"""MulRan reader (Kim et al., ICRA 2020; the dataset's ``file_player_mulran``).

Layout::

    <root>/<name>/sensor_data/Ouster/<ns>.bin     one scan per file (``<name>/Ouster/`` also ok)
    <root>/<name>/global_pose.csv                 ns, then a 3x4 row-major T_world_base

Scans are little-endian float32 ``[N, 4]`` (x, y, z, intensity) in the Ouster OS1-64 frame,
which is mounted on the car looking *backwards*: ``T_base_ouster`` = translation
(1.7042, -0.021, 1.8047) m, roll/pitch/yaw (0.0001, 0.0003, 179.6654) deg (MulRan's
``calib_base2ouster.txt``, quoted by PRBonn/kiss-icp ``datasets/mulran.py``; DESIGN.md rounds
the yaw to 179.67). The base frame is x forward, y left, z up; the world is the dataset's
global (UTM-like, z-up) frame, kept as is so sessions of one place share it.

**Our sensor frame is the Ouster's origin with the base's axes**: points are rotated by
``R_base_ouster`` and not translated (``p_sensor = R_base_ouster @ p_ouster``), so x looks
forward and heights stay relative to the sensor; the pose is
``T_world_sensor = T_world_base @ [I | t_base_ouster]``, hence
``T_world_sensor @ p_sensor = T_world_base @ T_base_ouster @ p_ouster`` exactly.

Each scan takes the pose of the **nearest** ``global_pose.csv`` row (no interpolation, as
DESIGN.md says); a scan further than ``max_pose_gap_s`` from every row has no pose and is left
out (``strict=True`` raises). Stamps: ns -> int microseconds by floor division (``ns // 1000``);
matching uses the exact ns values.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from toolkit.core.errors import DatasetError
from toolkit.core.geometry import pose_from_xyz_rpy
from toolkit.datasets.kitti import read_bin
from toolkit.datasets.scan import Session, leave_out
from toolkit.datasets.tables import (
    check_far,
    drop_repeated_stamps,
    load_table,
    read_lines,
)

log = logging.getLogger(__name__)

#: Ouster in the base frame: x, y, z [m], roll, pitch, yaw [deg] (calib_base2ouster.txt).
OUSTER_IN_BASE = (1.7042, -0.021, 1.8047, 0.0001, 0.0003, 179.6654)
POSE_FILE = "global_pose.csv"
SCAN_DIRS = ("sensor_data/Ouster", "Ouster")


def base_from_ouster() -> np.ndarray:
    """``T_base_ouster`` (4x4) from MulRan's calibration (:data:`OUSTER_IN_BASE`)."""
    x, y, z, r, p, w = OUSTER_IN_BASE
    return pose_from_xyz_rpy(x, y, z, np.radians(r), np.radians(p), np.radians(w))


def read_global_pose(path: Path | str) -> tuple[np.ndarray, np.ndarray]:
    """Read ``global_pose.csv``.

    Returns:
        ``(stamps_ns int64 [K] sorted, T_world_base float64 [K, 4, 4])``. The stamp column is
        parsed as an integer: ns since 1970 exceed float64's exact range.
        Rows with a NaN or infinite value are dropped (a scan near them has no pose); a row
        repeating the row of the same stamp exactly is dropped with a warning.
    Raises:
        DatasetError: unreadable or empty, not 13 comma-separated columns, no finite row, two
            different poses for one stamp, or a position beyond ``MAX_POSITION_M`` (naming the
            file and the line).
    """
    path = Path(path)
    what = "MulRan global_pose.csv (ns, 12 numbers)"
    lines = read_lines(path, what)
    table = load_table(path, lines, 13, what, ndmin=2)
    if table.shape[1] != 13:
        raise DatasetError(
            f"{path}: expected rows of 13 comma-separated values (ns + 3x4 pose), "
            f"got shape {table.shape}"
        )
    stamps = load_table(path, lines, 13, what, dtype=np.int64, usecols=0, ndmin=1)
    rows = np.flatnonzero(np.isfinite(table).all(axis=1))
    if len(rows) == 0:
        raise DatasetError(f"{path}: every line has NaN or infinite values")
    stamps, table = stamps[rows], table[rows]
    check_far(path, table[:, [4, 8, 12]], rows, lines)
    order = np.argsort(stamps, kind="stable")
    stamps, table, rows = stamps[order], table[order], rows[order]
    keep = drop_repeated_stamps(path, stamps, table[:, 1:], rows, lines, "ns")
    stamps, table = stamps[keep], table[keep]
    poses = np.tile(np.eye(4), (len(table), 1, 1))
    poses[:, :3, :] = table[:, 1:].reshape(-1, 3, 4)
    return stamps, poses


def nearest(stamps: np.ndarray, query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of the nearest value of sorted int64 ``stamps`` to each ``query``, and the gap."""
    stamps = np.asarray(stamps, dtype=np.int64)
    query = np.asarray(query, dtype=np.int64)
    hi = np.searchsorted(stamps, query).clip(0, len(stamps) - 1)
    lo = (hi - 1).clip(0, len(stamps) - 1)
    gap_hi, gap_lo = np.abs(stamps[hi] - query), np.abs(stamps[lo] - query)
    idx = np.where(gap_lo <= gap_hi, lo, hi)
    return idx, np.minimum(gap_lo, gap_hi)


def _scan_dir(root: Path, name: str) -> Path:
    for sub in SCAN_DIRS:
        if (root / name / sub).is_dir():
            return root / name / sub
    raise DatasetError(
        f"{root / name}: no MulRan scans (looked for {' and '.join(SCAN_DIRS)}; "
        f"sessions under {root}: {list_sessions(root) or 'none'})"
    )


def list_sessions(root: Path | str) -> list[str]:
    """MulRan sequences under ``root`` (folders with ``sensor_data/Ouster`` or ``Ouster``)."""
    root = Path(root)
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if any((p / sub).is_dir() for sub in SCAN_DIRS))


def open_mulran(
    root: Path | str,
    name: str,
    *,
    strict: bool = False,
    pose_file: str | Path | None = None,
    max_pose_gap_s: float = 0.1,
    T_base_ouster: np.ndarray | None = None,
    traversal_gap_s: float = 300.0,
) -> Session:
    """Open one MulRan sequence as a :class:`Session` (frames: module docstring).

    Args:
        root: folder holding ``<name>/``.
        name: sequence name, e.g. ``"KAIST01"``.
        strict: raise :class:`ScanError` for a scan without a pose (and later bad scans).
        pose_file: pose CSV instead of ``<root>/<name>/global_pose.csv`` (relative to the
            sequence folder unless absolute).
        max_pose_gap_s: a scan whose nearest pose row is further than this has no pose; the
            default is one period of the 10 Hz Ouster.
        T_base_ouster: override of the base-to-Ouster calibration (4x4).
        traversal_gap_s: a time gap above this between scans starts a new traversal.
    """
    root = Path(root)
    scan_dir = _scan_dir(root, name)
    files = sorted(scan_dir.glob("*.bin"))
    if not files:
        raise DatasetError(f"{scan_dir}: no .bin scans")
    bad = [f for f in files if not f.stem.isdigit()]
    if bad:
        raise DatasetError(f"{bad[0]}: file name is not a nanosecond timestamp (<ns>.bin)")
    files.sort(key=lambda f: int(f.stem))
    stamps_ns = np.asarray([int(f.stem) for f in files], dtype=np.int64)

    pose_path = root / name / (pose_file if pose_file is not None else POSE_FILE)
    if not pose_path.is_file() and pose_file is not None:
        raise DatasetError(f"{pose_path}: pose_file={str(pose_file)!r} not found")
    if not pose_path.is_file():
        raise DatasetError(
            f"{pose_path}: MulRan pose file not found; put the sequence's {POSE_FILE} in "
            f"{root / name} (library: pose_file=FILE)"
        )
    pose_ns, T_world_base = read_global_pose(pose_path)
    idx, gap_ns = nearest(pose_ns, stamps_ns)
    reasons = [
        None
        if g <= max_pose_gap_s * 1e9
        else f"nearest pose in {pose_path.name} is {g / 1e9:.3f} s away (more than "
        f"{max_pose_gap_s} s; library option max_pose_gap_s)"
        for g in gap_ns
    ]
    keep, skipped = leave_out(files, reasons, strict, name)
    if len(keep) == 0:
        raise DatasetError(f"{pose_path}: covers none of the {len(files)} scans of {name}")

    T_bo = base_from_ouster() if T_base_ouster is None else np.asarray(T_base_ouster, np.float64)
    R_bo = T_bo[:3, :3]
    base_from_sensor = np.eye(4)
    base_from_sensor[:3, 3] = T_bo[:3, 3]
    poses = T_world_base[idx[keep]] @ base_from_sensor

    def load(path: Path) -> np.ndarray:
        raw = read_bin(path)
        xyz = raw[:, :3].astype(np.float64) @ R_bo.T
        return np.concatenate([xyz.astype(np.float32), raw[:, 3:4]], axis=1)

    return Session(
        name,
        "mulran",
        [files[i] for i in keep],
        stamps_ns[keep] // 1000,
        poses,
        load,
        strict=strict,
        skipped=skipped,
        traversal_gap_s=traversal_gap_s,
        root=root,
    )
