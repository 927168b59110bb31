"""The maintenance study runs a pair only where the new season was driven often enough."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from diagnosis.update.study import driven_twice


def test_driven_twice_counts_traversals_beyond_the_evaluation_half() -> None:
    stacks = SimpleNamespace(
        stacks={"once": SimpleNamespace(traversals=np.zeros(4, int)),
                "twice": SimpleNamespace(traversals=np.array([0, 0, 1, 1]))}
    )  # fmt: skip
    assert driven_twice(stacks, "twice") and not driven_twice(stacks, "once")  # type: ignore[arg-type]
    # two held-out traversals need a third one to update from
    assert not driven_twice(stacks, "twice", eval_traversals=2)  # type: ignore[arg-type]
