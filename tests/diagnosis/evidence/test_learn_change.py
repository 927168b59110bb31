from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from diagnosis.evidence.learn_change import (
    LATE_FIELDS,
    ChangeNet,
    ChangeNetConfig,
    _batch,
    _jitter,
    change_loss,
    joint_inputs,
    joint_loss,
    load_change_net,
    object_crops,
    train_change_net,
    training_pairs,
    traversal_partners,
)
from toolkit.core.config import key_dict, to_dict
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
        assert len(a) > 0 and p.shape == (len(a), 1)
        assert (map_stack.traversals[a] != map_stack.traversals[p[:, 0]]).all()
        assert (np.linalg.norm(map_stack.xy[a] - map_stack.xy[p[:, 0]], axis=1) <= 3.0).all()

    def test_several_views_come_from_distinct_traversals(self) -> None:
        # five images on a line, traversals 0 0 1 2 1: image 0's nearest other-traversal
        # images are 2 (traversal 1, 2 m), 3 (traversal 2, 3 m), 4 (traversal 1 again: skipped)
        xy = np.array([[0.0, 0], [1, 0], [2, 0], [3, 0], [2.5, 0]])
        trav = np.array([0, 0, 1, 2, 1])
        got = traversal_partners(xy, trav, 3, 10.0)
        assert got[0].tolist() == [2, 3, -1]
        assert got[3].tolist() == [4, 1, -1]  # traversal 1 (0.5 m; image 2 skipped), 0 (2 m)
        assert traversal_partners(xy, trav, 3, 2.5)[0].tolist() == [2, -1, -1]  # within max_m
        assert traversal_partners(xy, trav, 1, 10.0)[:, 0].tolist() == [2, 2, 1, 4, 3]

    def test_views_on_the_tiny_world(self, map_stack) -> None:
        cfg = ChangeNetConfig(compare="joint", views=3, max_pair_m=3.0)
        a, p = training_pairs(map_stack, cfg)
        assert p.shape == (len(a), 3) and (p[:, 0] >= 0).all()
        nearest = training_pairs(map_stack, ChangeNetConfig(max_pair_m=3.0))
        assert np.array_equal(nearest[0], a) and np.array_equal(nearest[1][:, 0], p[:, 0])

    def test_self_pairs(self, map_stack) -> None:
        a, p = training_pairs(map_stack, ChangeNetConfig(pairs="self"))
        assert np.array_equal(a, p[:, 0])

    def test_a_batch_marks_what_it_pasted(self, map_stack) -> None:
        cfg = ChangeNetConfig(nuisance=False, compare="joint", views=3)
        a, p = training_pairs(map_stack, cfg)
        rng = np.random.default_rng(0)
        crops = object_crops(map_stack.float_images(a[:20]), cfg.paste, rng)
        x = _batch(map_stack, a[:6], p[:6], crops, cfg, rng)
        original = torch.from_numpy(map_stack.float_images(a[:6]))
        differs = (x.a != original).any(1)
        assert x.changed.any() and not (differs & ~(x.changed | x.ignore)).any()
        assert x.a.shape == original.shape and x.b.shape == (6, 3, *original.shape[1:])
        assert torch.equal(x.valid, torch.from_numpy(p[:6] >= 0))
        assert not x.b[~x.valid].any() and all(x.b[k, v].any() for k, v in x.valid.nonzero())


class TestJitter:
    def test_motions_stay_within_their_bounds(self) -> None:
        rng = np.random.default_rng(0)
        t = _jitter((50, 3), 0.3, 2.0, rng)
        assert t.shape == (50, 3, 4, 4)
        assert np.abs(t[..., :2, 3]).max() <= 0.3 and np.abs(t[..., :2, 3]).max() > 0.2
        yaw = np.rad2deg(np.arctan2(t[..., 1, 0], t[..., 0, 0]))
        assert np.abs(yaw).max() <= 2.0 and np.abs(yaw).max() > 1.5
        rot = t[..., :3, :3]
        assert np.allclose(rot @ np.swapaxes(rot, -1, -2), np.eye(3))  # rigid
        assert np.allclose(t[..., 2:, :], np.eye(4)[2:])  # in the sensor's plane
        assert np.allclose(_jitter((2,), 0.0, 0.0, rng), np.eye(4))

    def test_a_self_pair_is_warped_from_a_moved_pose(self, map_stack) -> None:
        cfg = ChangeNetConfig(pairs="self", nuisance=False, push=False)
        a, p = training_pairs(map_stack, cfg)
        still = _batch(map_stack, a[:6], p[:6], [], cfg, np.random.default_rng(0))
        assert torch.equal(still.a, still.b[:, 0])  # its own partner, unmoved
        moved_cfg = ChangeNetConfig(pairs="self", nuisance=False, push=False, jitter_m=1.5)
        moved = _batch(map_stack, a[:6], p[:6], [], moved_cfg, np.random.default_rng(0))
        assert torch.equal(moved.a, still.a) and not torch.equal(moved.b, still.b)
        # shifted in the sensor's frame: at most 1.5 m along each of its axes
        offset = np.linalg.norm(moved.poses[:, 0, :2, 3] - map_stack.poses[a[:6]][:, :2, 3], axis=1)
        assert (offset <= 1.5 * np.sqrt(2) + 1e-9).all() and offset.max() > 0.1


class TestJoint:
    def test_inputs_summarise_the_views_there_are(self) -> None:
        live = torch.zeros(1, 1, 2, 2)
        views = torch.tensor([[[[[1.0, 0.0], [0.0, 0.0]]], [[[3.0, 0.0], [2.0, 0.0]]],
                               [[[9.0, 9.0], [9.0, 9.0]]]]])  # fmt: skip
        valid = torch.tensor([[True, True, False]])  # the third view is padding
        free_live = torch.tensor([[[False, True], [False, False]]])
        free_views = torch.zeros(1, 3, 2, 2, dtype=torch.bool)
        free_views[0, 0, 1, 1] = free_views[0, 2] = True
        x = joint_inputs(live, views, (free_live, free_views), valid)
        assert x.shape == (1, 5, 2, 2)
        assert torch.equal(x[0, 1], torch.tensor([[2.0, 0.0], [1.0, 0.0]]))  # mean
        assert torch.equal(x[0, 2], torch.tensor([[3.0, 0.0], [2.0, 0.0]]))  # max
        assert torch.equal(x[0, 3], free_live[0].float())
        assert torch.equal(x[0, 4], torch.tensor([[0.0, 0.0], [0.0, 0.5]]))  # share free
        assert joint_inputs(live, views, None).shape == (1, 3, 2, 2)  # no visibility

    def test_loss_weighs_both_classes_equally(self) -> None:
        occupied = torch.ones(1, 4, 4, dtype=torch.bool)
        changed = torch.zeros_like(occupied)
        changed[0, 0, 0] = True  # cell (0, 0) of 2 x 2 cells
        nothing = torch.zeros_like(occupied)
        loss, stats = joint_loss(torch.zeros(1, 2, 2), occupied, changed, nothing)
        assert loss.item() == pytest.approx(2 * np.log(2))  # one changed, three unchanged
        logits = torch.tensor([[[5.0, -5.0], [-5.0, -5.0]]])  # right about every cell
        _, good = joint_loss(logits, occupied, changed, nothing)
        assert good["pull"] == pytest.approx(np.log1p(np.exp(-5.0)), rel=1e-5)
        assert good["push"] == pytest.approx(good["pull"], rel=1e-5)
        assert good["gap"] == pytest.approx(10.0)
        ignore = torch.zeros_like(occupied)
        ignore[0, 2:, 2:] = True  # a shadow cell counts as neither
        _, stats = joint_loss(
            torch.tensor([[[0.0, -5.0], [-5.0, 50.0]]]), occupied, changed, ignore
        )
        assert stats["pull"] == pytest.approx(np.log1p(np.exp(-5.0)), rel=1e-5)

    def test_refusals(self) -> None:
        with pytest.raises(ConfigError, match="backbone own"):
            ChangeNetConfig(compare="joint", backbone="head")
        with pytest.raises(ConfigError, match="views 1"):
            ChangeNetConfig(views=2)

    def test_earlier_keys_unchanged(self) -> None:
        # a features network trained before the joint fields keeps its run key
        key = key_dict(ChangeNetConfig(), LATE_FIELDS)
        assert not set(LATE_FIELDS) & set(key)
        assert key == {k: v for k, v in to_dict(ChangeNetConfig()).items() if k not in LATE_FIELDS}
        assert "compare" in key_dict(ChangeNetConfig(compare="joint"), LATE_FIELDS)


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
    batch = _batch(map_stack, a[:24], p[:24], crops, cfg, rng)
    x, y, changed, ignore = batch.a, batch.b[:, 0], batch.changed, batch.ignore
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
