"""NCLT (University of Michigan North Campus Long-Term) reader and writer.

Layout (Carlevaris-Bianco et al., IJRR 2016, and the dataset's ``read_vel_sync.py``)::

    <root>/<date>/velodyne_sync/<utime>.bin        one scan per file
    <root>/ground_truth/groundtruth_<date>.csv     utime, x, y, z, roll, pitch, yaw (~100 Hz)
    <root>/<date>/sim_object_ids/<utime>.bin       (simulator only) uint32 object id per point

A ``velodyne_sync`` record is 8 bytes, little endian: ``uint16`` x, y, z, then ``uint8``
intensity and ``uint8`` laser id; metres = raw * 0.005 - 100. The fields are *unsigned*: a
signed read (a known bug in a popular loader) corrupts every coordinate above +63.835 m.

Frames: the Velodyne frame is mounted on the Segway body with ``T_body_velodyne`` (NCLT
calibration x, y, z, roll, pitch, yaw = 0.002, -0.004, -0.957 m, 0.807, 0.166, -90.703 deg);
the body frame and the ground truth are North-East-Down (z down). The reader returns points in
the body frame turned z-up (``F = diag(1, -1, -1)``: x forward, y left, z up) and poses
``T_world_sensor = F @ T_ned_body @ F`` (world x north, y west, z up). Poses are interpolated
to scan stamps (linear / slerp); a stamp further than ``max_pose_gap_s`` from the nearest
ground-truth sample has no pose and the scan is skipped (``strict=True`` raises).
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from toolkit.core.errors import DatasetError, ScanError
from toolkit.core.geometry import interpolate_poses, pose_from_xyz_rpy, transform_points
from toolkit.datasets.scan import Session, leave_out
from toolkit.datasets.simstate import check_simulation_finished
from toolkit.datasets.tables import (
    check_far,
    drop_repeated_stamps,
    load_table,
    read_lines,
)

log = logging.getLogger(__name__)

RECORD = np.dtype([("x", "<u2"), ("y", "<u2"), ("z", "<u2"), ("i", "u1"), ("l", "u1")])
SCALE_M = 0.005
OFFSET_M = -100.0
#: Largest coordinate the encoding holds: 65535 * 0.005 - 100.
MAX_COORD_M = 65535 * SCALE_M + OFFSET_M
#: NCLT Velodyne-to-body calibration (x, y, z [m], roll, pitch, yaw [deg]).
VELODYNE_IN_BODY = (0.002, -0.004, -0.957, 0.807, 0.166, -90.703)
SESSION_DATES = ("2012-01-22", "2012-03-31", "2012-08-04", "2012-11-17")

_FLIP = np.diag([1.0, -1.0, -1.0, 1.0])  # NED <-> z-up (x forward, y left): its own inverse
HITS_MAGIC = 44444


def body_from_velodyne() -> np.ndarray:
    """``T_body_velodyne`` (4x4) from NCLT's published calibration."""
    x, y, z, r, p, w = VELODYNE_IN_BODY
    return pose_from_xyz_rpy(x, y, z, np.radians(r), np.radians(p), np.radians(w))


def sensor_from_velodyne(T_body_velodyne: np.ndarray | None = None) -> np.ndarray:
    """``T_sensor_velodyne``: Velodyne frame into the z-up sensor (body) frame."""
    t = body_from_velodyne() if T_body_velodyne is None else np.asarray(T_body_velodyne)
    return _FLIP @ t


def ned_to_zup(T_ned: np.ndarray) -> np.ndarray:
    """Conjugate NED-world / NED-body poses ``[..., 4, 4]`` into z-up world / z-up sensor."""
    return _FLIP @ np.asarray(T_ned) @ _FLIP


zup_to_ned = ned_to_zup  # the flip is an involution


def decode_records(raw: np.ndarray) -> np.ndarray:
    """Structured ``RECORD`` array -> float32 ``[N, 5]`` (x, y, z in metres, intensity, laser)."""
    out = np.empty((len(raw), 5), dtype=np.float32)
    for k, name in enumerate("xyz"):
        out[:, k] = raw[name].astype(np.float64) * SCALE_M + OFFSET_M
    out[:, 3] = raw["i"]
    out[:, 4] = raw["l"]
    return out


def encode_records(xyz: np.ndarray, intensity: np.ndarray, laser: np.ndarray) -> np.ndarray:
    """Velodyne-frame metres -> structured ``RECORD`` array; raises if a value is out of range."""
    xyz = np.asarray(xyz, dtype=np.float64)
    raw = np.rint((xyz - OFFSET_M) / SCALE_M)
    if raw.size and (raw.min() < 0 or raw.max() > 65535):
        raise ValueError(
            f"coordinates outside the NCLT range [{OFFSET_M}, {MAX_COORD_M:.3f}] m: "
            f"[{xyz.min():.3f}, {xyz.max():.3f}]"
        )
    rec = np.empty(len(xyz), dtype=RECORD)
    rec["x"], rec["y"], rec["z"] = raw[:, 0], raw[:, 1], raw[:, 2]
    intensity = np.asarray(intensity)
    rec["i"] = intensity if intensity.dtype == np.uint8 else np.clip(np.rint(intensity), 0, 255)
    rec["l"] = np.asarray(laser).astype(np.uint8)
    return rec


def read_velodyne_sync(path: Path | str) -> np.ndarray:
    """Read one ``velodyne_sync/<utime>.bin`` as float32 ``[N, 5]`` in the Velodyne frame."""
    path = Path(path)
    size = path.stat().st_size
    if size % RECORD.itemsize:
        raise ScanError(
            path,
            f"size {size} B is not a multiple of the {RECORD.itemsize}-byte NCLT record "
            "(truncated or not an NCLT velodyne_sync file)",
        )
    return decode_records(np.fromfile(path, dtype=RECORD))


def write_velodyne_sync(
    path: Path | str, xyz: np.ndarray, intensity: np.ndarray, laser: np.ndarray
) -> None:
    """Write Velodyne-frame points in NCLT encoding (atomic)."""
    from toolkit.core.io import write_bytes

    write_bytes(path, encode_records(xyz, intensity, laser).tobytes())


def read_velodyne_hits(path: Path | str) -> Iterator[tuple[int, np.ndarray]]:
    """Packets of ``velodyne_hits.bin``: yields ``(utime, float32 [n, 5])`` per packet.

    Packet: four uint16 magic 44444, uint32 hit count, uint64 utime, 4 padding bytes, then
    ``count`` records in the ``velodyne_sync`` layout.
    """
    path = Path(path)
    if path.stat().st_size == 0:  # np.memmap refuses empty files with a message naming none
        raise ScanError(path, "empty file (no packets)")
    data = np.memmap(path, dtype=np.uint8, mode="r")
    head = np.dtype([("magic", "<u2", 4), ("count", "<u4"), ("utime", "<u8"), ("pad", "u1", 4)])
    pos = 0
    while pos < len(data):
        if pos + head.itemsize > len(data):
            raise ScanError(path, f"truncated packet header at byte {pos}")
        h = np.frombuffer(data, dtype=head, count=1, offset=pos)[0]
        if not (h["magic"] == HITS_MAGIC).all():
            raise ScanError(path, f"bad packet magic at byte {pos}: {h['magic'].tolist()}")
        pos += head.itemsize
        n = int(h["count"])
        end = pos + n * RECORD.itemsize
        if end > len(data):
            raise ScanError(path, f"packet at byte {pos} claims {n} hits past the end of file")
        yield int(h["utime"]), decode_records(np.frombuffer(data, RECORD, count=n, offset=pos))
        pos = end


def groundtruth_path(root: Path, date: str) -> Path:
    for cand in (
        root / "ground_truth" / f"groundtruth_{date}.csv",
        root / date / f"groundtruth_{date}.csv",
        root / f"groundtruth_{date}.csv",
    ):
        if cand.exists():
            return cand
    raise DatasetError(
        f"{root}: no ground truth for session {date} "
        f"(looked for ground_truth/groundtruth_{date}.csv)"
    )


def read_groundtruth(path: Path | str) -> tuple[np.ndarray, np.ndarray]:
    """``(utime int64 [K], T_ned_body float64 [K, 4, 4])``, sorted by utime.

    Rows with a NaN value are dropped (NCLT's own files start with one); a row repeating the
    row of the same utime exactly is dropped with a warning.

    Raises:
        DatasetError: unreadable or empty, a line that is not 7 numbers, no finite row, two
            different poses for one utime, or a position beyond ``MAX_POSITION_M`` (each
            naming the file and the line).
    """
    path = Path(path)
    what = "ground-truth CSV (utime,x,y,z,roll,pitch,yaw)"
    lines = read_lines(path, what)
    table = load_table(path, lines, 7, what, ndmin=2)
    if table.shape[1] != 7:
        raise DatasetError(
            f"{path}: expected 7 columns (utime,x,y,z,roll,pitch,yaw), got {table.shape[1]}"
        )
    rows = np.flatnonzero(np.isfinite(table).all(axis=1))
    table = table[rows]
    if len(table) == 0:
        raise DatasetError(f"{path}: no valid ground-truth rows (every line has NaN values)")
    check_far(path, table[:, 1:4], rows, lines)
    order = np.argsort(table[:, 0], kind="stable")
    table, rows = table[order], rows[order]
    keep = drop_repeated_stamps(path, table[:, 0], table[:, 1:], rows, lines, "us")
    table = table[keep]
    poses = pose_from_xyz_rpy(*table[:, 1:].T)
    return table[:, 0].astype(np.int64), poses


def write_groundtruth(path: Path | str, utime: np.ndarray, T_ned_body: np.ndarray) -> None:
    """Write NCLT ground truth rows ``utime,x,y,z,roll,pitch,yaw`` (atomic)."""
    from toolkit.core.geometry import matrix_to_rpy
    from toolkit.core.io import write_text

    lines = []
    for t, pose in zip(np.asarray(utime), np.asarray(T_ned_body)):
        r, p, y = matrix_to_rpy(pose[:3, :3])
        x, yy, z = pose[:3, 3]
        lines.append(f"{int(t)},{x:.6f},{yy:.6f},{z:.6f},{r:.9f},{p:.9f},{y:.9f}")
    write_text(path, "\n".join(lines) + "\n")


def object_ids_path(scan_path: Path) -> Path:
    return scan_path.parent.parent / "sim_object_ids" / scan_path.name


def read_object_ids(path: Path | str) -> np.ndarray:
    path = Path(path)
    if path.stat().st_size % 4:
        raise ScanError(path, "object id file size is not a multiple of 4 bytes")
    return np.fromfile(path, dtype="<u4").astype(np.int64)


def list_sessions(root: Path | str) -> list[str]:
    root = Path(root)
    return (
        sorted(p.name for p in root.iterdir() if (p / "velodyne_sync").is_dir())
        if root.is_dir()
        else []
    )


def open_nclt(
    root: Path | str,
    name: str,
    *,
    strict: bool = False,
    max_pose_gap_s: float = 0.5,
    traversal_gap_s: float = 300.0,
    T_body_velodyne: np.ndarray | None = None,
) -> Session:
    """Open one NCLT date as a :class:`Session` (see the module docstring for frames).

    Args:
        root: folder holding ``<date>/velodyne_sync`` and ``ground_truth/``.
        name: the date, e.g. ``"2012-01-22"``.
        strict: raise on the first scan without a pose (and later on bad scans).
        max_pose_gap_s: a scan further than this from any ground-truth row has no pose.
        traversal_gap_s: a time gap above this between scans starts a new traversal.
        T_body_velodyne: override of the Velodyne-to-body calibration (4x4).
    """
    root = Path(root)
    check_simulation_finished(root)
    scan_dir = root / name / "velodyne_sync"
    if not scan_dir.is_dir():
        found = list_sessions(root)
        raise DatasetError(f"{scan_dir}: not found (sessions under {root}: {found or 'none'})")
    files = sorted(scan_dir.glob("*.bin"))
    stamps = []
    for f in files:
        if not f.stem.isdigit():
            raise DatasetError(f"{f}: file name is not a microsecond timestamp (<utime>.bin)")
        stamps.append(int(f.stem))
    order = np.argsort(stamps, kind="stable")
    files = [files[i] for i in order]
    stamp_arr = np.asarray(stamps, dtype=np.int64)[order]
    if not files:
        raise DatasetError(f"{scan_dir}: no .bin scans")

    gt_path = groundtruth_path(root, name)
    gt_t, gt_poses = read_groundtruth(gt_path)
    poses_ned, inside = interpolate_poses(gt_t.astype(np.float64), gt_poses, stamp_arr)
    nearest = np.searchsorted(gt_t, stamp_arr).clip(1, len(gt_t) - 1) if len(gt_t) > 1 else None
    if nearest is not None:
        gap = np.minimum(np.abs(gt_t[nearest] - stamp_arr), np.abs(gt_t[nearest - 1] - stamp_arr))
        has_pose = inside & (gap <= max_pose_gap_s * 1e6)
    else:
        has_pose = np.abs(gt_t[0] - stamp_arr) <= max_pose_gap_s * 1e6
        poses_ned[has_pose] = gt_poses[0]

    reason = f"no ground-truth pose within {max_pose_gap_s} s in {gt_path.name}"
    keep, skipped = leave_out(files, [None if ok else reason for ok in has_pose], strict, name)
    if len(keep) == 0:
        raise DatasetError(f"{gt_path}: covers none of the {len(files)} scans of {name}")

    T_sensor_velo = sensor_from_velodyne(T_body_velodyne)

    def load(path: Path) -> np.ndarray:
        rec = read_velodyne_sync(path)
        out = np.empty((len(rec), 4), dtype=np.float32)
        out[:, :3] = transform_points(T_sensor_velo, rec[:, :3])
        out[:, 3] = rec[:, 3]
        return out

    def load_labels(path: Path) -> np.ndarray | None:
        ids = object_ids_path(path)
        return read_object_ids(ids) if ids.exists() else None

    return Session(
        name,
        "nclt",
        [files[i] for i in keep],
        stamp_arr[keep],
        ned_to_zup(poses_ned[keep]),
        load,
        load_labels=load_labels,
        strict=strict,
        skipped=skipped,
        traversal_gap_s=traversal_gap_s,
        root=root,
    )
