"""The one orchestration of an update step (select -> before -> update -> after)."""

from __future__ import annotations

import numpy as np

from diagnosis.update.selection import (
    SelectConfig,
)
from tests.fixtures.update import FakeStack, evidence_by_hand


class TestUpdateStep:
    """The one orchestration of an update (the command and every experiment arm)."""

    def test_select_then_before_then_update(self) -> None:
        from diagnosis.update.pipeline import Diagnosis, update_step

        halves, ev = evidence_by_hand()
        stack = FakeStack(np.repeat([0, 1], 5), np.array([0, 0, 1, 1, 1, 2, 2, 0, 1, 2]))
        calls: list[tuple[object, str]] = []

        def run(selection: object, name: str) -> np.ndarray:
            calls.append((None if selection is None else selection.indices.tolist(), name))  # type: ignore[attr-defined]
            return np.array([selection is not None] * 3)

        diagnosis = Diagnosis(stack, halves, ev)  # type: ignore[arg-type]
        cfg = SelectConfig(select="diagnosis", survey_fraction=2 / 7)
        step = update_step(diagnosis, cfg, run, name="arm")
        assert calls == [(None, "none"), ([3, 4], "arm")]  # before, then the update
        assert step.selection.indices.tolist() == [3, 4]
        assert step.before.tolist() == [False] * 3 and step.after.tolist() == [True] * 3
        calls.clear()
        known = np.array([True, False, True])
        step = update_step(diagnosis, cfg, run, name="again", before=known)
        assert calls == [([3, 4], "again")] and step.before is known  # not measured again
