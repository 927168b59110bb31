"""The validation metric of descriptor training: recall@1 of L1 nearest-neighbour retrieval."""

from __future__ import annotations

import numpy as np
import pytest

from retrieval.validation import recall_at_1, validate
from toolkit.core.errors import DatasetError
from toolkit.image.stacks import ImageStack


def test_recall_at_1_known_values() -> None:
    # Queries at x = 0, 10, 100; database at x = 1 and 12. Query 0's nearest descriptor (L1)
    # is db 0, 1 m away: right. Query 1's is db 0 too (L1 0.1 vs 1.8), 9 m away: wrong,
    # though db 1 lies 2 m away. Query 2 has no database image within 5 m: left out.
    # Recall = 1 / 2 over 2 counted queries.
    qz = np.array([[0.0, 0.0], [0.0, 0.2], [1.0, 1.0]], dtype=np.float32)
    dz = np.array([[0.0, 0.1], [1.0, 1.0]], dtype=np.float32)
    qxy = np.array([[0.0, 0.0], [10.0, 0.0], [100.0, 0.0]])
    dxy = np.array([[1.0, 0.0], [12.0, 0.0]])
    assert recall_at_1(qz, qxy, dz, dxy, 5.0) == (0.5, 2)
    with pytest.raises(DatasetError, match="database is empty"):
        recall_at_1(qz, qxy, dz[:0], dxy[:0], 5.0)


def test_recall_at_1_leaves_out_the_query_traversal() -> None:
    # Query (traversal 0) at x = 0. Database: its own traversal's image at x = 1 (descriptor
    # identical: nearest) and traversal 1's images at x = 2 and 50. Without groups the
    # nearest (x = 1) is right. With groups x = 1 is out; the nearest left is x = 50 (L1 0.5
    # vs 0.9): wrong, though x = 2 is a positive. A traversal-1 query at x = 50 has only its
    # own traversal near it and is not counted.
    qz = np.array([[0.0], [5.0]], dtype=np.float32)
    dz = np.array([[0.0], [0.9], [0.5]], dtype=np.float32)
    qxy = np.array([[0.0, 0.0], [50.0, 0.0]])
    dxy = np.array([[1.0, 0.0], [2.0, 0.0], [50.0, 0.0]])
    assert recall_at_1(qz[:1], qxy[:1], dz, dxy, 5.0) == (1.0, 1)
    q_groups, db_groups = np.array([0, 1]), np.array([0, 1, 1])
    assert recall_at_1(qz, qxy, dz, dxy, 5.0, q_groups, db_groups) == (0.0, 1)
    with pytest.raises(ValueError, match="both query_groups and db_groups"):
        recall_at_1(qz, qxy, dz, dxy, 5.0, q_groups)


def test_validate_logs_the_monitor_sets_without_selecting_on_them(stack: ImageStack) -> None:
    import torch

    from retrieval.train import DescriptorData, DescriptorTraining
    from tests.fixtures.descriptor import tiny_config
    from toolkit.learn.training import Dist

    config = tiny_config(monitor_every=2)
    data = DescriptorData.from_stack(stack, config)
    task = DescriptorTraining(config, data, Dist())
    plain = validate(task.g, data, config, torch.device("cpu"))
    data.monitor = {"held-out": (stack, data.splits.test[::2])}
    out = validate(task.g, data, config, torch.device("cpu"))
    assert set(out) == {"val_recall1", "val_queries", "r1 held-out"}
    assert out["val_recall1"] == plain["val_recall1"]  # the monitor never changes selection
    assert 0.0 <= out["r1 held-out"] <= 1.0
