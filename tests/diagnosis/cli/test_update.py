"""``mapdiag update`` (diagnosis.cli.update)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

import diagnosis.update.pipeline
from diagnosis.cli import main


def test_flags_reach_the_update_config(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The prefixed groups (--classifier-*, --database-*) fill their own sub-configs and
    --eval-traversals the run's (stopped before the update: nothing is written)."""
    seen: dict[str, Any] = {}

    def stop(stacks: Path, out: Path, **kwargs: Any) -> None:
        seen.update(stacks=stacks, out=out, **kwargs)
        raise KeyboardInterrupt

    monkeypatch.setattr(diagnosis.update.pipeline, "update_map", stop)
    rc = main(
        ["update", str(tmp_path / "s"), "--map", "2012-01-22", "--new", "2012-03-31",
         "--checkpoint", str(tmp_path / "c.safetensors"), "--out", str(tmp_path / "o"),
         "--eval-traversals", "2", "--classifier-lr", "0.5", "--device", "cpu", "--no-progress"]
    )  # fmt: skip
    assert rc == 130
    config = seen["config"]
    assert (config.eval_traversals, config.classifier.lr) == (2, 0.5)
    assert config.database == diagnosis.update.pipeline.UpdateConfig().database
    assert (seen["map_session"], seen["new_session"]) == ("2012-01-22", "2012-03-31")
    assert (seen["localizer"], seen["others"], seen["index"], seen["detection"]) == (
        "classifier", {}, None, None
    )  # fmt: skip
    assert (seen["device"], seen["progress"], seen["overwrite"]) == ("cpu", False, False)
    assert not (tmp_path / "o").exists()
