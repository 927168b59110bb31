"""kiss-icp as the local registration step: a known rigid transform is recovered by both
methods (hand-made room, a real KITTI scan); the config and the CLI flag pick the method; a
missing package is one clear error; the rotation fix that keeps Sophus from aborting."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import toolkit.truth.registration as registration
from toolkit.core.config import add_arguments, from_args, from_dict
from toolkit.core.errors import ConfigError
from toolkit.core.geometry import invert, pose_error, pose_from_xyz_rpy, transform_points
from toolkit.datasets import open_session
from toolkit.truth.groundtruth import GroundTruthConfig
from toolkit.truth.kiss import KissConfig, kiss_transform, orthonormal
from toolkit.truth.registration import LOCAL_METHODS, RegistrationConfig, register

DEG = np.pi / 180
PYBIND = "kiss_icp.pybind.kiss_icp_pybind"


def room(rng: np.random.Generator) -> np.ndarray:
    """A 40 x 24 m courtyard [N, 3]: floor, four walls of different heights, six pillars
    (surfaces facing all three axes, so no direction of the transform is unobservable)."""
    floor = np.c_[rng.uniform(-20, 20, (9000, 2)) * (1, 0.6), np.zeros(9000)]
    walls = [
        np.c_[rng.uniform(-20, 20, 2500), np.full(2500, 12.0), rng.uniform(0, 6, 2500)],
        np.c_[rng.uniform(-20, 20, 2500), np.full(2500, -12.0), rng.uniform(0, 3, 2500)],
        np.c_[np.full(2000, 20.0), rng.uniform(-12, 12, 2000), rng.uniform(0, 9, 2000)],
        np.c_[np.full(2000, -20.0), rng.uniform(-12, 12, 2000), rng.uniform(0, 4, 2000)],
    ]
    pillars = []
    for cx, cy in [(-12, 5), (-4, -7), (2, 3), (9, -4), (14, 8), (-16, -3)]:
        a = rng.uniform(0, 2 * np.pi, 500)
        pillars.append(np.c_[cx + 0.4 * np.cos(a), cy + 0.4 * np.sin(a), rng.uniform(0, 5, 500)])
    return np.concatenate([floor, *walls, *pillars])


TRUTH = pose_from_xyz_rpy(0.6, -0.4, 0.05, 0.01, -0.01, 4 * DEG)  # T_target_source


@pytest.mark.parametrize("method", LOCAL_METHODS)
def test_room_known_transform_recovered(method: str) -> None:
    # The source is the room seen from TRUTH (the same points): from identity (0.7 m, 4 deg
    # off) either local step must return TRUTH to within 2 cm / 0.1 deg, and the check passes.
    target = room(np.random.default_rng(0))
    source = transform_points(invert(TRUTH), target)
    result = register(source, target, None, RegistrationConfig(method=method))  # type: ignore[arg-type]
    dt, dr = pose_error(result.transform, TRUTH)
    assert result.accepted and result.method == method
    assert dt < 0.02 and dr < 0.1 * DEG
    assert result.fitness > 0.95


@pytest.mark.parametrize("method", LOCAL_METHODS)
def test_real_kitti_scan_known_transform(method: str, shared_path: Callable[[str], Path]) -> None:
    # A real HDL-64E scan (KITTI 09 frame 10) against itself moved by TRUTH, prior 1 m / 5 deg
    # further off: both recover TRUTH (same points, so only the method's precision is left).
    folder = shared_path("kitti09_seq09_f3_f10-14")
    scan = open_session("kitti", folder.parent, folder.name)[1].points[:, :3].astype(np.float64)
    source = transform_points(invert(TRUTH), scan)
    prior = TRUTH @ pose_from_xyz_rpy(0.8, 0.6, 0.0, 0.0, 0.0, 5 * DEG)
    config = RegistrationConfig(method=method, global_fallback=False)  # type: ignore[arg-type]
    result = register(source, scan, prior, config)
    dt, dr = pose_error(result.transform, TRUTH)
    assert result.accepted and dt < 0.03 and dr < 0.1 * DEG


def test_kiss_is_deterministic_and_honours_init() -> None:
    target = room(np.random.default_rng(1))
    source = transform_points(invert(TRUTH), target)
    first = kiss_transform(source, target, np.eye(4))
    assert np.array_equal(kiss_transform(source, target, np.eye(4)), first)
    # Started at the answer, it stays there (a fixed point of the robust ICP).
    dt, dr = pose_error(kiss_transform(source, target, TRUTH), TRUTH)
    assert dt < 0.01 and dr < 0.05 * DEG


def test_method_selects_the_local_step(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[np.ndarray] = []

    def fake(source: Any, target: Any, init: np.ndarray, config: KissConfig) -> np.ndarray:
        calls.append(init)
        return np.asarray(init)

    monkeypatch.setattr(registration, "kiss_transform", fake)
    target = room(np.random.default_rng(2))
    icp = register(target, target, None, RegistrationConfig())
    assert icp.method == "icp" and calls == []
    kiss = register(target, target, None, RegistrationConfig(method="kiss-icp"))
    assert kiss.method == "kiss-icp" and len(calls) == 1 and kiss.accepted


def test_config_dict_and_flag_pick_kiss() -> None:
    config = from_dict(GroundTruthConfig, {"registration": {"method": "kiss-icp"}})
    assert config.registration.method == "kiss-icp"
    assert RegistrationConfig().method == "icp"  # the default: no existing result changes
    parser = argparse.ArgumentParser()
    add_arguments(parser, GroundTruthConfig, prefix="truth_")
    args = parser.parse_args(
        ["--truth-registration-method", "kiss-icp", "--truth-registration-kiss-voxel-m", "0.5"]
    )
    picked = from_args(GroundTruthConfig, args, prefix="truth_")
    assert picked.registration.method == "kiss-icp" and picked.registration.kiss.voxel_m == 0.5
    with pytest.raises(SystemExit):  # argparse names the valid choices
        parser.parse_args(["--truth-registration-method", "gicp"])


def test_bad_method_and_kernels_raise() -> None:
    with pytest.raises(ConfigError, match=r"method must be one of \['icp', 'kiss-icp'\]"):
        RegistrationConfig(method="gicp")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="kernels_m needs at least one kernel"):
        KissConfig(kernels_m=())
    with pytest.raises(ConfigError, match="voxel_m must be a number > 0"):
        KissConfig(voxel_m=0.0)


def test_missing_package_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, PYBIND, None)  # import of it now raises ImportError
    with pytest.raises(ConfigError, match=r"needs the kiss-icp package.*pip install kiss-icp"):
        RegistrationConfig(method="kiss-icp")
    with pytest.raises(ConfigError, match="choose method 'icp'"):
        kiss_transform(np.zeros((10, 3)), np.zeros((10, 3)), np.eye(4))
    assert RegistrationConfig().method == "icp"  # ICP never needs the package


def test_orthonormal_fixes_rounded_rotations() -> None:
    # KITTI prints 12 digits: a rotation off by 1e-8 made Sophus abort the process.
    rotation = pose_from_xyz_rpy(1.0, 2.0, 3.0, 0.1, -0.2, 0.3)
    noisy = rotation.copy()
    noisy[:3, :3] += 1e-8 * np.random.default_rng(0).standard_normal((3, 3))
    fixed = orthonormal(noisy)
    assert np.allclose(fixed[:3, :3] @ fixed[:3, :3].T, np.eye(3), atol=1e-14)
    assert np.linalg.det(fixed[:3, :3]) == pytest.approx(1.0, abs=1e-14)
    assert np.allclose(fixed, rotation, atol=1e-7)  # the nearest rotation: the clean one
    assert np.array_equal(fixed[:3, 3], noisy[:3, 3]) and np.array_equal(fixed[3], [0, 0, 0, 1])
    result = kiss_transform(room(np.random.default_rng(3)), room(np.random.default_rng(3)), noisy)
    assert np.isfinite(result).all()  # no abort
