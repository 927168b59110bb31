"""``mapdiag demo --data DIR``: the demo runs on the world it is given, never rewrites it.

A simulated world keeps its own recorded configuration (``sim/config.json``), whatever the
demo's size and seed; a real NCLT-layout root (no ``sim/``) runs without the simulator, on
the registration-based truth.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from diagnosis.demo import demo_config, demo_world, run_demo
from toolkit.core.errors import ConfigError, DatasetError

SESSIONS = ("2012-01-22", "2012-03-31", "2012-08-04", "2012-11-17")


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


def nclt_copy(world: Path, root: Path) -> Path:
    """The world's NCLT part only (scans and ground-truth poses, linked): a real dataset."""
    for session in SESSIONS:
        (root / session).mkdir(parents=True)
        (root / session / "velodyne_sync").symlink_to(world / session / "velodyne_sync")
    (root / "ground_truth").symlink_to(world / "ground_truth")
    return root


@pytest.mark.slow
def test_a_real_nclt_root_runs_on_the_data_truth(tiny_world: Path, tmp_path: Path) -> None:
    """``--data`` on an NCLT-layout root without ``sim/``: no simulation, no exact truth; the
    diagnosis is scored on the registration-based truth."""
    root = nclt_copy(tiny_world, tmp_path / "nclt")
    config = demo_config(
        "quick", data=str(root), pairs=("2012-01-22:2012-03-31",), classifier_epochs=2,
        descriptor_epochs=1, ms_sweep=(25,), th_sweep=(20.0,), budgets=(0.1,),
    )  # fmt: skip
    result = run_demo(tmp_path / "demo", config, progress=False)
    metrics = result.metrics
    assert metrics.truth == "data" and metrics.world.simulated is False
    assert not (root / "sim").exists()
    scores = metrics.pairs["WI->SP"]
    assert set(scores["classifier"]) == {"data"}
    cell = scores["classifier"]["data"]["cell"]
    assert cell["map"] > cell["positive_rate"]  # better than random on the data truth
    assert metrics.comparison["WI->SP"]["retrieval"]["cell_map"] > 0
    assert result.report.exists()
