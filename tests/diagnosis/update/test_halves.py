"""The two halves of a new season: the update half and the held-out evaluation half."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from diagnosis.update.halves import split_halves
from tests.fixtures.update import NEW, FakeStack, two_drives
from tests.fixtures.update import update_command as _update
from toolkit.core.errors import DatasetError


class TestHalves:
    def test_known_split(self) -> None:
        h = split_halves(two_drives(), eval_traversals=1)  # type: ignore[arg-type]
        # traversal 0 = images 0..9, traversal 1 = 10..19; images 9 and 19 have no place
        assert h.update.tolist() == list(range(9))
        assert h.evaluate.tolist() == list(range(10, 19))
        assert (h.update_traversals, h.eval_traversals) == ((0,), (1,))

    def test_one_traversal_is_refused(self) -> None:
        once = FakeStack(np.zeros(5, int), np.zeros(5, int))
        with pytest.raises(DatasetError, match=r"driven 1 time.*--query-traversals 2"):
            split_halves(once)  # type: ignore[arg-type]

    def test_three_traversals_hold_out_the_last_two(self) -> None:
        s = FakeStack(np.repeat([0, 1, 2], 4), np.zeros(12, int))
        h = split_halves(s, eval_traversals=2)  # type: ignore[arg-type]
        assert h.update.tolist() == [0, 1, 2, 3] and h.evaluate.tolist() == list(range(4, 12))

    def test_check_unseen_names_a_leak(self) -> None:
        h = split_halves(two_drives())  # type: ignore[arg-type]
        with pytest.raises(ValueError, match="1 evaluation-half image"):
            h.check_unseen(np.array([0, 12]), "training")
        h.check_unseen(np.array([0, 5]), "training")


class TestUpdateCommand:
    def test_a_season_driven_once_is_refused(
        self, tiny_world: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
    ) -> None:
        from toolkit.image.preprocess import open_stacks

        stacks = tiny_world / "stacks" / "cpu"
        if len(np.unique(open_stacks(stacks).stacks[NEW].traversals)) > 1:
            pytest.skip("the tiny preset drives its query seasons more than once")
        rc = _update(stacks, tmp_path / "missing.safetensors", tmp_path / "upd")
        err = capsys.readouterr().err
        assert rc == 2 and len(err.strip().splitlines()) == 1
        assert "driven 1 time(s)" in err and "--query-traversals 2" in err
