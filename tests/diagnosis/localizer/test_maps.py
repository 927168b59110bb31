"""A session's map localizer: the split of a session driven once, and the files it needs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from diagnosis.localizer.maps import load_localizer, single_traversal_split
from toolkit.core.errors import ConfigError
from toolkit.learn.splits import SplitConfig


def test_a_session_driven_once_holds_out_no_test_traversal() -> None:
    split = SplitConfig(test_traversals=1)
    assert single_traversal_split(split, np.zeros(5, int)).test_traversals == 0
    assert single_traversal_split(split, np.array([0, 0, 1])) is split  # driven twice: unchanged


def test_the_retrieval_localizer_needs_its_index(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="needs --index and the stacks' places.csv"):
        load_localizer("retrieval", tmp_path / "desc.safetensors", index=tmp_path / "index")
