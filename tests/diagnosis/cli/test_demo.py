"""``mapdiag demo`` (diagnosis.cli.demo)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

import diagnosis.demo
from diagnosis.cli import main
from diagnosis.demo import demo_config


def test_quick_is_the_base_the_flags_change(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``--quick`` starts from the quick preset, a config flag overrides one field of it, and
    --out / --no-progress / --overwrite reach the demo (stopped there: nothing runs)."""
    calls: list[dict[str, Any]] = []

    def stop(out: Path, config: object, **kwargs: Any) -> None:
        calls.append({"out": out, "config": config, **kwargs})
        raise KeyboardInterrupt

    monkeypatch.setattr(diagnosis.demo, "run_demo", stop)
    argv = ["demo", "--quick", "--windows", "8", "--out", str(tmp_path / "d"), "--no-progress"]
    assert main([*argv, "--overwrite"]) == 130
    assert main(["demo", "--out", str(tmp_path / "d")]) == 130
    quick, full = calls
    assert quick == {"out": tmp_path / "d", "config": demo_config("quick", windows=8),
                     "progress": False, "overwrite": True}  # fmt: skip
    assert full["config"] == demo_config("full") and full["config"].windows == 32
    assert (full["progress"], full["overwrite"]) == (True, False)
    assert not (tmp_path / "d").exists()
