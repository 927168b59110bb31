"""Writers of sessions in the readers' own formats, so a session made by mapdiag (pasted
changes, :mod:`toolkit.truth.paste`) is read back by :func:`toolkit.datasets.open_session`
unchanged. Scans are numbered ``000000``, ``000001``, ... in the order given (the readers pair
scan ``k`` with pose row ``k``); every file is written atomically.

- ``kitti`` (flat layout): ``<root>/<name>/velodyne/NNNNNN.bin`` float32 ``[N, 4]``,
  ``poses.txt`` (12 numbers a line: the 3x4 LiDAR pose), ``calib.txt`` with an identity
  ``Tr`` (the poses already are LiDAR poses: ``inv(Tr) @ P @ Tr = P``), ``times.txt`` [s].
- ``pcd``: ``<root>/<name>/NNNNNN.pcd`` (x, y, z, intensity float32, binary) and
  ``poses.txt`` in 4x4 blocks whose last row is ``[0, 0, 0, time_s]`` (BALM's layout).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from toolkit.core.errors import ConfigError
from toolkit.core.io import atomic_path, write_text


def _stamp_s(stamps_us: Sequence[int]) -> list[str]:
    return [f"{int(s) / 1e6:.6f}" for s in stamps_us]


def write_kitti(
    root: Path, name: str, clouds: Sequence[np.ndarray], poses: np.ndarray, stamps_us: Sequence[int]
) -> Path:
    """Write session ``name`` in KITTI's flat layout (module docstring); returns its folder."""
    folder = Path(root) / name
    for k, cloud in enumerate(clouds):
        with atomic_path(folder / "velodyne" / f"{k:06d}.bin", suffix=".bin") as tmp:
            np.ascontiguousarray(cloud, dtype="<f4").tofile(tmp)
    lines = [" ".join(f"{v:.9e}" for v in np.asarray(p)[:3, :].ravel()) for p in poses]
    write_text(folder / "poses.txt", "\n".join(lines) + "\n")
    write_text(
        folder / "calib.txt", "Tr: " + " ".join(f"{v:.1f}" for v in np.eye(4)[:3].ravel()) + "\n"
    )
    write_text(folder / "times.txt", "\n".join(_stamp_s(stamps_us)) + "\n")
    return folder


def write_pcd(
    root: Path, name: str, clouds: Sequence[np.ndarray], poses: np.ndarray, stamps_us: Sequence[int]
) -> Path:
    """Write session ``name`` as a PCD folder with a 4x4-block pose file; returns its folder."""
    import open3d as o3d  # heavy: imported on first use

    folder = Path(root) / name
    for k, cloud in enumerate(clouds):
        pc = o3d.t.geometry.PointCloud()
        cloud = np.asarray(cloud, dtype=np.float32)
        pc.point.positions = o3d.core.Tensor.from_numpy(np.ascontiguousarray(cloud[:, :3]))
        pc.point.intensity = o3d.core.Tensor.from_numpy(np.ascontiguousarray(cloud[:, 3:4]))
        with atomic_path(folder / f"{k:06d}.pcd", suffix=".pcd") as tmp:
            if not o3d.t.io.write_point_cloud(tmp, pc, write_ascii=False):
                raise OSError(f"{folder / f'{k:06d}.pcd'}: open3d could not write the cloud")
    rows = []
    for pose, t in zip(poses, _stamp_s(stamps_us)):
        p = np.asarray(pose, dtype=np.float64)
        rows += [",".join(f"{v:.9e}" for v in p[i]) for i in range(3)]
        rows.append(f"0,0,0,{t}")
    write_text(folder / "poses.txt", "\n".join(rows) + "\n")
    return folder


Writer = Callable[[Path, str, Sequence[np.ndarray], np.ndarray, Sequence[int]], Path]

#: format name -> writer; the formats mapdiag can write a session in.
WRITERS: dict[str, Writer] = {"kitti": write_kitti, "pcd": write_pcd}


def write_session(
    format: str,
    root: Path,
    name: str,
    clouds: Sequence[np.ndarray],
    poses: np.ndarray,
    stamps_us: Sequence[int],
) -> Path:
    """Write ``clouds`` (float32 ``[N_k, 4]``, sensor frame) with ``poses`` (``[S, 4, 4]``
    ``T_world_sensor``) and ``stamps_us`` as session ``name`` of ``format`` under ``root``.

    Raises:
        ConfigError: a format no writer exists for (the writable ones listed), or a count
            mismatch.
    """
    if format not in WRITERS:
        raise ConfigError(
            f"cannot write format {format!r}: writable formats are {sorted(WRITERS)} "
            "(convert the session to one of them first)"
        )
    if not len(clouds) == len(poses) == len(stamps_us):
        raise ConfigError(f"{len(clouds)} clouds, {len(poses)} poses, {len(stamps_us)} stamps")
    return WRITERS[format](root, name, clouds, np.asarray(poses), stamps_us)


__all__ = ["WRITERS", "write_kitti", "write_pcd", "write_session"]
