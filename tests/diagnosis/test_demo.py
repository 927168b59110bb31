"""The demo end to end on the tiny world, and its report in a real browser."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from diagnosis.demo import demo_config, run_demo
from diagnosis.report.demo_report import summary_text
from tests.browser import CHROMIUM, load_page


@pytest.fixture(scope="module")
def demo(tiny_world: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("demo")
    config = demo_config(
        "quick",
        data=str(tiny_world),
        pairs=("2012-01-22:2012-03-31", "2012-03-31:2012-08-04"),
        classifier_epochs=3,
        descriptor_epochs=1,
        ms_sweep=(25, 50),
        th_sweep=(8.0, 20.0),
        budgets=(0.1,),
        multimap=True,
    )
    run_demo(out, config, progress=False)
    return out


@pytest.mark.slow
def test_demo_writes_report_metrics_and_figures(demo: Path) -> None:
    metrics = json.loads((demo / "metrics.json").read_text())
    assert set(metrics["pairs"]) == {"WI->SP", "SP->SU"}
    for pair in metrics["pairs"].values():
        for localizer in ("classifier", "retrieval"):
            s = pair[localizer]["exact"]
            assert 0 < s["cell"]["positive_rate"] < 1 and s["cell"]["map"] > 0
            assert "data" in pair[localizer]
    assert metrics["multimap"]["maps"] == ["2012-01-22", "2012-03-31", "2012-08-04", "2012-11-17"]
    for a in metrics["truth_agreement"].values():  # registration truth vs exact truth
        assert a["images"] > 0 and a["f1"] > 2 * a["chance_f1"]
    assert (demo / "config.json").exists()
    assert len(list((demo / "figures").glob("*.png"))) >= 10
    assert "WI->SP" in summary_text(metrics)


@pytest.mark.slow
def test_rerun_skips_finished_stages(demo: Path, tiny_world: Path) -> None:
    config = json.loads((demo / "config.json").read_text())
    result = run_demo(demo, demo_config("full", **config), progress=False)
    # Everything was up to date: no training, no detection, only the report again.
    assert result.seconds["train classifier"] < 15 and result.seconds["diagnose"] < 30


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (scripts/setup.sh does)")
def test_report_displays_every_figure_in_chromium(demo: Path) -> None:
    page = load_page(demo / "report.html")
    status = page.attribute("data-figures") or ""
    assert status.startswith("ok:"), status
    assert int(status.split(":")[1]) >= 10
    assert page.console_errors == []
    assert "Classifier vs retrieval" in page.dom


@pytest.mark.slow
def test_outputs_follow_the_umask_and_the_folder_is_committed(demo: Path) -> None:
    """Regression: 1619 of the 1620 files the demo wrote were mode 0600 under umask 022
    (mkstemp), report.html included, so a report could not be shared from a web folder."""
    import os
    import stat

    from toolkit.core.runfolder import read_manifest

    umask = os.umask(0)
    os.umask(umask)
    modes = {stat.S_IMODE(p.stat().st_mode) for p in demo.rglob("*") if p.is_file()}
    assert modes == {0o666 & ~umask}
    assert "report.html" in read_manifest(demo, "demo")["files"]


@pytest.mark.slow
def test_another_configuration_into_the_same_folder_is_refused(demo: Path) -> None:
    from toolkit.core.errors import ConfigError

    config = json.loads((demo / "config.json").read_text())
    with pytest.raises(ConfigError, match=r"holds a demo of a different configuration "
                       r"\(windows 16 there, 8 asked\); pass --overwrite"):  # fmt: skip
        run_demo(demo, demo_config("full", **{**config, "windows": 8}), progress=False)
