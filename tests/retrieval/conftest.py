"""Fixtures of the retrieval tests."""

from __future__ import annotations

import pytest

from toolkit.image.stacks import ImageStack


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> ImageStack:
    """The descriptor tests' map stack (one per test module)."""
    from tests.synthetic import place_pattern_stack

    # 4 places x 6 images x 3 traversals; traversal 2 is the test split, 43 images train.
    return place_pattern_stack(
        tmp_path_factory.mktemp("desc") / "map", n_places=4, per_place=6, traversals=3
    )
