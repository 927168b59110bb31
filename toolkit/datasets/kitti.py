"""KITTI odometry reader (Geiger et al., CVPR 2012; the odometry devkit's ``readme.txt``).

Layouts (the standard one is tried first)::

    standard: <root>/sequences/<name>/velodyne/NNNNNN.bin    <root>/poses/<name>.txt
              <root>/sequences/<name>/calib.txt              <root>/sequences/<name>/times.txt
    flat:     <root>/<name>/velodyne/NNNNNN.bin              pose file in <root>/<name>/ or <root>/

Scans: little-endian float32 ``[N, 4]`` (x, y, z, reflectance in 0..1), metres, Velodyne frame
(x forward, y left, z up, the HDL-64E ~1.73 m above the road). That frame already is our sensor
frame: **points are returned unchanged**.

Poses: one line per frame, frame index = row (``000010.bin`` pairs with row 10), 12 numbers =
the 3x4 row-major ``P_i = T_cam0(0)_cam0(i)`` (camera x right, y down, z forward), optionally
preceded by a time in seconds (13 columns). Separators may be spaces or commas. The LiDAR poses
are ``T_world_sensor = inv(Tr) @ P_i @ Tr`` with ``Tr = T_cam0_velo`` from the ``Tr:`` line of
``calib.txt`` (as PRBonn/kiss-icp ``datasets/kitti.py`` does): the world frame is the Velodyne
frame of frame 0, so it is z-up, x along the first heading. ``Tr`` differs between sequences
00-02 and 04-12 (:data:`TR_SEQ_00_02`, :data:`TR_SEQ_04_12`); the ``tr`` option picks one when
``calib.txt`` is absent.

Pose file search (first hit wins): ``pose_file=`` (absolute, or relative to the sequence folder,
then to ``root``); ``<root>/poses/<name>.txt``; ``<seq>/poses.txt``; ``<seq>/<name>.txt``;
``<root>/<name>.txt``; the single ``<seq>/*poses*.txt`` if exactly one exists. A folder without
any is a :class:`DatasetError` unless ``without_poses=True`` (identity poses, **for
descriptor/speed work only**).

Stamps (int microseconds): ``times.txt`` (seconds) if present, else the pose file's time
column, else ``frame * 100000`` (the 10 Hz scan rate).
"""

from __future__ import annotations

import logging
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import numpy as np

from toolkit.core.errors import ConfigError, DatasetError, ScanError
from toolkit.core.geometry import invert
from toolkit.datasets.scan import Session, far_positions, leave_out, position_error

log = logging.getLogger(__name__)

#: ``Tr`` (velodyne -> cam0, 3x4 row-major) of sequences 00-02, as quoted in
#: /work/shared/data/kitti00_gt_poses/SOURCE.md (KITTI odometry calib.txt of 00).
TR_SEQ_00_02 = (
    4.276802385584e-04, -9.999672484946e-01, -8.084491683471e-03, -1.198459927713e-02,
    -7.210626507497e-03, 8.081198471645e-03, -9.999413164504e-01, -5.403984729748e-02,
    9.999738645903e-01, 4.859485810390e-04, -7.206933692422e-03, -2.921968648686e-01,
)  # fmt: skip
#: ``Tr`` of sequences 04-12 (KITTI odometry calib.txt; the shared seq-09 calib.txt).
TR_SEQ_04_12 = (
    -1.857739385241e-03, -9.999659513510e-01, -8.039975204516e-03, -4.784029760483e-03,
    -6.481465826011e-03, 8.051860151134e-03, -9.999466081774e-01, -7.337429464231e-02,
    9.999773098287e-01, -1.805528627661e-03, -6.496203536139e-03, -3.339968064433e-01,
)  # fmt: skip
#: KITTI scans are 10 Hz (devkit readme); the stamp of a frame when no times are given.
FRAME_PERIOD_US = 100_000
BIN_RECORD_BYTES = 16  # 4 x float32

TrChoice = Literal["auto", "calib", "00-02", "04-12", "identity"]


def tr_matrix(values: Sequence[float]) -> np.ndarray:
    """``[4, 4]`` float64 transform from 12 row-major numbers (a 3x4 ``[R | t]``)."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.shape != (12,):
        raise ValueError(f"expected 12 numbers for a 3x4 transform, got {arr.size}")
    out = np.eye(4)
    out[:3, :] = arr.reshape(3, 4)
    return out


def read_bin(path: Path | str) -> np.ndarray:
    """Read a KITTI/MulRan ``.bin`` as float32 ``[N, 4]`` (x, y, z, reflectance), file frame.

    Raises:
        ScanError: the size is not a multiple of 16 bytes (truncated or another format).
    """
    path = Path(path)
    size = path.stat().st_size
    if size % BIN_RECORD_BYTES:
        raise ScanError(
            path,
            f"size {size} B is not a multiple of the {BIN_RECORD_BYTES}-byte float32 x,y,z,i "
            "record (truncated or not a KITTI/MulRan .bin)",
        )
    return np.fromfile(path, dtype="<f4").reshape(-1, 4)


def read_number_rows(path: Path) -> list[list[float]]:
    """Rows of numbers of a text file; comma or space separated, trailing commas and blank lines
    allowed (pose files of KITTI, BALM and friends differ only in these)."""
    return read_numbered_rows(path)[0]


def read_numbered_rows(path: Path) -> tuple[list[list[float]], list[int]]:
    """:func:`read_number_rows` and the 1-based line number of each row (for messages)."""
    rows, numbers = [], []
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path}: cannot read pose file: {exc}") from exc
    for lineno, line in enumerate(text.splitlines(), start=1):
        fields = line.replace(",", " ").split()
        if not fields:
            continue
        try:
            rows.append([float(f) for f in fields])
        except ValueError as exc:
            raise DatasetError(f"{path}: line {lineno} is not a row of numbers: {exc}") from exc
        numbers.append(lineno)
    return rows, numbers


def read_pose_table(path: Path | str) -> tuple[np.ndarray, np.ndarray | None]:
    """Read a KITTI pose file: 12 (3x4 row-major) or 13 (time in s + 12) numbers per line.

    Returns:
        ``(poses float64 [K, 4, 4], times_s float64 [K] or None)``, row ``k`` = frame ``k``,
        poses as stored (no frame change). A line with a NaN or infinite value gives an
        all-NaN pose (and time): that frame has no pose, the others keep theirs.
    Raises:
        DatasetError: unreadable, ragged or wrong column count, or a position beyond
            ``MAX_POSITION_M`` (naming the line).
    """
    path = Path(path)
    rows, line_of = read_numbered_rows(path)
    if not rows:
        raise DatasetError(f"{path}: pose file has no rows")
    widths = {len(r) for r in rows}
    if len(widths) != 1 or widths.pop() not in (12, 13):
        raise DatasetError(
            f"{path}: expected 12 (3x4 pose) or 13 (time + 3x4 pose) numbers per line, "
            f"got {sorted({len(r) for r in rows})}"
        )
    table = np.asarray(rows, dtype=np.float64)
    bad = ~np.isfinite(table).all(axis=1)
    table[bad] = np.nan
    times = table[:, 0] if table.shape[1] == 13 else None
    poses = np.tile(np.eye(4), (len(table), 1, 1))
    poses[:, :3, :] = table[:, -12:].reshape(-1, 3, 4)
    poses[bad] = np.nan
    far = far_positions(poses[:, :3, 3])
    if len(far):
        raise DatasetError(f"{path}: {position_error(poses[:, :3, 3], far, line_of, 'line')}")
    return poses, times


def read_calib_tr(path: Path | str) -> np.ndarray:
    """``Tr`` (``T_cam0_velo``, ``[4, 4]``) from the ``Tr:`` line of a KITTI ``calib.txt``."""
    path = Path(path)
    for line in path.read_text(encoding="utf-8").splitlines():
        key, _, rest = line.partition(":")
        if key.strip() == "Tr":
            try:
                return tr_matrix([float(v) for v in rest.split()])
            except ValueError as exc:
                raise DatasetError(f"{path}: bad Tr line: {exc}") from exc
    raise DatasetError(f"{path}: no 'Tr:' line (velodyne -> cam0 calibration)")


def lidar_poses(cam_poses: np.ndarray, tr: np.ndarray) -> np.ndarray:
    """Camera-0 poses ``[K, 4, 4]`` -> Velodyne poses ``inv(Tr) @ P @ Tr`` (z-up world)."""
    return invert(tr) @ np.asarray(cam_poses, dtype=np.float64) @ tr


def frame_index(path: Path) -> int:
    """The frame number of a KITTI scan file (``000010.bin`` -> 10)."""
    if not path.stem.isdigit():
        raise DatasetError(f"{path}: file name is not a KITTI frame number (NNNNNN.bin)")
    return int(path.stem)


def _sequence_dir(root: Path, name: str) -> Path:
    for cand in (root / "sequences" / name, root / name):
        if (cand / "velodyne").is_dir():
            return cand
    raise DatasetError(
        f"{root}: no KITTI sequence {name!r} (looked for sequences/{name}/velodyne and "
        f"{name}/velodyne; sequences found: {list_sessions(root) or 'none'})"
    )


def find_pose_file(root: Path, seq_dir: Path, name: str, pose_file: str | Path | None) -> Path:
    """The pose file of a sequence, by the search order in the module docstring."""
    if pose_file is not None:
        given = Path(pose_file)
        for cand in (given,) if given.is_absolute() else (seq_dir / given, root / given):
            if cand.is_file():
                return cand
        raise DatasetError(f"{given}: pose_file not found (relative to {seq_dir} or {root})")
    looked = [
        root / "poses" / f"{name}.txt",
        seq_dir / "poses.txt",
        seq_dir / f"{name}.txt",
        root / f"{name}.txt",
    ]
    for cand in looked:
        if cand.is_file():
            return cand
    globbed = sorted(seq_dir.glob("*poses*.txt"))
    if len(globbed) == 1:
        return globbed[0]
    if len(globbed) > 1:
        raise DatasetError(
            f"{seq_dir}: several pose files {[g.name for g in globbed]}; rename the right one "
            "poses.txt (found first) or move the others away (library: pose_file=FILE)"
        )
    raise DatasetError(
        f"{seq_dir}: no KITTI pose file (looked for {', '.join(str(p) for p in looked)} and "
        f"{seq_dir}/*poses*.txt); put the sequence's poses at {looked[0]} (library: "
        "pose_file=FILE, or without_poses=True for identity poses, descriptor/speed work only)"
    )


_TR_PRESETS = {"00-02": TR_SEQ_00_02, "04-12": TR_SEQ_04_12}
_TR_CHOICES = ("auto", "calib", "00-02", "04-12", "identity")


def _check_tr(tr: str) -> None:
    if tr not in _TR_CHOICES:
        raise ConfigError(f"tr={tr!r} is not a Tr choice; valid: {list(_TR_CHOICES)}")


def resolve_tr(seq_dir: Path, name: str, tr: str) -> np.ndarray:
    """``Tr`` for a sequence: ``calib.txt``, a named preset, or identity (LiDAR-frame poses)."""
    calib = seq_dir / "calib.txt"
    _check_tr(tr)
    if tr in _TR_PRESETS:
        return tr_matrix(_TR_PRESETS[tr])
    if tr == "identity":
        return np.eye(4)
    if calib.is_file():
        return read_calib_tr(calib)
    if tr == "auto" and re.fullmatch(r"\d{2}", name):
        seq = int(name)
        if seq <= 2 or 4 <= seq <= 12:
            return tr_matrix(TR_SEQ_00_02 if seq <= 2 else TR_SEQ_04_12)
    raise DatasetError(
        f"{calib}: not found and the Tr preset cannot be inferred from sequence name {name!r}; "
        "copy the sequence's calib.txt (its 'Tr:' line) there, or name the folder after its "
        "KITTI sequence (00-02, 04-12) (library: tr='00-02' or tr='04-12', or tr='identity' "
        "for poses already in the LiDAR frame)"
    )


def list_sessions(root: Path | str) -> list[str]:
    """KITTI sequences under ``root`` (``sequences/<name>/velodyne`` or ``<name>/velodyne``)."""
    root = Path(root)
    if not root.is_dir():
        return []
    found = {p.parent.name for p in root.glob("sequences/*/velodyne") if p.is_dir()}
    found |= {p.parent.name for p in root.glob("*/velodyne") if p.is_dir()}
    return sorted(found)


def open_kitti(
    root: Path | str,
    name: str,
    *,
    strict: bool = False,
    pose_file: str | Path | None = None,
    tr: TrChoice = "auto",
    without_poses: bool = False,
    traversal_gap_s: float = 300.0,
) -> Session:
    """Open one KITTI odometry sequence as a :class:`Session` (frames: module docstring).

    Args:
        root: dataset root (holding ``sequences/`` and ``poses/``, or ``<name>/`` directly).
        name: sequence name, e.g. ``"09"``.
        strict: raise :class:`ScanError` for a frame without a pose row (and later bad scans).
        pose_file: explicit pose file (12- or 13-column KITTI lines).
        tr: ``"auto"`` (``calib.txt``, else the preset of sequence 00-02 / 04-12), ``"calib"``
            (require ``calib.txt``), ``"00-02"`` / ``"04-12"`` (preset, overrides the file), or
            ``"identity"`` (the pose file already holds LiDAR poses).
        without_poses: no pose file: identity poses, for descriptor/speed work only.
        traversal_gap_s: a time gap above this between scans starts a new traversal.
    """
    root = Path(root)
    _check_tr(tr)
    seq_dir = _sequence_dir(root, name)
    files = sorted(seq_dir.joinpath("velodyne").glob("*.bin"), key=frame_index)
    if not files:
        raise DatasetError(f"{seq_dir / 'velodyne'}: no .bin scans")
    frames = np.asarray([frame_index(f) for f in files], dtype=np.int64)

    reasons: list[str | None] = [None] * len(files)
    poses = np.tile(np.eye(4), (len(files), 1, 1))
    times_s: np.ndarray | None = None
    if not without_poses:
        path = find_pose_file(root, seq_dir, name, pose_file)
        cam_poses, times_s = read_pose_table(path)
        T_cam_velo = resolve_tr(seq_dir, name, tr)
        finite = np.isfinite(cam_poses).all(axis=(1, 2))
        for k, fr in enumerate(frames):
            if fr >= len(cam_poses):
                reasons[k] = f"no pose row {fr} in {path.name} ({len(cam_poses)} rows)"
            elif not finite[fr]:
                reasons[k] = f"pose row {fr} in {path.name} has NaN or infinite values"
        posed = np.asarray([r is None for r in reasons])
        poses[posed] = lidar_poses(cam_poses[frames[posed]], T_cam_velo)
        log.info("%s: poses from %s", name, path)

    times_file = seq_dir / "times.txt"
    if times_file.is_file():
        times_s = np.asarray([r[0] for r in read_number_rows(times_file)], dtype=np.float64)
        for k, fr in enumerate(frames):
            if fr >= len(times_s) and reasons[k] is None:
                reasons[k] = f"no row {fr} in {times_file.name} ({len(times_s)} rows)"
    if times_s is not None:
        t = np.nan_to_num(times_s[np.minimum(frames, len(times_s) - 1)])  # NaN: left out below
        stamps = np.rint(t * 1e6).astype(np.int64)
    else:
        stamps = frames * FRAME_PERIOD_US

    keep, skipped = leave_out(files, reasons, strict, name)
    if len(keep) == 0:
        raise DatasetError(f"{seq_dir}: none of the {len(files)} scans has a pose")
    return Session(
        name,
        "kitti",
        [files[i] for i in keep],
        stamps[keep],
        poses[keep],
        read_bin,
        strict=strict,
        skipped=skipped,
        traversal_gap_s=traversal_gap_s,
        root=root,
    )
