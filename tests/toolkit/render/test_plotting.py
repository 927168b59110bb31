"""The house plots: written atomically as PNG when given a path, returned either way."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from toolkit.render.plotting import plot_curves, plot_image_grid, plot_series

PNG = b"\x89PNG\r\n\x1a\n"


def test_plots_are_png_files_and_figures(tmp_path: Path) -> None:
    fig = plot_series([1, 2, 3], {"a": [0.1, 0.2, 0.4]}, xlabel="k", ylabel="mAP",
                      baseline={"base": [0.1, 0.1, 0.1]}, path=tmp_path / "s.png")  # fmt: skip
    ax = fig.axes[0]
    assert ax.get_xlabel() == "k" and ax.get_ylabel() == "mAP"
    legend = ax.get_legend()
    assert legend is not None
    assert [t.get_text() for t in legend.get_texts()] == ["a", "base"]
    assert (tmp_path / "s.png").read_bytes()[:8] == PNG
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.png"]  # no temp file left


def test_without_a_path_nothing_is_written(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    fig = plot_curves({"x": ([1, 2], [3, 4])}, xlabel="q", ylabel="ap")
    assert np.asarray(fig.axes[0].lines[0].get_xydata()).tolist() == [[1, 3], [2, 4]]
    grid = plot_image_grid([np.zeros((4, 4)), np.ones((4, 4, 3))], ["a", "b"])
    assert [a.get_title() for a in grid.axes] == ["a", "b"]
    assert list(tmp_path.iterdir()) == []
