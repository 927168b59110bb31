"""Checkpoints (issue 15): non-finite weights are never loaded, and a checkpoint of an unfinished
run says so wherever it is used. A toy task drives :func:`toolkit.learn.training.fit` in
milliseconds."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import torch

from tests.fixtures.training import NAN, Toy, run
from toolkit.learn.checkpoint import (
    CheckpointError,
    load_checkpoint,
    load_weights_file,
    save_checkpoint,
)
from toolkit.learn.training import check_trained


class TestDivergence:
    def test_a_checkpoint_of_non_finite_weights_is_refused(self, tmp_path: Path) -> None:
        """A NaN checkpoint (written before this check) is not loaded as a model."""
        path = tmp_path / "nan.safetensors"
        save_checkpoint(path, {"model": {"w": torch.full((2,), NAN)}}, {"kind": "toy"})
        with pytest.raises(CheckpointError, match=r"non-finite values \(model.w\)"):
            load_checkpoint(path)
        with pytest.raises(CheckpointError, match="non-finite"):
            load_weights_file(path)


class TestUnfinishedCheckpoints:
    @pytest.fixture
    def cut(self, tmp_path: Path) -> Path:
        """A run of 3 epochs killed in its second one: best/last of epoch 1 only."""
        task = Toy(3)
        task.interrupt_at = 1
        with pytest.raises(KeyboardInterrupt):
            run(task, tmp_path / "cut", 3)
        return tmp_path / "cut"

    def test_an_unfinished_runs_checkpoint_is_refused_wherever_it_is_used(
        self, cut: Path, tmp_path: Path
    ) -> None:
        """Regression: a checkpoint of an interrupted run given as `--weights` (or to an
        update's fine-tune) was used silently. Naming the file does not change the answer;
        a copy out of the run folder is the deliberate way to use such weights."""
        best = cut / "best.safetensors"
        for use in (check_trained, load_weights_file):
            with pytest.raises(CheckpointError) as err:
                use(best)
            message = str(err.value)
            assert message.startswith(f"{best}: from an unfinished training run ({cut}: ")
            assert "1 of 3 epochs done" in message and "--resume" in message
            assert "copy the file out of the run folder" in message and "\n" not in message
        mine = tmp_path / "mine.safetensors"
        shutil.copy(best, mine)
        check_trained(mine)
        assert set(load_weights_file(mine)) == {"weight", "bias"}
        # Finished with --resume, it is a checkpoint like any other.
        run(None, cut, 3, resume=True)
        check_trained(best)
        assert set(load_weights_file(best)) == {"weight", "bias"}
