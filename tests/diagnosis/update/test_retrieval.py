"""The retrieval database update: growth, stale items dropped (known answers)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from diagnosis.update.evaluate import retrieval_hits
from diagnosis.update.retrieval import IndexUpdateConfig, updated_index
from retrieval.index import build_index
from tests.fixtures.update import NEW, FakeStack
from tests.fixtures.update import update_command as _update


class TestDatabaseUpdate:
    def make(self) -> tuple[object, FakeStack]:
        rng = np.random.default_rng(0)
        poses = np.tile(np.eye(4), (5, 1, 1))
        poses[:, 0, 3] = [0.0, 10.0, 20.0, 30.0, 40.0]
        index = build_index(
            rng.random((5, 4)).astype(np.float32), poses, np.array([0, 0, 1, 1, 2]), session="WI"
        )
        stack = FakeStack(np.zeros(3, int), np.array([0, 1, 2]))  # new images at x = 0, 10, 20
        return index, stack

    def test_grows_and_finds_the_new_image(self) -> None:
        index, stack = self.make()
        z = np.full((1, 4), 5.0, np.float32)  # far from every old descriptor (all in [0, 1])
        grown = updated_index(index, z, stack, np.array([2]))  # type: ignore[arg-type]
        assert len(grown) == 6 and grown.item_sessions[-1] == "2012-03-31"
        assert grown.image_index[-1] == 2 and grown.places[-1] == 2
        np.testing.assert_allclose(grown.xy[-1], [20.0, 0.0])
        assert retrieval_hits(grown, z, np.array([[20.0, 0.0]]), 5.0).tolist() == [True]
        assert retrieval_hits(index, z, np.array([[20.0, 0.0]]), 5.0).tolist() == [False]

    def test_drop_stale_removes_the_map_items_there(self) -> None:
        index, stack = self.make()
        cfg = IndexUpdateConfig(drop_stale=True, drop_radius_m=5.0)
        z = np.zeros((2, 4), np.float32)
        grown = updated_index(index, z, stack, np.array([0, 2]), cfg)  # type: ignore[arg-type]
        # new images at x = 0 and 20 m remove the map items at 0 and 20 m (10, 30, 40 stay)
        assert len(grown) == 5
        assert sorted(grown.xy[grown.item_sessions == "WI", 0].tolist()) == [10.0, 30.0, 40.0]
        assert grown.header["update"] == {"new_session": "2012-03-31", "added": 2, "dropped": 2}


class TestUpdateCommand:
    def test_retrieval_update_grows_the_database(self, twice: Path, tmp_path: Path) -> None:
        from retrieval.descriptor import DescriptorConfig, build_descriptor
        from retrieval.index import DescriptorIndex
        from toolkit.core.config import to_dict
        from toolkit.core.io import read_json
        from toolkit.learn.checkpoint import save_checkpoint
        from toolkit.learn.splits import SplitConfig

        torch.manual_seed(0)
        arch = DescriptorConfig(width=8, dim=16, disc_width=8)
        header = {
            "kind": "descriptor",
            "architecture": to_dict(arch),
            "input_shape": [1, 128, 128],
            "config": {"split": to_dict(SplitConfig()), "database_spacing_m": 0.0},
        }
        ckpt = save_checkpoint(
            tmp_path / "desc" / "best.safetensors",
            {"model": build_descriptor(arch, 1).state_dict()},
            header,
        )
        out = tmp_path / "upd"
        rc = _update(
            twice, ckpt, out, "--localizer", "retrieval", "--select", "uniform", "--budget", "0.1"
        )
        assert rc == 0
        before = DescriptorIndex.load(out / "map-index")
        after = DescriptorIndex.load(out / "index")
        metrics = read_json(out / "metrics.json")
        assert len(after) == len(before) + metrics["images"]
        assert after.header["update"]["added"] == metrics["images"]
        assert (after.item_sessions == NEW).sum() == metrics["images"]
