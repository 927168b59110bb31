from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.browser import CHROMIUM, load_page
from toolkit.render.plotting import plot_change_examples, plot_pr_curves, plot_series
from toolkit.render.report import Report, Section, Table, render_html, write_report


@pytest.fixture
def figures(tmp_path: Path) -> list[Path]:
    img = np.zeros((16, 16))
    img[4:8, 2:12] = 0.7
    score = np.random.default_rng(0).random((32, 32))
    plot_change_examples(
        [{"image": img, "title": "live", "panels": {"map": score, "truth": score > 0.9}}],
        tmp_path / "examples.png",
    )
    plot_pr_curves(
        {"a": (np.array([1.0, 0.5]), np.array([0.0, 1.0]))}, "pr", 0.1, tmp_path / "pr.png"
    )
    plot_series([1, 2], {"x": [0.1, 0.2]}, xlabel="n", ylabel="AP", path=tmp_path / "s.png")
    return [tmp_path / "examples.png", tmp_path / "pr.png", tmp_path / "s.png"]


def test_report_is_self_contained_and_escaped(figures: list[Path], tmp_path: Path) -> None:
    report = Report(
        "mapdiag <test>",
        [
            Section(
                "One",
                text=["a < b"],
                tables=[Table(["k", "v"], [["AP", 0.12345]])],
                figures=figures,
            )
        ],
    )
    page = render_html(report)
    assert page.count("data:image/png;base64,") == 3
    assert "mapdiag &lt;test&gt;" in page and "a &lt; b" in page and "<td>0.123</td>" in page
    assert 'src="examples.png"' not in page  # nothing refers to a file beside the page


@pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (scripts/setup.sh does)")
def test_every_figure_displays_in_chromium(figures: list[Path], tmp_path: Path) -> None:
    path = write_report(tmp_path / "report.html", Report("t", [Section("s", figures=figures)]))
    page = load_page(path)
    assert page.attribute("data-figures") == "ok:3", page.dom[:500]
    assert page.console_errors == []


@pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (scripts/setup.sh does)")
def test_a_broken_figure_is_reported(tmp_path: Path) -> None:
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not a png")
    path = write_report(tmp_path / "report.html", Report("t", [Section("s", figures=[bad])]))
    assert load_page(path).attribute("data-figures") == "broken:bad.png"
