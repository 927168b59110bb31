"""diagnosis.demo: the demo end to end on the tiny world, and its report in a real browser;
``--data`` on a real NCLT-layout root (no ``sim/``: no simulator, the registration-based
truth); ``--pairs`` naming a session the data does not hold is refused by name (it was dropped
without a word: ``--pairs 2012-01-22:2099-01-01`` ran no pair at all)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from diagnosis.demo import DemoResult, _pairs, demo_config, run_demo
from diagnosis.report.demo_report import summary_text
from tests.browser import CHROMIUM, load_page
from toolkit.core.errors import ConfigError
from toolkit.core.io import to_json
from toolkit.image.preprocess import PreprocessConfig


@pytest.fixture(scope="module")
def demo_run(tiny_world: Path, tmp_path_factory: pytest.TempPathFactory) -> DemoResult:
    out = tmp_path_factory.mktemp("demo")
    config = demo_config(
        "quick",
        data=str(tiny_world),
        pairs=("2012-01-22:2012-03-31", "2012-03-31:2012-08-04"),
        classifier_epochs=3,
        descriptor_epochs=1,
        ms_sweep=(25, 50),
        th_sweep=(8.0, 20.0),
        query_fractions=(0.1,),
        multimap=True,
    )
    return run_demo(out, config, progress=False)


@pytest.fixture(scope="module")
def demo(demo_run: DemoResult) -> Path:
    return demo_run.out


def test_stages_record_the_run_folders_each_step_began(tmp_path: Path) -> None:
    from diagnosis.demo import Stages
    from toolkit.core.runfolder import open_run

    def step() -> int:
        with open_run(tmp_path / "r", "test", {"a": 1}) as run:
            if not run.done:
                run.begin()
                (tmp_path / "r" / "x.txt").write_text("x")
                run.commit()
        return 7

    stages = Stages()
    assert stages.run("make", step) == 7 and stages.run("make", step) == 7
    assert [(s.name, s.begun, s.up_to_date) for s in stages.runs] == [
        ("make", (tmp_path / "r",), False),  # computed
        ("make", (), True),  # up to date: read back
    ]
    assert list(stages.seconds) == ["make"]


@pytest.mark.slow
def test_demo_writes_report_metrics_and_figures(demo_run: DemoResult, demo: Path) -> None:
    text = (demo / "metrics.json").read_text()
    assert text == to_json(demo_run.metrics.to_dict())  # the typed results are what it holds
    metrics = json.loads(text)
    assert set(metrics["pairs"]) == {"WI->SP", "SP->SU"}
    for name, pair in metrics["pairs"].items():
        for localizer in ("classifier", "retrieval"):
            s = pair[localizer]["exact"]
            assert 0 < s["cell"]["positive_rate"] < 1 and s["cell"]["map"] > 0
            # the registration truth on the first pair only (detail_pairs 1)
            assert ("data" in pair[localizer]) == (name == "WI->SP")
    assert set(metrics["truth_agreement"]) == {"WI->SP"}
    # the paper preset and the sweeps on the first pair only (detail_pairs 1), the default
    # evidence, the learned one and the peer on both
    assert set(metrics["sweeps"]) == {"WI->SP"}
    first, second = (metrics["presets"][p]["classifier"] for p in ("WI->SP", "SP->SU"))
    assert {"default", "paper", "learned"} <= set(first)
    assert {"default", "learned"} <= set(second) and "paper" not in second
    assert "dufomap" in metrics["presets"]["SP->SU"]
    assert metrics["multimap"]["maps"] == ["2012-01-22", "2012-03-31", "2012-08-04", "2012-11-17"]
    for a in metrics["truth_agreement"].values():  # registration truth vs exact truth
        assert a["images"] > 0 and a["f1"] > 2 * a["chance_f1"]
    tall = metrics["localization"]["tall_band"]  # the localization descriptor (issue 17)
    assert (tall["z_max_m"], tall["preset"]) == (6.0, "polar") and not tall["classifier"]
    assert set(tall["recall"]) == set(metrics["localization"]["recall"])
    for results in tall["recall"].values():
        assert [r["name"] for r in results] == ["descriptor", "raw BEV", "Scan Context"]
    data = Path(json.loads((demo / "config.json").read_text())["data"])  # the tiny world
    stacks = json.loads((data / "stacks" / "tall" / "config.json").read_text())
    assert (stacks["bev"]["z_min_m"], stacks["bev"]["z_max_m"]) == (0.5, 6.0)
    assert (demo / "figures" / "tall_band_recall_2012-03-31.png").exists()
    assert (demo / "config.json").exists()
    assert len(list((demo / "figures").glob("*.png"))) >= 10
    assert "WI->SP" in summary_text(demo_run.metrics)


@pytest.mark.slow
def test_rerun_skips_finished_stages(demo_run: DemoResult, demo: Path) -> None:
    first = {s.name for s in demo_run.stages if not s.up_to_date}
    assert {"train classifier", "train descriptor", "diagnose"} <= first
    config = json.loads((demo / "config.json").read_text())
    result = run_demo(demo, demo_config("full", **config), progress=False)
    # Everything was up to date: no stage began a run folder (no training, no detection, no
    # index), only the report was written again.
    assert [(s.name, s.begun) for s in result.stages if not s.up_to_date] == []
    assert {"simulate", "train classifier", "diagnose", "report"} <= {s.name for s in result.stages}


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


SESSIONS = ["2012-01-22", "2012-03-31", "2012-08-04", "2012-11-17"]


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
        descriptor_epochs=1, ms_sweep=(25,), th_sweep=(20.0,), query_fractions=(0.1,),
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


def test_known_pairs_are_kept_in_order() -> None:
    config = demo_config("quick", pairs=("2012-08-04:2012-11-17", "2012-01-22:2012-03-31"))
    assert _pairs(config, SESSIONS) == [
        ("2012-08-04", "2012-11-17"),
        ("2012-01-22", "2012-03-31"),
    ]


@pytest.mark.parametrize("spec", ["2012-01-22:2099-01-01", "1999-01-01:2012-03-31"])
def test_a_pair_of_an_unknown_session_is_refused_listing_the_sessions(spec: str) -> None:
    config = demo_config("quick", pairs=("2012-01-22:2012-03-31", spec))
    with pytest.raises(ConfigError) as caught:
        _pairs(config, SESSIONS)
    message = str(caught.value)
    assert len(message.splitlines()) == 1
    assert spec in message and ", ".join(SESSIONS) in message
    missing = next(s for s in spec.split(":") if s not in SESSIONS)
    assert repr(missing) in message


def test_the_studies_run_on_the_first_detail_pairs() -> None:
    from diagnosis.demo import detailed_pairs

    pairs = [("a", "b"), ("b", "c"), ("c", "d")]
    assert detailed_pairs(pairs, 1) == [("a", "b")]
    assert detailed_pairs(pairs, 2) == pairs[:2] and detailed_pairs(pairs, 5) == pairs
    assert detailed_pairs(pairs, 0) == pairs  # 0: every pair


def test_a_pair_of_one_session_is_refused() -> None:
    config = demo_config("quick", pairs=("2012-03-31:2012-03-31",))
    with pytest.raises(ConfigError, match="one session"):
        _pairs(config, SESSIONS)


def test_the_demo_descriptor_follows_its_preset_and_logs_curves() -> None:
    from diagnosis.demo import descriptor_train_config

    recipe = descriptor_train_config(demo_config())
    assert recipe.mining.active and recipe.train.epochs == 5 and recipe.monitor_every == 8
    assert recipe.split.train_every == 2 and recipe.loss.losses == "self"
    assert descriptor_train_config(demo_config("quick")).train.epochs == 2
    cpu = descriptor_train_config(demo_config(descriptor_preset="cpu", descriptor_epochs=2))
    assert cpu.lr == 1e-4 and cpu.train.epochs == 2 and not cpu.mining.active
    with pytest.raises(ConfigError, match="descriptor_preset 'fast' is not one of"):
        demo_config(descriptor_preset="fast")


def test_the_localization_descriptor_has_its_own_preset_epochs_and_band() -> None:
    from diagnosis.demo import descriptor_train_config

    polar = descriptor_train_config(demo_config(), localization=True)
    assert polar.model.backbone == "polar" and polar.train.epochs == 3
    assert descriptor_train_config(demo_config("quick"), localization=True).train.epochs == 1
    assert demo_config().tall_band().bev(0.5).z_max_m == 6.0
    with pytest.raises(ConfigError, match="localization_preset 'fast' is not one of"):
        demo_config(localization_preset="fast")
    with pytest.raises(ConfigError, match="localization_z_max_m 0.3: .*z_min_m < z_max_m"):
        demo_config(localization_z_max_m=0.3)


def test_the_terrain_band_reaches_both_stacks_and_only_a_set_one_enters_the_key() -> None:
    """--terrain-cell-m is passed to the band's and the tall stacks' preprocess; a demo without
    it keys its folder as before the field (an old demo folder still resumes)."""
    from diagnosis.demo import demo_key

    sloped = demo_config("quick", terrain_cell_m=2.0)
    assert (
        sloped.band().bev(0.0).terrain_cell_m == sloped.tall_band().bev(0.0).terrain_cell_m == 2.0
    )
    assert demo_config("quick").band() == PreprocessConfig()
    assert "terrain_cell_m" not in demo_key(demo_config()) and "device" not in demo_key(sloped)
    assert demo_key(sloped)["terrain_cell_m"] == 2.0
    with pytest.raises(ConfigError, match="terrain_cell_m"):
        demo_config("quick", terrain_cell_m=-1.0)


def test_the_change_network_preset_is_checked_and_only_a_changed_one_enters_the_key() -> None:
    from diagnosis.demo import demo_key

    assert demo_config().change_net == "joint"
    assert "detail_pairs" not in demo_key(demo_config())  # likewise
    assert demo_key(demo_config(detail_pairs=0))["detail_pairs"] == 0
    assert "change_net" not in demo_key(demo_config())  # an old demo folder still resumes
    assert demo_key(demo_config(change_net="features"))["change_net"] == "features"
    with pytest.raises(ConfigError, match="change_net 'siamese' is not one of"):
        demo_config(change_net="siamese")
