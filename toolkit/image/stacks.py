"""Image stacks: a session rasterised once to BEV images on disk, so training and diagnosis
never re-rasterise.

Layout of one stack folder (a run folder, :mod:`toolkit.core.runfolder`)::

    images.npy     uint8 [N, C, H, W] memory-mapped (C = 1 for BEV; value = round(255 * MNTH))
    poses.npy      float64 [N, 4, 4] T_world_sensor
    table.csv      index, scan_index, stamp, traversal, x, y, z, yaw, place
    meta.json      version, the parameters that made it, the source session's fingerprint,
                   skipped scans, the place grid of the place column
    manifest.json  written last: the key (version, parameters), the source fingerprint and
                   every file's size/digest; a stack without a complete one is refused

A stack is rebuilt when its session changed: the poses as read (a changed ground-truth file),
the stamps, the scan list (each file's name, size and modification time), or when a scan it
skipped as unreadable reads now.

Quantising MNTH heights to 1/255 of the kept 1 m height band (~4 mm) keeps the stack 4x
smaller than float32 with no effect on the localizers.
"""

from __future__ import annotations

import csv
import hashlib
import logging
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from toolkit.core.config import from_dict
from toolkit.core.errors import DatasetError, ScanError
from toolkit.core.geometry import rpy_to_matrix, yaw_of
from toolkit.core.io import atomic_path, open_npy_memmap, read_json, write_json, write_text
from toolkit.core.runfolder import Overwrite, listing_digest, open_run, read_manifest
from toolkit.datasets.scan import Scan, Session, SkipReport
from toolkit.image.bev import BEVConfig, bev_record, mnth_image
from toolkit.image.places import PlaceTable
from toolkit.image.terrain import band_frame
from toolkit.learn.inputs import places_record

log = logging.getLogger(__name__)

STACK_VERSION = 2
STACK_KIND = "image stack"
TABLE_FIELDS = ("index", "scan_index", "stamp", "traversal", "x", "y", "z", "yaw", "place")


def level_points(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Rotate sensor-frame points ``[N, 4]`` by the pose's roll and pitch (heading kept).

    The BEV window must be horizontal for "height above ground" to mean the same thing on a
    slope; the papers assume negligible roll/pitch (seed 001 II-A), this removes the need.
    """
    rot = pose[:3, :3]
    level = rpy_to_matrix(0.0, 0.0, -float(yaw_of(pose))) @ rot  # = Ry(pitch) @ Rx(roll)
    out = points.copy()
    # einsum, not `@`: a [N, 3] x [3, 3] BLAS product spins BLAS threads for cores other work
    # holds (15 ms instead of 2 ms a 58k-point scan on the 2-core CI machine).
    xyz = np.einsum("ij,kj->ik", points[:, :3].astype(np.float64), level)
    out[:, :3] = xyz.astype(np.float32)
    return out


def scan_image(scan: Scan, bev: BEVConfig, gravity_align: bool = True) -> np.ndarray:
    """MNTH image float32 ``[H, W]`` of one scan (levelled by its pose first if asked; above
    its own terrain when ``bev.terrain_cell_m`` is set, :mod:`toolkit.image.terrain`)."""
    points = level_points(scan.points, scan.pose) if gravity_align else scan.points
    return mnth_image(band_frame(points, bev), bev)


def quantise(image: np.ndarray) -> np.ndarray:
    return np.rint(np.clip(image, 0.0, 1.0) * 255.0).astype(np.uint8)


def session_fingerprint(session: Session) -> dict[str, Any]:
    """What identifies a session's content: its poses (as read, so a changed ground-truth
    file shows), its stamps and its scan list (names, sizes, modification times)."""
    digest = hashlib.sha256(session.stamps.tobytes())
    digest.update(np.ascontiguousarray(session.poses, dtype=np.float64).tobytes())
    return {
        "format": session.format,
        "root": str(Path(session.root).resolve()) if session.root else None,
        "session": session.name,
        "scans": len(session),
        "digest": listing_digest(session.paths, digest),
    }


class ImageStack:
    """A preprocessed session (see the module docstring for the layout).

    Attributes:
        images: uint8 ``[N, C, H, W]`` memory map.
        poses: float64 ``[N, 4, 4]``; stamps, traversals, scan_index, places: ``[N]``.
        bev: the BEV parameters that made it (None for camera-image stacks).
        meta: the stack's ``meta.json``.
    """

    def __init__(self, path: str | Path) -> None:
        path = Path(path)
        self.manifest = read_manifest(path, STACK_KIND, "rerun `mapdiag preprocess`")
        self.path = path
        self.meta: dict[str, Any] = read_json(path / "meta.json")
        if self.meta.get("version") != STACK_VERSION:
            raise DatasetError(
                f"{path}: stack version {self.meta.get('version')} != {STACK_VERSION}; "
                "rerun preprocess with --overwrite"
            )
        self.images = np.load(path / "images.npy", mmap_mode="r", allow_pickle=False)
        self.poses = np.load(path / "poses.npy", allow_pickle=False)
        rows = read_table(path / "table.csv")
        self.stamps = rows["stamp"]
        self.traversals = rows["traversal"]
        self.scan_index = rows["scan_index"]
        self.places = rows["place"]
        if not (len(self.images) == len(self.poses) == len(self.stamps)):
            raise DatasetError(
                f"{path}: images ({len(self.images)}), poses ({len(self.poses)}) and table "
                f"({len(self.stamps)}) disagree in length"
            )
        bev = self.meta.get("bev")
        self.bev = from_dict(BEVConfig, bev) if bev else None
        self.session: str = self.meta["source"]["session"]

    def __len__(self) -> int:
        return len(self.images)

    def __repr__(self) -> str:
        n, c, h, w = self.images.shape
        return f"ImageStack({self.session}: {n} x {c}x{h}x{w}, {self.path})"

    @property
    def xy(self) -> np.ndarray:
        return self.poses[:, :2, 3]

    @property
    def yaws(self) -> np.ndarray:
        return yaw_of(self.poses)

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(C, H, W)`` of one image."""
        _, c, h, w = self.images.shape
        return int(c), int(h), int(w)

    def float_images(self, index: Sequence[int] | np.ndarray | slice) -> np.ndarray:
        """float32 ``[B, C, H, W]`` in ``[0, 1]``."""
        return np.asarray(self.images[index], dtype=np.float32) / 255.0

    def set_places(self, places: np.ndarray, table: PlaceTable | None = None) -> None:
        """Rewrite the table's place column (after the place table is known).

        ``table`` (the classes the ids refer to) is recorded in ``meta.json``, so a model
        made for another place grid is refused on these images. Nothing is written when the
        column and the grid are already these; otherwise the stack is recommitted.
        """
        places = np.asarray(places, dtype=np.int64)
        if places.shape != self.places.shape:
            raise ValueError(f"{len(places)} place labels for {len(self)} images")
        grid = places_record(table) if table is not None else self.meta.get("places")
        if np.array_equal(places, self.places) and grid == self.meta.get("places"):
            return
        key, inputs = self.manifest["key"], self.manifest.get("inputs")
        with open_run(self.path, STACK_KIND, key, inputs=inputs) as run:
            run.begin()
            self.places = places
            write_table(
                self.path / "table.csv",
                self.poses,
                self.stamps,
                self.traversals,
                self.scan_index,
                self.places,
            )
            self.meta = {**self.meta, "places": grid}
            write_json(self.path / "meta.json", self.meta)
            self.manifest = run.commit()

    @property
    def content(self) -> str:
        """What identifies this stack's content (for the keys of what is made from it)."""
        return str(self.manifest["content"])


def float_batches(
    stack: ImageStack, indices: Sequence[int] | np.ndarray, batch_size: int
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """``(chunk, float32 images [B, C, H, W])`` of stack images ``indices`` in order,
    ``batch_size`` at a time: the chunked read of every loop that runs a model over a
    stack's images (memory bounded by the batch, not the stack)."""
    for s in range(0, len(indices), batch_size):
        chunk = np.asarray(indices[s : s + batch_size])
        yield chunk, stack.float_images(chunk)


def read_table(path: Path) -> dict[str, np.ndarray]:
    with path.open() as f:
        rows = list(csv.DictReader(f))
    if rows and set(rows[0]) != set(TABLE_FIELDS):
        raise DatasetError(f"{path}: expected columns {TABLE_FIELDS}, got {tuple(rows[0])}")
    ints = ("index", "scan_index", "stamp", "traversal", "place")
    return {
        k: np.array([int(r[k]) if k in ints else float(r[k]) for r in rows]).astype(
            np.int64 if k in ints else np.float64
        )
        for k in TABLE_FIELDS
    }


def write_table(
    path: Path,
    poses: np.ndarray,
    stamps: np.ndarray,
    traversals: np.ndarray,
    scan_index: np.ndarray,
    places: np.ndarray,
) -> None:
    """Write ``table.csv`` (one row per image; the pose itself is in ``poses.npy``)."""
    yaws = yaw_of(poses)
    lines = [",".join(TABLE_FIELDS)]
    for i in range(len(stamps)):
        x, y, z = poses[i, :3, 3]
        lines.append(
            f"{i},{scan_index[i]},{stamps[i]},{traversals[i]},"
            f"{x:.4f},{y:.4f},{z:.4f},{yaws[i]:.6f},{places[i]}"
        )
    write_text(path, "\n".join(lines) + "\n")


def stack_params(bev: BEVConfig, gravity_align: bool, preset: str | None = None) -> dict[str, Any]:
    return {"bev": bev_record(bev), "gravity_align": gravity_align, "preset": preset}


def stack_key(params: dict[str, Any]) -> dict[str, Any]:
    """The run-folder key of a stack: what it is made with (its source is its input)."""
    return {"version": STACK_VERSION, "params": params}


def _fixed_scans(out_dir: Path, session: Session) -> list[Path]:
    """Scans the stack left out as unreadable that read now (fixed since)."""
    meta = read_json(out_dir / "meta.json")
    index = {p: i for i, p in enumerate(session.paths)}
    fixed = []
    for entry in meta.get("skipped", []):
        i = index.get(Path(entry["path"]))
        if i is None:
            continue
        try:
            session[i]
        except (ScanError, OSError, ValueError):
            continue
        fixed.append(session.paths[i])
    return fixed


def is_up_to_date(out_dir: Path, session: Session, params: dict[str, Any]) -> bool:
    """Whether ``out_dir`` holds a complete stack of ``session``'s current content made with
    ``params`` (read only: no lock taken, nothing written)."""
    try:
        manifest = read_manifest(out_dir, STACK_KIND)
    except DatasetError:
        return False
    same = manifest["key"] == stack_key(params) and manifest.get("inputs") == (
        session_fingerprint(session)
    )
    return same and not _fixed_scans(out_dir, session)


def build_stack(
    session: Session,
    out_dir: str | Path,
    bev: BEVConfig,
    *,
    gravity_align: bool = True,
    preset: str | None = None,
    overwrite: Overwrite = False,
    progress: bool = True,
) -> ImageStack:
    """Rasterise every readable scan of ``session`` into an image stack at ``out_dir``.

    Skips the work when ``out_dir`` holds a complete stack of the session's current content
    made with the same parameters; rebuilds it when the session changed (module docstring);
    a stack made with other parameters is refused unless ``overwrite`` (True: rebuild always;
    "stale": rebuild a stack of other parameters, keep an up-to-date one). A bad scan is logged,
    listed in ``meta.json`` and left out; places are ``-1`` until :meth:`ImageStack.set_places`.
    """
    out_dir = Path(out_dir)
    params = stack_params(bev, gravity_align, preset)
    source = session_fingerprint(session)
    with open_run(
        out_dir, STACK_KIND, stack_key(params), inputs=source, overwrite=overwrite,
        reads=sorted({Path(p).parent for p in session.paths}),
    ) as run:  # fmt: skip
        fixed = _fixed_scans(out_dir, session) if run.done else []
        if run.done and not fixed:
            log.info("%s: up to date, skipped", out_dir)
            return ImageStack(out_dir)
        for path in fixed:
            log.info("%s: %s reads now; rebuilding the stack", out_dir, path)
        run.begin()
        _write_stack(session, out_dir, bev, params, source, gravity_align, progress)
        run.commit()
    return ImageStack(out_dir)


def write_stack(
    out_dir: Path,
    images: Iterable[tuple[int, np.ndarray]],
    rows: int,
    poses: np.ndarray,
    stamps: np.ndarray,
    traversals: np.ndarray,
    *,
    params: dict[str, Any],
    bev: dict[str, Any] | None,
    source: dict[str, Any],
    meta: Callable[[np.ndarray], dict[str, Any]],
    empty: str,
) -> np.ndarray:
    """Write a stack's files at ``out_dir`` (inside its open run; module docstring), the one
    writer of BEV stacks (:func:`build_stack`) and camera stacks
    (:func:`toolkit.image.camera.read_image_folder`).

    Args:
        images: ``(row, uint8 [C, H, W])`` for each image kept, in row order, of ``rows``
            listed rows (the first image sets ``C, H, W``); rows it leaves out are skipped.
        poses, stamps, traversals: ``[rows]`` of every listed row.
        params, bev, source: ``meta.json``'s fields of those names.
        meta: the kept rows -> ``meta.json``'s further fields (after ``count``).
        empty: the error when no image is kept.

    Returns:
        int64 ``[K]`` the rows kept (the table's ``scan_index``; places ``-1``).
    """
    kept: list[int] = []
    with atomic_path(out_dir / "images.npy", suffix=".npy") as tmp:
        stack: np.memmap | None = None
        for i, image in images:
            if stack is None:
                stack = open_npy_memmap(tmp, np.uint8, (rows, *image.shape))
            stack[len(kept)] = image
            kept.append(i)
        if stack is None:
            raise DatasetError(empty)
        stack.flush()
        if len(kept) < rows:  # rewritten with the kept rows only
            kept_images = np.array(stack[: len(kept)])
            del stack
            np.save(tmp, kept_images, allow_pickle=False)
        else:
            del stack
    idx = np.asarray(kept, dtype=np.int64)
    with atomic_path(out_dir / "poses.npy", suffix=".npy") as tmp:
        np.save(tmp, poses[idx], allow_pickle=False)
    write_table(
        out_dir / "table.csv",
        poses[idx],
        stamps[idx],
        traversals[idx],
        idx,
        np.full(len(idx), -1, dtype=np.int64),
    )
    head = {"version": STACK_VERSION, "params": params, "bev": bev, "source": source}
    write_json(out_dir / "meta.json", {**head, "count": len(idx), **meta(idx)})
    return idx


def _rasterised(
    session: Session, bev: BEVConfig, gravity_align: bool, progress: bool
) -> Iterator[tuple[int, np.ndarray]]:
    """``(scan index, uint8 [1, H, W])`` of every readable scan of ``session``."""
    from tqdm.auto import tqdm

    with tqdm(total=len(session), desc=f"preprocess {session.name}", disable=not progress) as bar:
        for i, scan in session.iter_indexed():
            yield i, quantise(scan_image(scan, bev, gravity_align))[None]
            bar.update(1)


def _write_stack(
    session: Session,
    out_dir: Path,
    bev: BEVConfig,
    params: dict[str, Any],
    source: dict[str, Any],
    gravity_align: bool,
    progress: bool,
) -> None:
    def meta(_: np.ndarray) -> dict[str, Any]:
        # left out at opening (no pose) and while reading (known once every scan was read)
        return {"skipped": SkipReport.of(session).to_list(), "places": None}

    idx = write_stack(
        out_dir,
        _rasterised(session, bev, gravity_align, progress),
        len(session),
        session.poses,
        session.stamps,
        session.traversals,
        params=params,
        bev=bev_record(bev),
        source=source,
        meta=meta,
        empty=f"session {session.name}: no readable scan to preprocess",
    )
    log.info("%s: %d images, %d scan(s) skipped", out_dir, len(idx), SkipReport.of(session).total)
