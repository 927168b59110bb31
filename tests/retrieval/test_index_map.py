"""retrieval.index_map: the map index of a stack (database split, calibration, files)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from retrieval.index import DescriptorIndex, IndexConfig
from retrieval.index_map import build_map_index
from retrieval.localizer import RetrievalLocalizer
from tests.fixtures.places import places_table
from tests.synthetic import place_pattern_stack
from toolkit.learn.splits import SplitConfig


def pooled(images: torch.Tensor) -> torch.Tensor:
    """A fixed stand-in for G: 8 x 8 average pooling, flattened, L2-normalised."""
    z = torch.nn.functional.adaptive_avg_pool2d(images, 8).flatten(1)
    return torch.nn.functional.normalize(z, dim=1)


class TestMapIndex:
    def test_build_calibrate_save_and_reload(self, tmp_path: Path) -> None:
        stack = place_pattern_stack(tmp_path / "stack", n_places=4, per_place=8, traversals=3)
        table = places_table(4)
        made = build_map_index(
            stack,
            pooled,
            table,
            tmp_path / "index",
            IndexConfig(kind="flat"),
            spacing_m=3.0,
            split=SplitConfig(test_traversals=1, val_fraction=0.2),
            k=10,
            progress=False,
        )
        index = made.index
        # Test traversal 2 and the validation images stay out of the database.
        assert not np.isin(index.traversals, [2]).any()
        assert len(index) < 2 * 4 * 8
        assert made.val_mean_entropy_nat == pytest.approx(0.3, abs=1e-3)
        again = DescriptorIndex.load(tmp_path / "index")
        assert again.header["temperature"] == pytest.approx(made.temperature)
        assert again.header["input_shape"] == [1, 32, 32] and again.header["k"] == 10
        loc = RetrievalLocalizer(
            pooled, again, table, stack.shape, k=10, temperature=again.header["temperature"]
        )
        test = np.flatnonzero(stack.traversals == 2)
        pdv = loc.predict(torch.from_numpy(stack.float_images(test)))
        # The synthetic places are distinct patterns: every held-out image ranks its place 1st.
        np.testing.assert_array_equal(pdv.argmax(1).numpy(), stack.places[test])
