"""Camera images -> an image stack: a folder of png/jpg files plus a pose CSV (CMU-Seasons-style).

Seed 002 trains and evaluates its descriptor on camera images (CMU Seasons, 256 x 256), so
the retrieval side takes a camera session as it takes a BEV one: as an :class:`ImageStack`
(C = 3, or 1 with ``grey``), written once, memory-mapped afterwards.

Pose CSV: one row per image, comma- or whitespace-separated, ``#`` comments and blank lines
ignored. Either a header row naming the columns (any order) or none (positional):

==========================  =================================================================
columns                     meaning
==========================  =================================================================
``name x y z qw qx qy qz``  position (m) and unit quaternion (Hamilton, scalar first) of the
                            camera pose
``name m00 m01 .. m23``     the pose as a 3 x 4 row-major matrix (12 numbers, KITTI-style)
``traversal`` (optional)    int; positional rows take it as a 9th / 14th column (default 0)
``stamp_us`` (optional)     int microseconds, header only (default: row order, 1 s apart)
==========================  =================================================================

``name`` is the image path relative to the folder. Poses are ``T_world_camera`` unless
``pose_direction = camera_from_world`` (CMU Seasons' and COLMAP's quaternions map world to
camera: a header ``name qw qx qy qz x y z`` plus that option reads CMU files when ``x y z`` is
the camera centre). ``camera_frame = optical`` (x right, y down, z forward; CMU, COLMAP,
OpenCV) is turned into the project's sensor frame (x forward, y left, z up), so ``yaws`` is
the viewing direction, as for LiDAR.

A bad image (missing, unreadable, of another size when none is configured) or a bad pose row
is logged by name, listed in ``meta.json`` under ``skipped`` and left out.
"""

from __future__ import annotations

import hashlib
import logging
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from scipy.spatial.transform import Rotation

from toolkit.core.config import param, to_dict
from toolkit.core.errors import DatasetError
from toolkit.core.runfolder import listing_digest, open_run
from toolkit.image.stacks import STACK_KIND, ImageStack, stack_key, write_stack

log = logging.getLogger(__name__)

QUAT_COLUMNS = ("x", "y", "z", "qw", "qx", "qy", "qz")
MATRIX_COLUMNS = tuple(f"m{r}{c}" for r in range(3) for c in range(4))
#: T_camera_body for the optical frame: body x (forward) = camera z, y (left) = -x, z (up) = -y.
R_OPTICAL_BODY = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


@dataclass(frozen=True)
class ImageFolderConfig:
    size: tuple[int, int] | None = param(
        None, "resize every image to (height, width) px; default: keep (all must agree)"
    )
    grey: bool = param(False, "store one grey channel (ITU-R 601 luma) instead of RGB")
    camera_frame: Literal["optical", "body"] = param(
        "optical", "pose frame: optical (x right, y down, z fwd) or body (x fwd, y left, z up)"
    )
    pose_direction: Literal["world_from_camera", "camera_from_world"] = param(
        "world_from_camera", "what the CSV pose maps: camera -> world (default) or the inverse"
    )

    def __post_init__(self) -> None:
        if self.size is not None and min(self.size) < 1:
            raise ValueError(f"size must be positive (height, width), got {self.size}")


@dataclass(frozen=True)
class PoseRows:
    """The usable rows of a pose CSV: ``names [N]``, ``poses`` float64 ``[N, 4, 4]``
    T_world_sensor (sensor = body frame), ``traversals``/``stamps`` int64 ``[N]``; ``bad``:
    (row text, reason) for rows left out."""

    names: list[str]
    poses: np.ndarray
    traversals: np.ndarray
    stamps: np.ndarray
    bad: list[tuple[str, str]]


def _split(line: str) -> list[str]:
    return [f for f in re.split(r"[,\s]+", line.strip()) if f]


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _pose(values: dict[str, float], config: ImageFolderConfig) -> np.ndarray:
    pose: np.ndarray = np.eye(4)
    if "qw" in values:
        q = np.array([values["qx"], values["qy"], values["qz"], values["qw"]])
        norm = np.linalg.norm(q)
        if not np.isfinite(norm) or abs(norm - 1.0) > 1e-3:
            raise ValueError(f"quaternion norm {norm:.6g} is not 1")
        pose[:3, :3] = Rotation.from_quat(q / norm).as_matrix()
        pose[:3, 3] = [values["x"], values["y"], values["z"]]
    else:
        pose[:3, :] = np.array([values[c] for c in MATRIX_COLUMNS]).reshape(3, 4)
        rot = pose[:3, :3]
        if not np.allclose(rot @ rot.T, np.eye(3), atol=1e-4):
            raise ValueError("the 3 x 3 block is not a rotation")
    if not np.isfinite(pose).all():
        raise ValueError("non-finite pose values")
    if config.pose_direction == "camera_from_world":
        pose = np.linalg.inv(pose)
    if config.camera_frame == "optical":
        pose[:3, :3] = pose[:3, :3] @ R_OPTICAL_BODY
    return pose


def read_pose_csv(path: str | Path, config: ImageFolderConfig | None = None) -> PoseRows:
    """Parse a pose CSV (module docstring); bad rows are returned in ``bad``, not raised."""
    config = config or ImageFolderConfig()
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: pose file not found")
    rows = [_split(s) for s in path.read_text().splitlines() if s.strip() and not s.startswith("#")]
    if not rows:
        raise DatasetError(f"{path}: no pose rows")
    columns: list[str] | None = None
    if len(rows[0]) > 1 and not _is_number(rows[0][1]):
        columns, rows = [c.lower() for c in rows[0]], rows[1:]
        pose_cols = MATRIX_COLUMNS if "m00" in columns else QUAT_COLUMNS
        missing = [c for c in ("name", *pose_cols) if c not in columns]
        if missing:
            raise DatasetError(
                f"{path}: header lacks column(s) {missing}; expected name and either "
                f"{' '.join(QUAT_COLUMNS)} or {' '.join(MATRIX_COLUMNS)}"
            )
    names: list[str] = []
    poses, traversals, stamps = [], [], []
    bad: list[tuple[str, str]] = []
    for i, fields in enumerate(rows):
        try:
            if columns is None:
                named = _positional(fields)
            elif len(fields) != len(columns):
                raise ValueError(f"{len(fields)} fields for {len(columns)} columns")
            else:
                named = dict(zip(columns, fields))
            numbers = {k: float(v) for k, v in named.items() if k != "name"}
            pose = _pose(numbers, config)
        except (ValueError, KeyError) as exc:
            bad.append((" ".join(fields), str(exc)))
            continue
        names.append(named["name"])
        poses.append(pose)
        traversals.append(int(numbers.get("traversal", 0)))
        stamps.append(int(numbers.get("stamp_us", i * 1_000_000)))
    return PoseRows(
        names,
        np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4),
        np.asarray(traversals, dtype=np.int64),
        np.asarray(stamps, dtype=np.int64),
        bad,
    )


def _positional(fields: list[str]) -> dict[str, str]:
    layouts = {
        8: QUAT_COLUMNS,
        9: (*QUAT_COLUMNS, "traversal"),
        13: MATRIX_COLUMNS,
        14: (*MATRIX_COLUMNS, "traversal"),
    }
    n = len(fields)
    if n not in layouts:
        raise ValueError(f"{n} fields; expected 8 or 9 (quaternion) or 13 or 14 (3 x 4 matrix)")
    return {"name": fields[0], **dict(zip(layouts[n], fields[1:]))}


def load_image(path: Path, config: ImageFolderConfig) -> np.ndarray:
    """uint8 ``[C, H, W]`` (C = 3, or 1 when grey), resized when ``config.size`` is set."""
    from PIL import Image

    with Image.open(path) as opened:
        img = opened.convert("L" if config.grey else "RGB")
    if config.size is not None:
        h, w = config.size
        img = img.resize((w, h), Image.Resampling.BILINEAR)  # antialiased when shrinking
    arr = np.asarray(img, dtype=np.uint8)
    return arr[None] if arr.ndim == 2 else arr.transpose(2, 0, 1)


def _fingerprint(folder: Path, poses: Path, names: list[str]) -> dict[str, Any]:
    """The pose file's content and the image list (names, sizes, modification times)."""
    digest = hashlib.sha256(poses.read_bytes())
    digest.update("\n".join(names).encode())
    return {
        "format": "images",
        "root": str(folder.resolve()),
        "poses": str(poses.resolve()),
        "scans": len(names),
        "digest": listing_digest([folder / name for name in names], digest),
    }


def read_image_folder(
    folder: str | Path,
    poses: str | Path,
    out: str | Path,
    config: ImageFolderConfig | None = None,
    *,
    session: str | None = None,
    overwrite: bool = False,
    progress: bool = True,
) -> ImageStack:
    """Write the image stack of a camera session at ``out`` (skipped when up to date).

    Args:
        folder: the images (``name`` in the pose CSV is relative to it).
        poses: the pose CSV (module docstring).
        config: size, channels and pose conventions.
        session: the stack's session name (default: the folder's name).
    Returns:
        The stack: uint8 ``[N, C, H, W]``, poses T_world_sensor (body frame), places -1
        until :meth:`ImageStack.set_places`.
    """
    config = config or ImageFolderConfig()
    folder, poses, out = Path(folder), Path(poses), Path(out)
    if not folder.is_dir():
        raise DatasetError(f"{folder}: image folder not found")
    rows = read_pose_csv(poses, config)
    params = {"images": to_dict(config)}
    source = {"session": session or folder.name, **_fingerprint(folder, poses, rows.names)}
    with open_run(
        out, STACK_KIND, stack_key(params), inputs=source, overwrite=overwrite,
        reads=[folder, poses],
    ) as run:  # fmt: skip
        if run.done:
            log.info("%s: up to date, skipped", out)
            return ImageStack(out)
        run.begin()
        _write_images(folder, poses, rows, out, config, params, source, progress)
        run.commit()
    return ImageStack(out)


def _write_images(
    folder: Path,
    poses: Path,
    rows: PoseRows,
    out: Path,
    config: ImageFolderConfig,
    params: dict[str, Any],
    source: dict[str, Any],
    progress: bool,
) -> None:
    skipped = [{"path": str(poses), "reason": f"row {text!r}: {why}"} for text, why in rows.bad]
    for entry in skipped:
        log.warning("skipping %s", entry["reason"])
    idx = write_stack(
        out,
        _readable(folder, rows, config, skipped, progress),
        len(rows.names),
        rows.poses,
        rows.stamps,
        rows.traversals,
        params=params,
        bev=None,
        source=source,
        meta=lambda idx: {"names": [rows.names[i] for i in idx], "skipped": skipped},
        empty=f"{folder}: none of the {len(rows.names)} listed images is readable",
    )
    log.info("%s: %d images, %d skipped", out, len(idx), len(skipped))


def _readable(
    folder: Path,
    rows: PoseRows,
    config: ImageFolderConfig,
    skipped: list[dict[str, str]],
    progress: bool,
) -> Iterator[tuple[int, np.ndarray]]:
    """``(row, uint8 [C, H, W])`` of every listed image that reads at the first one's size
    (the others are added to ``skipped``)."""
    from tqdm.auto import tqdm

    first: tuple[int, ...] | None = None
    for i, name in enumerate(tqdm(rows.names, desc="images", disable=not progress)):
        path = folder / name
        try:
            image = load_image(path, config)
        except (OSError, ValueError) as exc:  # PIL's UnidentifiedImageError is an OSError
            _skip(skipped, path, f"unreadable image ({exc})")
            continue
        first = first or image.shape
        if image.shape != first:
            size, want = f"{image.shape[1]} x {image.shape[2]}", f"{first[1]} x {first[2]}"
            _skip(skipped, path, f"size {size} differs from {want} (set size to resize)")
            continue
        yield i, image


def _skip(skipped: list[dict[str, str]], path: Path, reason: str) -> None:
    log.warning("skipping %s: %s", path, reason)
    skipped.append({"path": str(path), "reason": reason})
