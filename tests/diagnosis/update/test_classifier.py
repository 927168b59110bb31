"""The classifier update, end to end on the tiny world (``mapdiag update``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from diagnosis.update.halves import split_halves
from tests.fixtures.update import NEW
from tests.fixtures.update import update_command as _update


class TestUpdateCommand:
    def test_classifier_update_end_to_end(
        self, twice: Path, base_classifier: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
    ) -> None:
        from diagnosis.localizer.classifier import ClassifierLocalizer
        from diagnosis.update.classifier import ClassifierUpdater
        from diagnosis.update.evaluate import localized
        from toolkit.core.io import read_json
        from toolkit.image.preprocess import open_stacks

        out = tmp_path / "upd"
        assert _update(twice, base_classifier, out, "--budget", "0.2", "--select", "diagnosis") == 0
        assert "diagnosis at 20%" in capsys.readouterr().out
        stack = open_stacks(twice).stacks[NEW]
        halves = split_halves(stack)
        metrics, sel = read_json(out / "metrics.json"), read_json(out / "selection.json")
        assert metrics["images"] == len(sel["indices"]) == round(0.2 * len(halves.update))
        chosen = np.array(sel["indices"])
        assert np.isin(chosen, halves.update).all() and not np.isin(chosen, halves.evaluate).any()
        assert (stack.traversals[chosen] == 0).all()  # the update traversal only
        # the diagnosis spent the budget where the map fails (failure alone: no other maps and
        # no change maps were given), so its worst place is among those re-surveyed
        ev = sel["evidence"]
        assert ev["sources"] == ["failure"]
        worst = ev["places"][int(np.argmax(ev["failure"]))]
        assert worst in sel["places"]
        updated = ClassifierLocalizer.load(out / "classifier" / "last.safetensors", "cpu")
        hits = localized(updated, stack, halves.evaluate)
        after = hits.mean()
        assert after == pytest.approx(metrics["after"])
        # the head-only update answers from cached body features exactly as the whole network
        updater = ClassifierUpdater(open_stacks(twice), base_classifier)
        last = out / "classifier" / "last.safetensors"
        assert np.array_equal(updater.localized(last, NEW, halves.evaluate), hits)
        assert after > 2.0 / len(updated.places)  # far above chance
        assert after >= metrics["before"] - 0.05  # 20% of a new season does not make it worse
        # a rerun of the same configuration reuses the run; another configuration is refused
        assert _update(twice, base_classifier, out, "--budget", "0.2", "--select", "diagnosis") == 0
        assert _update(twice, base_classifier, out, "--budget", "0.4") == 2
        assert "different configuration" in capsys.readouterr().err
