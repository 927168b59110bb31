"""Registration: ICP from a prior, FPFH + RANSAC fallback, acceptance checks; on real scans
(KITTI seq 09, BALM revisit) and on a synthetic scene with a known transform."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from toolkit.core.errors import ConfigError
from toolkit.core.geometry import invert, pose_error, pose_from_xyz_rpy, transform_points
from toolkit.datasets import open_session
from toolkit.datasets.scan import Scan
from toolkit.truth.registration import (
    Registration,
    RegistrationConfig,
    global_transform,
    point_cloud,
    register,
)

DEG = np.pi / 180


def scene(rng: np.random.Generator) -> np.ndarray:
    """A street-like cloud [N, 3]: ground, two facades, poles and boxes (planes in 3 axes)."""
    parts = [
        np.c_[rng.uniform(-30, 30, 8000), rng.uniform(-12, 12, 8000), np.zeros(8000)],
        np.c_[rng.uniform(-30, 30, 3000), np.full(3000, 12.0), rng.uniform(0, 8, 3000)],
        np.c_[rng.uniform(-30, 10, 3000), np.full(3000, -12.0), rng.uniform(0, 6, 3000)],
        np.c_[np.full(1500, 25.0), rng.uniform(-12, 12, 1500), rng.uniform(0, 5, 1500)],
    ]
    for cx, cy in [(-15, 4), (3, -6), (12, 7)]:  # parked-car sized boxes
        top = np.c_[rng.uniform(cx - 2, cx + 2, 600), rng.uniform(cy - 1, cy + 1, 600)]
        side = np.c_[np.full(400, cx - 2.0), rng.uniform(cy - 1, cy + 1, 400)]
        parts += [np.c_[top, np.full(600, 1.5)], np.c_[side, rng.uniform(0, 1.5, 400)]]
    return np.concatenate(parts)


def test_synthetic_scene_known_transform() -> None:
    # Source = the scene seen from a pose 0.6 m / 4 deg away; ICP from identity must return
    # exactly that pose (the clouds hold the same points, so the residual is ~0).
    target = scene(np.random.default_rng(0))
    truth = pose_from_xyz_rpy(0.5, -0.3, 0.05, 0.01, -0.01, 4 * DEG)
    source = transform_points(invert(truth), target)
    result = register(source, target)
    dt, dr = pose_error(result.transform, truth)
    assert result.accepted and result.method == "icp" and result.reason == ""
    assert dt < 0.01 and dr < 0.05 * DEG
    assert result.fitness > 0.95 and result.rmse < 0.05


def test_four_column_clouds_ignore_intensity() -> None:
    target = scene(np.random.default_rng(1))
    with_i = np.c_[target, np.random.default_rng(2).uniform(0, 255, len(target))]
    a, b = register(with_i, with_i), register(target, target)
    assert np.allclose(a.transform, b.transform) and a.fitness == b.fitness


def test_too_few_points_rejected_not_raised() -> None:
    tiny = np.random.default_rng(0).uniform(-1, 1, (20, 3))
    result = register(tiny, tiny)
    assert not result.accepted and "too few points" in result.reason


@pytest.mark.parametrize(
    ("source", "init", "match"),
    [
        (np.zeros((10, 2)), None, r"source: expected an \[N, 3\] or \[N, 4\]"),
        (np.full((10, 3), np.nan), None, "source: 10 non-finite points"),
        (np.zeros((10, 3)), np.eye(3), r"init must be a finite \[4, 4\]"),
    ],
)
def test_bad_inputs_raise(source: np.ndarray, init: np.ndarray | None, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        register(source, np.zeros((10, 3)), init)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("voxel_sizes_m", (), "voxel_sizes_m must be positive"),
        ("min_fitness", 1.5, r"min_fitness must be a number in \[0, 1\]"),
        ("check_distance_m", 0.0, "check_distance_m must be a number > 0"),
    ],
)
def test_bad_config_raises(field: str, value: object, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        RegistrationConfig(**{field: value})  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- real scans
@pytest.fixture(scope="module")
def kitti(shared_path: Callable[[str], Path]) -> tuple[Scan, Scan, np.ndarray]:
    """Frames 10 and 11 of KITTI 09 and the ground-truth T_10_11 = inv(T10) @ T11."""
    session = open_session(
        "kitti", shared_path("kitti09_seq09_f3_f10-14").parent, "kitti09_seq09_f3_f10-14"
    )
    names = [p.stem for p in session.paths]
    f10, f11 = session[names.index("000010")], session[names.index("000011")]
    return f10, f11, invert(f10.pose) @ f11.pose


@pytest.fixture(scope="module")
def balm(shared_path: Callable[[str], Path]) -> tuple[Scan, Scan]:
    """BALM revisit: scans 113 and 175, ~2.4 m apart, heading differs by ~85 deg."""
    session = open_session("pcd", shared_path("balm_realworld_subset"), "scans")
    names = [p.stem for p in session.paths]
    return session[names.index("full113")], session[names.index("full175")]


def within(result: Registration, truth: np.ndarray, metres: float, degrees: float) -> bool:
    dt, dr = pose_error(result.transform, truth)
    return bool(dt < metres and dr < degrees * DEG)


def test_kitti_consecutive_frames_from_identity(kitti: tuple[Scan, Scan, np.ndarray]) -> None:
    # KITTI's GT poses are accurate to a few cm; ICP matches them to ~1.4 cm / 0.06 deg.
    f10, f11, truth = kitti
    result = register(f11.points, f10.points, np.eye(4))
    assert result.accepted and result.method == "icp"
    assert within(result, truth, 0.05, 0.2)
    assert result.fitness > 0.8


def test_kitti_perturbed_prior_converges(kitti: tuple[Scan, Scan, np.ndarray]) -> None:
    f10, f11, truth = kitti
    prior = truth @ pose_from_xyz_rpy(0.8, 0.6, 0.0, 0.0, 0.0, 5 * DEG)  # 1 m, 5 deg off
    result = register(f11.points, f10.points, prior)
    assert result.accepted and result.method == "icp"
    assert within(result, truth, 0.05, 0.2)


def test_kitti_bad_prior_needs_global(kitti: tuple[Scan, Scan, np.ndarray]) -> None:
    f10, f11, truth = kitti
    prior = truth @ pose_from_xyz_rpy(8.0, 6.0, 0.0, 0.0, 0.0, 60 * DEG)  # 10 m, 60 deg off
    plain = register(f11.points, f10.points, prior, RegistrationConfig(global_fallback=False))
    assert not within(plain, truth, 1.0, 5.0)
    assert not plain.accepted and plain.reason.startswith("fitness")
    recovered = register(f11.points, f10.points, prior)
    assert recovered.method == "global+icp" and recovered.accepted
    assert recovered.prior_fitness == pytest.approx(plain.fitness)
    assert within(recovered, truth, 0.05, 0.2)


def test_balm_revisit_from_odometry_prior(balm: tuple[Scan, Scan]) -> None:
    # The poses are odometry grade: ICP refines them by a few cm; from identity (85 deg off)
    # plain ICP fails, and the global step lands on the same answer as ICP from the prior.
    s113, s175 = balm
    prior = invert(s175.pose) @ s113.pose
    refined = register(s113.points, s175.points, prior)
    assert refined.accepted and refined.method == "icp"
    assert within(refined, prior, 0.3, 2.0)  # the prior was close
    plain = register(s113.points, s175.points, np.eye(4), RegistrationConfig(global_fallback=False))
    assert not plain.accepted and not within(plain, refined.transform, 0.5, 5.0)
    recovered = register(s113.points, s175.points, np.eye(4))
    assert recovered.method == "global+icp" and recovered.accepted
    assert within(recovered, refined.transform, 0.02, 0.1)


def test_global_step_is_deterministic(balm: tuple[Scan, Scan]) -> None:
    # open3d's RANSAC draws from its global generator, which register seeds: two runs give the
    # same hypothesis bit for bit (ICP after it may differ in the last ulp: parallel sums).
    source, target = (point_cloud(s.points) for s in balm)
    first = global_transform(source, target, RegistrationConfig())
    assert np.array_equal(global_transform(source, target, RegistrationConfig()), first)
    other = global_transform(source, target, RegistrationConfig(seed=1))
    assert not np.array_equal(other, first)  # the seed is what makes them equal


def test_unrelated_cloud_rejected(kitti: tuple[Scan, Scan, np.ndarray]) -> None:
    # Uniform noise over the scene's volume: few points lie within 0.3 m of a surface. The
    # global step runs (and fails); fewer RANSAC draws only keep the test short.
    rng = np.random.default_rng(0)
    noise = np.c_[rng.uniform(-40, 40, (3000, 2)), rng.uniform(-2, 3, 3000)]
    result = register(noise, kitti[0].points, np.eye(4), RegistrationConfig(ransac_iterations=5000))
    assert result.prior_fitness < RegistrationConfig().global_below_fitness
    assert not result.accepted
    assert result.reason.startswith("fitness") and result.fitness < 0.2
