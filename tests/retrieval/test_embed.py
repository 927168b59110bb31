"""retrieval.embed: descriptors of images and stacks, and loading a descriptor checkpoint."""

from __future__ import annotations

from pathlib import Path

import pytest

from retrieval.embed import load_descriptor


def test_load_refuses_other_checkpoints(tmp_path: Path) -> None:
    from toolkit.learn.checkpoint import CheckpointError, save_checkpoint

    path = save_checkpoint(tmp_path / "c.safetensors", {"model": {}}, {"kind": "classifier"})
    with pytest.raises(CheckpointError, match="not a descriptor checkpoint"):
        load_descriptor(path)
