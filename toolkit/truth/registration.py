"""Rigid registration of two LiDAR clouds: point-to-plane ICP from a prior, global FPFH + RANSAC
when the prior is poor, and a fitness / RMSE check that rejects what did not align.

:func:`register` reads as its steps::

    clouds -> local registration from ``init`` (``method``: multi-scale point-to-plane ICP,
              or kiss-icp's robust point-to-point on a voxel map, :mod:`toolkit.truth.kiss`)
           -> check at the evaluation distance; poor?  FPFH + RANSAC (seeded) -> the same
              local step -> keep the better -> accept or reject (with the reason)

Why this shape: change ground truth from data (DESIGN "Ground truth and scoring") registers a
live scan to the map session with the dataset poses as prior; seed 000 refines its GPS prior by
RANSAC-based registration. Dataset poses are usually good enough for ICP alone (cheap, precise);
odometry-grade poses (BALM) or a wrong prior need the global step. A bad alignment must never
silently become ground truth, so every result says whether it was accepted and why not.

Fitness and RMSE are always measured the same way, whatever the method (ICP or kiss-icp): on the finest voxel
grid, the fraction of source points with a target point within ``check_distance_m`` and the RMSE
of those pairs (open3d ``evaluate_registration``). The ICP's own correspondence radius is
wider and would flatter a poor result.

open3d is imported inside the functions (nothing heavy at import time).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from toolkit.core.config import check_fields, param
from toolkit.core.errors import ConfigError
from toolkit.truth.kiss import KissConfig, kiss_module, kiss_transform

if TYPE_CHECKING:
    import open3d as o3d

log = logging.getLogger(__name__)

Method = Literal["icp", "global+icp", "kiss-icp", "global+kiss-icp"]
#: The local registration step a user picks (``RegistrationConfig.method``).
LocalMethod = Literal["icp", "kiss-icp"]
LOCAL_METHODS: tuple[LocalMethod, ...] = ("icp", "kiss-icp")


@dataclass(frozen=True)
class RegistrationConfig:
    """Every knob of :func:`register` (metres unless stated)."""

    method: Literal["icp", "kiss-icp"] = param(
        "icp",
        "local registration: icp (open3d point-to-plane, coarse to fine over voxel_sizes_m) or "
        "kiss-icp (the kiss-icp package's robust point-to-point on a voxel map; knobs: kiss)",
    )
    voxel_sizes_m: tuple[float, ...] = param(
        (1.0, 0.5, 0.25), "ICP voxel sizes, coarse to fine (one ICP run per scale) [m]", "> 0"
    )
    correspondence_factor: float = param(
        3.0, "ICP correspondence radius = this x the scale's voxel size", "> 0"
    )
    normal_factor: float = param(2.0, "normal estimation radius = this x the voxel size", "> 0")
    icp_iterations: int = param(30, "ICP iterations per scale", ">= 1")
    check_distance_m: float = param(
        0.3,
        "a source point is an inlier when a target point lies this close (fitness, RMSE) [m]",
        "> 0",
    )
    global_below_fitness: float = param(
        0.6,
        "run the global FPFH + RANSAC step when ICP from the prior scores below this fitness",
        "[0, 1]",
    )
    global_fallback: bool = param(True, "allow the global step (False: plain ICP from the prior)")
    global_voxel_m: float = param(1.0, "voxel size of the FPFH features and RANSAC [m]", "> 0")
    fpfh_factor: float = param(5.0, "FPFH feature radius = this x global_voxel_m", "> 0")
    global_max_points: int = param(
        10_000, "at most this many voxels per cloud enter FPFH matching (seeded subsample)", ">= 1"
    )
    ransac_iterations: int = param(100_000, "RANSAC iterations (open3d's default)", ">= 1")
    ransac_confidence: float = param(0.999, "RANSAC stops early at this confidence", "[0, 1]")
    seed: int = param(
        0, "seed of open3d's RANSAC (open3d.utility.random.seed): determinism", ">= 0"
    )
    min_fitness: float = param(0.5, "reject a registration whose fitness is below this", "[0, 1]")
    max_rmse_m: float = param(
        0.2, "reject a registration whose inlier RMSE exceeds this [m]", "> 0"
    )
    min_points: int = param(
        100, "reject when either cloud has fewer points after downsampling", ">= 0"
    )
    kiss: KissConfig = param(  # noqa: RUF009 (frozen, so sharing one is safe)
        KissConfig(), "kiss-icp's knobs (method kiss-icp only)"
    )

    def __post_init__(self) -> None:
        check_fields(self)
        if not self.voxel_sizes_m or min(self.voxel_sizes_m) <= 0:
            raise ConfigError(
                f"RegistrationConfig.voxel_sizes_m must be positive sizes, got {self.voxel_sizes_m}"
            )
        for name in ("correspondence_factor", "normal_factor", "check_distance_m"):
            if not getattr(self, name) > 0:
                raise ConfigError(
                    f"RegistrationConfig.{name} must be > 0, got {getattr(self, name)}"
                )
        if not (self.global_voxel_m > 0 and self.fpfh_factor > 0):
            raise ConfigError("RegistrationConfig.global_voxel_m and fpfh_factor must be > 0")
        for name in ("global_below_fitness", "min_fitness", "ransac_confidence"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(
                    f"RegistrationConfig.{name} must be in [0, 1], got {getattr(self, name)}"
                )
        if self.icp_iterations < 1 or self.ransac_iterations < 1:
            raise ConfigError("RegistrationConfig: iterations must be >= 1")
        if self.method not in LOCAL_METHODS:
            raise ConfigError(
                f"RegistrationConfig.method must be one of {list(LOCAL_METHODS)}, "
                f"got {self.method!r}"
            )
        if self.method == "kiss-icp":
            kiss_module()  # a missing package is a clear error now, not at the first scan


@dataclass(frozen=True)
class Registration:
    """The outcome of :func:`register`.

    Attributes:
        transform: float64 ``[4, 4]`` ``T_target_source`` (maps source points into the target
            frame); the best found even when rejected.
        fitness: fraction of (downsampled) source points with a target point within
            ``check_distance_m`` after alignment, in ``[0, 1]``.
        rmse: RMSE of those inlier pairs, metres (inf without inliers).
        method: ``"icp"`` / ``"kiss-icp"`` (the local step from the prior) or ``"global+icp"``
            / ``"global+kiss-icp"`` (FPFH + RANSAC, then the local step).
        accepted: passed the fitness / RMSE / size checks.
        reason: why it was rejected ("" when accepted).
        prior_fitness: fitness of ICP from the prior (tells whether the global step ran).
    """

    transform: np.ndarray
    fitness: float
    rmse: float
    method: Method
    accepted: bool
    reason: str = ""
    prior_fitness: float = field(default=float("nan"))


def _as_xyz(points: ArrayLike, name: str) -> np.ndarray:
    arr = np.asarray(points)
    if arr.ndim != 2 or arr.shape[1] not in (3, 4):
        raise ValueError(f"{name}: expected an [N, 3] or [N, 4] point array, got shape {arr.shape}")
    xyz = np.ascontiguousarray(arr[:, :3], dtype=np.float64)
    if not np.isfinite(xyz).all():
        raise ValueError(f"{name}: {int((~np.isfinite(xyz).all(axis=1)).sum())} non-finite points")
    return xyz


def point_cloud(points: ArrayLike) -> o3d.geometry.PointCloud:
    """An open3d cloud of ``[N, 3]`` or ``[N, 4]`` points (intensity dropped), float64."""
    import open3d as o3d

    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(_as_xyz(points, "points"))
    return cloud


def _with_normals(
    cloud: Any, voxel_m: float, config: RegistrationConfig, normals: bool = True
) -> Any:
    import open3d as o3d

    down = cloud.voxel_down_sample(voxel_m)
    if not normals:
        return down
    radius = config.normal_factor * voxel_m
    down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=30))
    return down


class _Pyramid:
    """The two clouds downsampled at every scale, built once per call; normals on the target
    only (point-to-plane ICP uses none of the source's: half the cost of a registration).
    kiss-icp voxelises the clouds itself, so for it only the finest scale (the check's) is built,
    without normals."""

    def __init__(self, source: Any, target: Any, config: RegistrationConfig) -> None:
        self.config = config
        self.source_xyz = np.asarray(source.points)
        self.target_xyz = np.asarray(target.points)
        kiss = config.method == "kiss-icp"
        sizes = (min(config.voxel_sizes_m),) if kiss else config.voxel_sizes_m
        self.scales = [
            (
                v,
                _with_normals(source, v, config, normals=False),
                _with_normals(target, v, config, normals=not kiss),
            )
            for v in sizes
        ]

    @property
    def finest(self) -> tuple[Any, Any]:
        _, src, tgt = min(self.scales, key=lambda s: s[0])
        return src, tgt

    def local(self, init: np.ndarray) -> np.ndarray:
        """The configured local step from ``init``; the final ``T_target_source``."""
        if self.config.method == "kiss-icp":
            return kiss_transform(self.source_xyz, self.target_xyz, init, self.config.kiss)
        return self.icp(init)

    def icp(self, init: np.ndarray) -> np.ndarray:
        """Point-to-plane ICP coarse to fine from ``init``; the final ``T_target_source``."""
        from open3d.pipelines import registration as reg

        transform = np.asarray(init, dtype=np.float64)
        for voxel_m, src, tgt in self.scales:
            result = reg.registration_icp(
                src,
                tgt,
                self.config.correspondence_factor * voxel_m,
                transform,
                reg.TransformationEstimationPointToPlane(),
                reg.ICPConvergenceCriteria(max_iteration=self.config.icp_iterations),
            )
            transform = np.asarray(result.transformation, dtype=np.float64).copy()
        return transform

    def evaluate(self, transform: np.ndarray) -> tuple[float, float]:
        """``(fitness, rmse)`` at ``check_distance_m`` on the finest scale."""
        from open3d.pipelines import registration as reg

        src, tgt = self.finest
        result = reg.evaluate_registration(src, tgt, self.config.check_distance_m, transform)
        rmse = float(result.inlier_rmse) if result.fitness > 0 else float("inf")
        return float(result.fitness), rmse


def global_transform(source: Any, target: Any, config: RegistrationConfig) -> np.ndarray:
    """``T_target_source`` from FPFH features matched by RANSAC (open3d), seeded.

    Why these settings: the usual open3d recipe (voxel v, normals at 2v, FPFH at 5v, mutual
    filter, edge-length 0.9 and distance 1.5v checkers). Matching 33-d features costs about
    quadratically in the voxel count (30 s for a 27k-voxel random cloud), hence the seeded cap
    ``global_max_points``. RANSAC's draws come from open3d's global
    generator, seeded here with ``config.seed``, so the result is the same on every call.
    """
    import open3d as o3d
    from open3d.pipelines import registration as reg

    v = config.global_voxel_m
    rng = np.random.default_rng(config.seed)
    features = []
    for cloud in (source, target):
        down = _with_normals(cloud, v, config)
        if len(down.points) > config.global_max_points:  # bounds the cost on huge or noisy clouds
            keep = np.sort(rng.choice(len(down.points), config.global_max_points, replace=False))
            down = down.select_by_index(keep.tolist())
        search = o3d.geometry.KDTreeSearchParamHybrid(radius=config.fpfh_factor * v, max_nn=100)
        features.append((down, reg.compute_fpfh_feature(down, search)))
    (src, src_f), (tgt, tgt_f) = features
    o3d.utility.random.seed(config.seed)
    result = reg.registration_ransac_based_on_feature_matching(
        src,
        tgt,
        src_f,
        tgt_f,
        True,
        1.5 * v,
        reg.TransformationEstimationPointToPoint(False),
        3,
        [
            reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
            reg.CorrespondenceCheckerBasedOnDistance(1.5 * v),
        ],
        reg.RANSACConvergenceCriteria(config.ransac_iterations, config.ransac_confidence),
    )
    return np.asarray(result.transformation, dtype=np.float64).copy()


def _verdict(fitness: float, rmse: float, config: RegistrationConfig) -> str:
    """Why a registration is rejected ("" if it is not)."""
    if fitness < config.min_fitness:
        return (
            f"fitness {fitness:.3f} < min_fitness {config.min_fitness:g} "
            f"(inliers within {config.check_distance_m:g} m)"
        )
    if rmse > config.max_rmse_m:
        return f"inlier rmse {rmse:.3f} m > max_rmse_m {config.max_rmse_m:g}"
    return ""


def register(
    source: ArrayLike,
    target: ArrayLike,
    init: ArrayLike | None = None,
    config: RegistrationConfig | None = None,
) -> Registration:
    """Align ``source`` to ``target``, starting from the prior ``init``.

    Args:
        source: ``[N, 3]`` or ``[N, 4]`` points (x, y, z[, ignored]), metres, source frame.
        target: ``[M, 3]`` or ``[M, 4]`` points, metres, target frame.
        init: float64 ``[4, 4]`` prior ``T_target_source`` (e.g. ``inv(T_world_target) @
            T_world_source`` from dataset poses); identity if None.
        config: knobs (:class:`RegistrationConfig`); defaults suit 10-100k point outdoor scans.

    Returns:
        :class:`Registration` (``transform`` = refined ``T_target_source``). A poor result is
        returned with ``accepted=False`` and the reason, never raised.

    Raises:
        ValueError: bad shapes, non-finite points or a bad ``init``.
    """
    config = config or RegistrationConfig()
    src_xyz, tgt_xyz = _as_xyz(source, "source"), _as_xyz(target, "target")
    prior = np.eye(4) if init is None else np.asarray(init, dtype=np.float64)
    if prior.shape != (4, 4) or not np.isfinite(prior).all():
        raise ValueError(f"init must be a finite [4, 4] transform, got shape {prior.shape}")
    src, tgt = point_cloud(src_xyz), point_cloud(tgt_xyz)
    pyramid = _Pyramid(src, tgt, config)
    fine_src, fine_tgt = pyramid.finest
    if min(len(fine_src.points), len(fine_tgt.points)) < config.min_points:
        sizes = (len(fine_src.points), len(fine_tgt.points))
        reason = f"too few points after downsampling (source, target) = {sizes}"
        return Registration(prior, 0.0, float("inf"), config.method, False, reason)

    transform = pyramid.local(prior)
    fitness, rmse = pyramid.evaluate(transform)
    prior_fitness = fitness
    method: Method = config.method
    if config.global_fallback and fitness < config.global_below_fitness:
        log.debug("%s from the prior: fitness %.3f; trying FPFH + RANSAC", method, fitness)
        candidate = pyramid.local(global_transform(src, tgt, config))
        cand_fitness, cand_rmse = pyramid.evaluate(candidate)
        if (cand_fitness, -cand_rmse) > (fitness, -rmse):
            transform, fitness, rmse = candidate, cand_fitness, cand_rmse
            method = "global+kiss-icp" if config.method == "kiss-icp" else "global+icp"
    reason = _verdict(fitness, rmse, config)
    return Registration(
        transform,
        fitness,
        rmse,
        method,
        not reason,
        reason,
        prior_fitness,  # type: ignore[arg-type]
    )
