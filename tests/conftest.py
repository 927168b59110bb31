"""Shared fixtures. Real LiDAR samples live outside the repository (their licences differ):
``<project>/../shared/data`` by default, or ``$MAPDIAG_SHARED_DATA``; tests that need them skip
with the reason when they are absent (a user's own checkout)."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import pytest

PROJECT_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("MAPDIAG_SHARED_DATA", PROJECT_ROOT.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real-data folder, or skip: the tests that use it need real sensor files."""
    if not SHARED_DATA.is_dir():
        pytest.skip(
            f"real data folder {SHARED_DATA} not found (set MAPDIAG_SHARED_DATA to a copy of "
            "shared/data to run the real-data tests)"
        )
    return SHARED_DATA


@pytest.fixture(scope="session")
def shared_path(shared_data: Path) -> Callable[[str], Path]:
    """``shared_path("kitti09_seq09_f3_f10-14")``: a path under the real-data folder, or skip."""

    def get(relative: str) -> Path:
        path = shared_data / relative
        if not path.exists():
            pytest.skip(f"real data {path} not found (shared/data is incomplete)")
        return path

    return get


def _simulate_tiny(root: Path, config: object = None) -> None:
    """The tiny world of seed 0 under ``root`` (skipped when complete); a world of an older
    simulator or configuration left there by an earlier test run is replaced (the folder
    belongs to the test run)."""
    from toolkit.core.errors import ConfigError
    from toolkit.sim import SimConfig, simulate

    cfg = config if isinstance(config, SimConfig) else None
    try:
        simulate(root, "tiny", seed=0, config=cfg, progress=False)
    except ConfigError:
        simulate(root, "tiny", seed=0, config=cfg, progress=False, overwrite=True)


@pytest.fixture(scope="session")
def tiny_world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny synthetic world and its image stacks, made once per test run.

    Shared by every xdist worker through a lock in the run's common temp folder, so the
    end-to-end tests and the notebooks all read one world.
    """
    from filelock import FileLock

    from toolkit.image.preprocess import preprocess

    shared = tmp_path_factory.getbasetemp().parent
    root = shared / "tiny-world"
    with FileLock(str(shared / "tiny-world.lock")):
        _simulate_tiny(root)
        preprocess(root, progress=False)  # skips up-to-date stacks
    return root


@pytest.fixture(scope="session")
def tiny_world_twice(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Path:
    """The tiny world with every query season driven twice (map maintenance needs an update
    half and an evaluation half), made once per test run; the plain tiny world when its
    preset already drives them twice."""
    from filelock import FileLock

    from toolkit.image.preprocess import preprocess
    from toolkit.sim.config import sim_config

    if sim_config("tiny").query_traversals >= 2:
        return Path(request.getfixturevalue("tiny_world"))
    shared = tmp_path_factory.getbasetemp().parent
    root = shared / "tiny-world-twice"
    with FileLock(str(shared / "tiny-world-twice.lock")):
        _simulate_tiny(root, sim_config("tiny", query_traversals=2))
        preprocess(root, progress=False)
    return root
