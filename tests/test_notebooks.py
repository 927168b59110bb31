"""Every notebook runs top to bottom at the small settings (the suite's tiny world)."""

from __future__ import annotations

import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


#: Notebooks that need every query season driven twice (an update and an evaluation half).
TWICE = {"05_map_maintenance"}
#: Notebooks on the real scans of ``shared/data`` (skipped without them).
REAL = {"07_real_scans_terrain"}


def test_the_notebooks_are_there() -> None:
    assert [p.name for p in NOTEBOOKS if p.stem[:2] in ("01", "02", "03", "04", "05")] == [
        "01_train_descriptor.ipynb",
        "02_score_change_maps.ipynb",
        "03_classifier_vs_retrieval.ipynb",
        "04_why_masked_queries_fail.ipynb",
        "05_map_maintenance.ipynb",
    ]


def test_notebooks_are_committed_without_outputs() -> None:
    for path in NOTEBOOKS:
        nb = nbformat.read(path, as_version=4)
        for cell in nb.cells:
            if cell.cell_type == "code":
                assert not cell.outputs and cell.execution_count is None, path.name


@pytest.fixture(scope="module")
def notebook_env(tiny_world: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    runs = tmp_path_factory.mktemp("notebook-runs")
    return {
        "MAPDIAG_DATA": str(tiny_world),
        "MAPDIAG_RUNS": str(runs),
        "MAPDIAG_NOTEBOOK_SETTINGS": "test",
        "OMP_NUM_THREADS": "1",
    }


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs(
    path: Path, notebook_env: dict[str, str], monkeypatch, request: pytest.FixtureRequest
) -> None:
    for key, value in notebook_env.items():
        monkeypatch.setenv(key, value)
    if path.stem in TWICE:
        monkeypatch.setenv("MAPDIAG_DATA", str(request.getfixturevalue("tiny_world_twice")))
    if path.stem in REAL:
        monkeypatch.setenv("MAPDIAG_SHARED_DATA", str(request.getfixturevalue("shared_data")))
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(
        nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}}
    )
    client.execute()
    images = sum(
        1
        for cell in nb.cells
        if cell.cell_type == "code"
        for out in cell.get("outputs", [])
        if "image/png" in out.get("data", {})
    )
    assert images >= 2, f"{path.name} showed {images} plots"
    assert path.stem in TWICE or os.environ["MAPDIAG_DATA"] == notebook_env["MAPDIAG_DATA"]
