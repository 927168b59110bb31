"""``mapdiag train-descriptor`` (diagnosis.cli.train_descriptor)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

import retrieval.train
from diagnosis.cli import main
from retrieval.train import descriptor_config


def test_the_preset_is_the_base_and_device_is_train_device(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``--preset cpu`` gives its learning-rate schedule, ``--lr`` overrides it, ``--device``
    sets the training device (stopped before training: nothing is written)."""
    seen: list[Any] = []

    def stop(stacks: Path, out: Path, config: object, **kwargs: Any) -> None:
        seen.append((stacks, out, config, kwargs))
        raise KeyboardInterrupt

    monkeypatch.setattr(retrieval.train, "train_descriptor", stop)
    argv = ["train-descriptor", str(tmp_path / "s"), "--out", str(tmp_path / "r")]
    assert main([*argv, "--preset", "cpu", "--lr", "3e-4", "--device", "cpu", "--resume"]) == 130
    assert main(argv) == 130
    (stacks, out, cpu, kwargs), (_, _, default, plain) = seen
    assert (stacks, out) == (tmp_path / "s", tmp_path / "r")
    assert cpu.lr == 3e-4 and cpu.lr_step_epochs == 10 and cpu.train.device == "cpu"
    assert cpu == descriptor_config("cpu", lr=3e-4, train={"device": "cpu"})
    assert kwargs == {"resume": True, "overwrite": False, "progress": True}
    assert default == descriptor_config("default") and default.lr == 2e-5
    assert plain["resume"] is False
