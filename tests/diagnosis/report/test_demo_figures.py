"""The demo report's figures draw the numbers its tables print."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

import diagnosis.report.demo_figures as demo_figures
from diagnosis.change.detect import Detection
from diagnosis.score.experiments import PairResult
from diagnosis.score.scoring import score_detection
from tests.fixtures.truth import truth


def _detection(maps: np.ndarray) -> Detection:
    """Change maps with one whole-image query per image (what region scores read)."""
    n, h, w = maps.shape
    arrays = {k: np.ones((n, 1)) for k in Detection.ARRAYS}
    windows = np.tile(np.array([0, 0, h, w]), (n, 1, 1))
    arrays.update(maps=maps, image_ids=np.arange(n), windows=windows, active=np.ones((n, 1), bool))
    return Detection(**arrays, mode="keep", meta={})


def test_pr_figure_area_is_the_reported_cell_map(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Regression: the cell-level PR figure drew the classifier, retrieval and random curves
    flat at precision ~0 while the table beside it reported a cell mAP of 0.22-0.27 (the
    figure pooled all images' cells, over all cells, against a rate over all cells)."""
    rng = np.random.default_rng(0)
    truths = [truth(rng.random((16, 16)) < 0.1, rng.random((16, 16)) < 0.5) for _ in range(4)]
    changed = np.stack([t.changed for t in truths]).astype(float)
    pair = PairResult("2012-01-22", "2012-03-31", np.arange(4), truths={"exact": truths})
    # Informative maps whose scale differs per image (as change maps' do), and noise.
    scale = np.array([1.0, 10.0, 100.0, 1000.0])[:, None, None]
    maps = {
        "classifier": (changed + rng.random(changed.shape)) * scale,
        "retrieval": rng.random(changed.shape),
    }
    for name, m in maps.items():
        pair.detections[name] = _detection(m)
        pair.scores[name] = {"exact": score_detection(pair.detections[name], truths)}

    drawn: dict[str, Any] = {}
    monkeypatch.setattr(
        demo_figures,
        "plot_pr_curves",
        lambda curves, title, rate, path: drawn.update(curves=curves, rate=rate),
    )
    assert demo_figures.pr_figure(pair, "exact", tmp_path / "pr.png") is not None
    for name in maps:
        precision, recall = drawn["curves"][name]
        cell = pair.scores[name]["exact"]["cell"]
        assert np.trapezoid(precision, recall) == pytest.approx(cell["map"])
        assert drawn["rate"] == pytest.approx(cell["positive_rate"])
    assert pair.scores["classifier"]["exact"]["cell"]["map"] > 0.5  # far above the noise


def test_pr_figure_is_written(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    truths = [truth(rng.random((8, 8)) < 0.2) for _ in range(2)]
    pair = PairResult("2012-01-22", "2012-03-31", np.arange(2), truths={"exact": truths})
    pair.detections["classifier"] = _detection(rng.random((2, 8, 8)))
    pair.scores["classifier"] = {"exact": score_detection(pair.detections["classifier"], truths)}
    path = demo_figures.pr_figure(pair, "exact", tmp_path / "pr.png")
    assert path is not None and path.stat().st_size > 1000
