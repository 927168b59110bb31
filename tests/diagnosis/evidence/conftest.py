"""Change networks trained on the tiny world's map season, once per test session (the tests
that use them only read them)."""

from __future__ import annotations

from pathlib import Path

import pytest

#: small enough to train in a few seconds on the tiny world
TINY_NET = {"steps": 25, "batch": 4, "channels": 8, "dim": 8, "donors": 40}


@pytest.fixture(scope="session")
def tiny_change_config():
    from diagnosis.evidence.learn_change import ChangeNetConfig
    from toolkit.core.config import from_dict

    return from_dict(ChangeNetConfig, TINY_NET)


@pytest.fixture(scope="session")
def tiny_change_net(
    tiny_stacks: Path, tiny_change_config, tmp_path_factory: pytest.TempPathFactory
) -> Path:
    from diagnosis.evidence.learn_change import train_change_net
    from toolkit.image.preprocess import open_stacks

    stacks = open_stacks(tiny_stacks)
    config = tiny_change_config
    return train_change_net(
        stacks.stacks[stacks.map_session], config, tmp_path_factory.mktemp("change-net")
    )


@pytest.fixture(scope="session")
def tiny_joint_net(tiny_stacks: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A joint change network (reads a live image and its map views together) on the tiny
    world's map season."""
    from diagnosis.evidence.learn_change import ChangeNetConfig, train_change_net
    from toolkit.core.config import from_dict
    from toolkit.image.preprocess import open_stacks

    stacks = open_stacks(tiny_stacks)
    config = from_dict(ChangeNetConfig, {**TINY_NET, "compare": "joint", "views": 3, "steps": 40})
    return train_change_net(
        stacks.stacks[stacks.map_session], config, tmp_path_factory.mktemp("joint-net")
    )
