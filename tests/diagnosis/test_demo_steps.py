"""diagnosis.demo_steps: the demo's steps, here the world it runs on (``mapdiag demo --data DIR``):
the demo runs on the world it is given, never rewrites it. A simulated world keeps its own
recorded configuration (``sim/config.json``), whatever the demo's size and seed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from diagnosis.demo import demo_config
from diagnosis.demo_steps import demo_world
from toolkit.core.errors import ConfigError, DatasetError


def _mtimes(root: Path) -> dict[str, int]:
    return {str(p): p.stat().st_mtime_ns for p in sorted((root / "sim").rglob("*"))}


def test_a_simulated_world_runs_with_its_own_configuration(tiny_world: Path) -> None:
    """Regression: ``demo --data DIR`` on a world simulated with other options (here: another
    size and seed than the demo's) refused it as "another configuration ... pass
    --overwrite", suggesting to overwrite the user's data."""
    before = _mtimes(tiny_world)
    config = demo_config("full", data=str(tiny_world), size="small", seed=3)
    summary = demo_world(tiny_world, config, progress=False)
    recorded = json.loads((tiny_world / "sim" / "config.json").read_text())
    assert summary is not None and summary.skipped
    assert (summary.size, summary.seed) == (recorded["size"], recorded["seed"])
    assert _mtimes(tiny_world) == before  # nothing rewritten


def test_an_incomplete_world_is_refused_without_suggesting_overwrite(
    tiny_world: Path, tmp_path: Path
) -> None:
    (tmp_path / "sim").mkdir()
    (tmp_path / "sim" / "config.json").write_bytes(
        (tiny_world / "sim" / "config.json").read_bytes()
    )
    with pytest.raises(DatasetError, match="incomplete simulated world") as err:
        demo_world(tmp_path, demo_config("quick", data=str(tmp_path)), progress=False)
    assert "overwrite" not in str(err.value)
    with pytest.raises(ConfigError, match="does not exist"):
        demo_config("quick", data=str(tmp_path / "nowhere"))
