from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from diagnosis.evidence.learn_change import (
    ChangeNet,
    ChangeNetConfig,
    _batch,
    change_loss,
    load_change_net,
    object_crops,
    train_change_net,
    training_pairs,
)
from toolkit.core.errors import ConfigError
from toolkit.image.preprocess import open_stacks


def _unit(v: list[float]) -> torch.Tensor:
    return torch.tensor(v, dtype=torch.float32)[None, :, None, None].expand(1, 2, 2, 2).clone()


class TestLoss:
    def test_known_values(self) -> None:
        # Features on 2 x 2 cells of 2 x 2 pixels each; cell (0, 0) changed, the rest
        # unchanged and occupied. Same features: pull 0, push = margin (d = 0 < margin).
        occupied = torch.ones(1, 4, 4, dtype=torch.bool)
        changed = torch.zeros(1, 4, 4, dtype=torch.bool)
        changed[0, 0, 0] = True
        ignore = torch.zeros_like(changed)
        same = _unit([1.0, 0.0])
        loss, stats = change_loss(same, same, occupied, changed, ignore, 1.0, 0)
        assert stats["pull"] == 0.0 and loss.item() == pytest.approx(1.0)
        # Opposite unit vectors: d = |a - b|^2 = 4 everywhere; pull 4, push max(0, 1 - 4) = 0.
        loss, stats = change_loss(same, _unit([-1.0, 0.0]), occupied, changed, ignore, 1.0, 0)
        assert stats["pull"] == pytest.approx(4.0) and stats["push"] == 0.0

    def test_ignored_and_empty_cells_do_not_count(self) -> None:
        occupied = torch.zeros(1, 4, 4, dtype=torch.bool)
        occupied[0, 2:, 2:] = True  # one occupied cell, (1, 1)
        nothing = torch.zeros_like(occupied)
        a, b = _unit([1.0, 0.0]), _unit([1.0, 0.0])
        b[0, :, 0, 0] = torch.tensor([-1.0, 0.0])  # differs only on an empty cell
        _, stats = change_loss(a, b, occupied, nothing, nothing, 1.0, 0)
        assert stats["pull"] == 0.0


@pytest.fixture(scope="module")
def map_stack(tiny_stacks: Path):
    stacks = open_stacks(tiny_stacks)
    return stacks.stacks[stacks.map_session]


class TestPairs:
    def test_partners_come_from_another_traversal_nearby(self, map_stack) -> None:
        cfg = ChangeNetConfig(max_pair_m=3.0)
        a, p = training_pairs(map_stack, cfg)
        assert len(a) > 0 and len(a) == len(p)
        assert (map_stack.traversals[a] != map_stack.traversals[p]).all()
        assert (np.linalg.norm(map_stack.xy[a] - map_stack.xy[p], axis=1) <= 3.0).all()

    def test_self_pairs(self, map_stack) -> None:
        a, p = training_pairs(map_stack, ChangeNetConfig(pairs="self"))
        assert np.array_equal(a, p)

    def test_a_batch_marks_what_it_pasted(self, map_stack) -> None:
        cfg = ChangeNetConfig(nuisance=False)
        a, p = training_pairs(map_stack, cfg)
        rng = np.random.default_rng(0)
        crops = object_crops(map_stack.float_images(a[:20]), cfg.paste, rng)
        x, y, changed, ignore = _batch(map_stack, a[:6], p[:6], crops, cfg, rng)
        original = torch.from_numpy(map_stack.float_images(a[:6]))
        differs = (x != original).any(1)
        assert changed.any() and not (differs & ~(changed | ignore)).any()
        assert x.shape == y.shape == original.shape


def test_train_reuse_and_load(tiny_change_net: Path, tiny_change_config, map_stack) -> None:
    assert tiny_change_net.name == "change.safetensors" and tiny_change_net.is_file()
    before = tiny_change_net.stat().st_mtime_ns
    again = train_change_net(map_stack, tiny_change_config, tiny_change_net.parent)
    assert again == tiny_change_net and again.stat().st_mtime_ns == before  # reused
    net = load_change_net(tiny_change_net)
    assert isinstance(net, ChangeNet) and not net.training
    c, h, w = map_stack.shape
    out = net(torch.zeros(2, c, h, w))
    assert out.shape == (2, tiny_change_config.dim, h // 2, w // 2)


def test_training_separates_pasted_changes(tiny_change_net: Path, map_stack) -> None:
    # On fresh pairs (another seed than training's), the trained network puts pasted cells
    # further apart than unchanged ones, by more than the same network untrained does.
    cfg = ChangeNetConfig(nuisance=False)
    a, p = training_pairs(map_stack, cfg)
    rng = np.random.default_rng(123)
    crops = object_crops(map_stack.float_images(a[-30:]), cfg.paste, rng)
    x, y, changed, ignore = _batch(map_stack, a[:24], p[:24], crops, cfg, rng)
    occupied = (x.amax(1) > 0) | (y.amax(1) > 0)

    def gap(net: torch.nn.Module) -> float:
        with torch.no_grad():
            return change_loss(net(x), net(y), occupied, changed, ignore, 1.0, 0)[1]["gap"]

    trained = load_change_net(tiny_change_net)
    torch.manual_seed(0)
    untrained = ChangeNet(trained.config, trained.in_channels).eval()
    assert gap(trained) > gap(untrained) and gap(trained) > 0


def test_head_needs_a_localizer(map_stack, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="feature maps"):
        train_change_net(map_stack, ChangeNetConfig(backbone="head", steps=1), tmp_path / "h")
