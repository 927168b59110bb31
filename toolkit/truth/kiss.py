"""kiss-icp (PRBonn, Vizzo et al., RA-L 2023) as the local step of a pairwise registration.

kiss-icp is a LiDAR odometry: it registers each new frame to a voxel map of the frames before
it. Its core is independent of the odometry: a voxel hash map of the target, a double-voxelised
source, and robust point-to-point ICP with a Geman-McClure kernel ``sigma`` and correspondences
within ``3 sigma`` (``kiss_icp.kiss_icp.KissICP.register_frame``). :func:`kiss_transform` runs
exactly that core on one pair, as the named steps::

    target -> voxel hash map (voxel v, <= max_points_per_voxel points each; the map keeps the
              0.5 v downsample, as KissICP.register_frame does)
    source -> downsample at 0.5 v, then at 1.5 v (KissICP.voxelize)
    for sigma in kernels_m: align the source to the map from the current guess (3 sigma radius)

What is not used, and why: deskewing (a pair has no per-point timestamps here) and the adaptive
threshold (it learns ``sigma`` from the odometry's past model deviations; a pair has none, so
kiss-icp itself would start from its ``initial_threshold`` of 2 m: the first kernel). The later
kernels stand in for the threshold's shrinking once the motion model is settled.

kiss-icp is an optional peer: it is imported inside :func:`kiss_transform`, and a missing
package is one clear :class:`~toolkit.core.errors.ConfigError` saying how to install it.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from toolkit.core.config import check_fields, param
from toolkit.core.errors import ConfigError

#: What to run when the package is absent (the version requirements.lock pins).
INSTALL_HINT = "pip install kiss-icp==1.3.0"


@dataclass(frozen=True)
class KissConfig:
    """kiss-icp's knobs for one pair (its own defaults unless stated; metres)."""

    voxel_m: float = param(
        1.0, "voxel size of the map (kiss-icp's default: max range / 100 = 1 m at 100 m) [m]", "> 0"
    )
    kernels_m: tuple[float, ...] = param(
        (2.0, 0.5, 0.2),
        "robust kernel sigma per round (correspondences within 3 sigma); the first is "
        "kiss-icp's initial_threshold, the others its settled adaptive threshold [m]",
        "> 0",
    )
    max_points_per_voxel: int = param(20, "points kept per map voxel (kiss-icp's default)", ">= 1")
    max_range_m: float = param(100.0, "map points farther than this are dropped [m]", "> 0")
    max_iterations: int = param(
        500, "ICP iterations per round at most (kiss-icp's default)", ">= 1"
    )
    convergence: float = param(
        1e-4, "a round stops when the update's norm falls below this (kiss-icp's default)", "> 0"
    )
    threads: int = param(
        1, "TBB threads (0: all cores; 1: the same sums in the same order, deterministic)", ">= 0"
    )

    def __post_init__(self) -> None:
        check_fields(self)
        if not self.kernels_m:
            raise ConfigError("KissConfig.kernels_m needs at least one kernel")


def kiss_module() -> Any:
    """The ``kiss_icp`` package, or a :class:`ConfigError` naming how to install it."""
    try:
        return importlib.import_module("kiss_icp.pybind.kiss_icp_pybind")
    except ImportError as err:
        raise ConfigError(
            f"registration method 'kiss-icp' needs the kiss-icp package, which is not "
            f"importable ({err}); install it with `{INSTALL_HINT}` or choose method 'icp'"
        ) from err


def _points(pybind: Any, xyz: np.ndarray) -> Any:
    return pybind._Vector3dVector(np.ascontiguousarray(xyz, dtype=np.float64))


def orthonormal(transform: np.ndarray) -> np.ndarray:
    """``transform`` ``[4, 4]`` with its rotation projected onto SO(3) (nearest by SVD).

    Why: kiss-icp's Sophus aborts the whole process (no exception) on a rotation that is not
    orthogonal to ~1e-10, and dataset poses (KITTI's 12 printed digits) are off by ~1e-8.
    """
    out = np.array(transform, dtype=np.float64)
    u, _, vt = np.linalg.svd(out[:3, :3])
    rotation = u @ vt
    if np.linalg.det(rotation) < 0:  # a reflection is no rotation: flip the weakest axis
        u[:, -1] *= -1
        rotation = u @ vt
    out[:3, :3] = rotation
    out[3] = (0.0, 0.0, 0.0, 1.0)
    return out


def kiss_transform(
    source: np.ndarray, target: np.ndarray, init: np.ndarray, config: KissConfig | None = None
) -> np.ndarray:
    """``T_target_source`` refined by kiss-icp's registration from ``init`` (module steps).

    Args:
        source: float ``[N, 3]`` points, metres, source frame (finite).
        target: float ``[M, 3]`` points, metres, target frame (finite).
        init: float64 ``[4, 4]`` prior ``T_target_source``.
        config: :class:`KissConfig`.

    Returns:
        float64 ``[4, 4]`` ``T_target_source``.

    Raises:
        ConfigError: kiss-icp is not installed.
    """
    config = config or KissConfig()
    pybind = kiss_module()
    v = config.voxel_m
    voxel_map = pybind._VoxelHashMap(
        voxel_size=v,
        max_distance=config.max_range_m,
        max_points_per_voxel=config.max_points_per_voxel,
    )
    voxel_map._add_points(pybind._voxel_down_sample(_points(pybind, target), 0.5 * v))
    frame = pybind._voxel_down_sample(_points(pybind, source), 0.5 * v)
    src = pybind._voxel_down_sample(frame, 1.5 * v)
    registration = pybind._Registration(
        max_num_iterations=config.max_iterations,
        convergence_criterion=config.convergence,
        max_num_threads=config.threads,
    )
    transform = orthonormal(init)
    for sigma in config.kernels_m:
        transform = np.asarray(
            registration._align_points_to_map(
                points=src,
                voxel_map=voxel_map,
                initial_guess=transform,
                max_correspondance_distance=3.0 * sigma,
                kernel=sigma,
            ),
            dtype=np.float64,
        )
    return transform.copy()
