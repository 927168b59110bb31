"""``mapdiag detect`` (diagnosis.cli.detect)."""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from diagnosis.change.detect import DetectConfig, Detection
from diagnosis.change.wfm import wfm_preset
from diagnosis.cli import _command_parser, main
from diagnosis.cli.detect import config_from_args
from tests.fixtures.cli import BASE, error_line

ROOT = Path(__file__).resolve().parents[3]
LIVE = "2012-03-31"


def test_detect_writes_maps(detection: Path) -> None:
    det = Detection.load(detection)
    assert det.maps.ndim == 3 and det.maps.shape[1:] == (128, 128)
    assert det.windows.shape == (len(det.maps), 8, 4)
    assert det.meta["map_session"] == "2012-01-22" and det.meta["live_session"] == LIVE


@pytest.mark.parametrize(
    "extra", [["--wfm-evidence-live-views", "4"], ["--preset", "full-visibility"]]
)
def test_seen_through_options_only_add_evidence(
    extra: list[str], stacks: Path, classifier: Path, detection: Path, tmp_path: Path
) -> None:
    # --wfm-evidence-live-views: the removed evidence also where the live session's nearby
    # scans saw through; --preset full-visibility: that and the added side (the twins' own
    # free space). The same images and windows, never less evidence, somewhere more
    rc = main(
        ["-q", "detect", str(stacks), "--live", LIVE, "--checkpoint", str(classifier),
         "--out", str(tmp_path), "--live-every", "10", "--wfm-windows", "8", "--device", "cpu",
         "--no-progress", *extra]
    )  # fmt: skip
    assert rc == 0
    wide, base = Detection.load(tmp_path), Detection.load(detection)
    assert np.array_equal(wide.image_ids, base.image_ids)
    assert (wide.maps >= base.maps - 1e-5).all() and (wide.maps > base.maps + 1e-3).any()


def test_full_visibility_preset_is_the_default_with_both_seen_through_sides() -> None:
    args = _command_parser("detect").parse_args(
        [*REQUIRED["detect"], "--preset", "full-visibility"]
    )
    config = config_from_args(args)
    assert config.wfm == wfm_preset("full-visibility")
    assert (config.wfm.evidence.seen_added, config.wfm.evidence.live_views) == (1.0, 4)
    rest = replace(config.wfm.evidence, seen_added=0.0, live_views=0)
    assert rest == DetectConfig().wfm.evidence


def test_detect_dsl(stacks: Path, classifier: Path, tmp_path: Path) -> None:
    rc = main(
        ["-q", "detect", str(stacks), "--live", LIVE, "--checkpoint", str(classifier),
         "--out", str(tmp_path), "--live-every", "10", "--strategy", "RANK>1 CHAIN",
         "--budget", "0.2", "--device", "cpu", "--no-progress"]
    )  # fmt: skip
    assert rc == 0
    det = Detection.load(tmp_path)
    assert int(det.active.sum()) == round(0.2 * det.active.size)


def test_detect_under_torchrun_matches_one_process(
    stacks: Path, classifier: Path, detection: Path, tmp_path: Path
) -> None:
    args = ["detect", str(stacks), "--live", LIVE, "--checkpoint", str(classifier), "--out",
            str(tmp_path), "--live-every", "10", "--wfm-windows", "8", "--device", "cpu",
            "--no-progress"]  # fmt: skip
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node",
           "2", "-m", "diagnosis.cli", "-q", *args]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    one, two = Detection.load(detection), Detection.load(tmp_path)
    assert np.array_equal(one.image_ids, two.image_ids)
    assert np.allclose(one.maps, two.maps, atol=1e-5)


REQUIRED = {
    "detect": ["stacks", "--live", "L", "--checkpoint", "c", "--out", "o"],
    "compare": ["stacks", "--live", "L", "--classifier", "c", "--descriptor", "d", "--out", "o"],
}


@pytest.mark.parametrize("command", sorted(REQUIRED))
def test_default_preset_is_the_default_config(command: str) -> None:
    args = _command_parser(command).parse_args(REQUIRED[command])
    assert config_from_args(args) == DetectConfig()


@pytest.mark.parametrize("command", sorted(REQUIRED))
def test_paper_preset_is_seed_001_and_flags_override_it(command: str) -> None:
    parser = _command_parser(command)
    paper = config_from_args(parser.parse_args([*REQUIRED[command], "--preset", "paper"]))
    assert paper.wfm == wfm_preset("paper")
    assert (paper.wfm.mode, paper.wfm.evidence.kind, paper.wfm.fusion.rank_fusion) == (
        "erase",
        "failure",
        "sum",
    )
    wide = config_from_args(
        parser.parse_args([*REQUIRED[command], "--preset", "paper", "--wfm-mask-side", "100"])
    )
    assert wide.wfm == wfm_preset("paper", mask_side=100)
    assert wide.wfm.fusion == paper.wfm.fusion  # nested preset fields survive a flag


def test_unknown_preset_is_refused() -> None:
    with pytest.raises(SystemExit) as err:
        _command_parser("detect").parse_args([*REQUIRED["detect"], "--preset", "seed000"])
    assert err.value.code == 2


@pytest.mark.parametrize(
    ("argv", "rule"),
    [
        (["--wfm-chunk-size", "0"], "--wfm-chunk-size must be an integer >= 1 (got 0)"),
        (["--wfm-windows", "-3"], "--wfm-windows must be an integer >= 1"),
        (["--wfm-fusion-entropy-threshold", "nan"], "--wfm-fusion-entropy-threshold must be"),
        (["--live-every", "0"], "--live-every must be an integer >= 1"),
        (
            ["--dsl-budget", "0"],
            "--dsl-query-fraction / --dsl-budget must be a number in (0, 1] (got 0.0)",
        ),
        (["--budget", "1.5"], "argument --budget: must be a finite number in (0, 1] (got 1.5)"),
        (["--strategy", "BEST"], "--strategy must be one of FULL, RANDOM, RANK>1, RANK>AVG"),
    ],
)
def test_detect_values_are_refused_by_flag(
    argv: list[str], rule: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Regression: ``detect --wfm-chunk-size 0`` was an internal error "(a bug)"."""
    assert rule in error_line(["detect", *BASE["detect"], *argv], capsys, tmp_path)


def _detect_config(argv: list[str]) -> object:
    from diagnosis.cli.detect import config_from_args

    args = _command_parser("detect").parse_args(
        ["stacks", "--live", "S", "--checkpoint", "c", "--out", "o", *argv]
    )
    return config_from_args(args)


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["--wfm-chunk-size", "64"], ["--wfm-chunk-size does nothing", "twin-features", "failure"]),
        (["--wfm-fusion-evidence", "rank"], ["--wfm-fusion-evidence does nothing", "failure"]),
        (
            ["--preset", "paper", "--wfm-evidence-twins", "3"],
            ["--wfm-evidence-twins", "twin-features"],
        ),
        (["--method", "wfm", "--budget", "0.2"], ["--budget does nothing", "--method dsl"]),
        (["--method", "dsl", "--wfm-windows", "8"], ["--wfm-windows does nothing", "--method wfm"]),
        (["--strategy", "FULL", "--budget", "0.2"], ["--budget does nothing", "but FULL"]),
        (["--method", "dsl", "--preset", "paper"], ["--preset paper", "--method dsl"]),
        (
            ["--budget", "0.2", "--dsl-budget", "0.5"],
            ["--budget 0.2 and --dsl-query-fraction 0.5 disagree"],
        ),
        (["--strategy", "CHAIN", "--dsl-strategy", "RANDOM"], ["--strategy CHAIN", "disagree"]),
    ],
)
def test_detect_refuses_flags_that_would_change_nothing_or_disagree(
    argv: list[str], words: list[str]
) -> None:
    """Regression: under the default evidence the --wfm-* settings it does not read were
    ignored silently; ``--budget 0.2 --dsl-budget 0.5`` used one of them silently."""
    from toolkit.core.errors import ConfigError

    with pytest.raises(ConfigError) as caught:
        _detect_config(argv)
    assert all(w in str(caught.value) for w in words), str(caught.value)


def test_budget_and_strategy_are_aliases_of_the_dsl_flags() -> None:
    both = _detect_config(["--budget", "0.2", "--dsl-budget", "0.2"])
    short = _detect_config(["--budget", "0.2", "--strategy", "RANDOM"])
    long = _detect_config(["--dsl-budget", "0.2", "--dsl-strategy", "RANDOM"])
    assert both.method == short.method == long.method == "dsl"  # type: ignore[attr-defined]
    assert short == long and both.dsl.query_fraction == 0.2  # type: ignore[attr-defined]
    assert _detect_config([]).method == "wfm"  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("typed", "name"),
    [
        ("CHAIN", "RANK>1 CHAIN"),
        ("CHAIN SPATIAL", "RANK>1 CHAIN SPATIAL"),
        ("chain-spatial", "RANK>1 CHAIN SPATIAL"),
        ("rank>1_chain", "RANK>1 CHAIN"),
        ("RANK>1 CHAIN SPATIAL", "RANK>1 CHAIN SPATIAL"),
        ("rank>avg", "RANK>AVG"),
        ("full", "FULL"),
    ],
)
def test_the_readme_strategy_names_are_accepted(typed: str, name: str) -> None:
    """Regression: the README's ``CHAIN`` / ``CHAIN SPATIAL`` were refused as strategies."""
    from diagnosis.change.dsl import DSLConfig

    assert DSLConfig(strategy=typed).strategy == name
    assert _detect_config(["--strategy", typed]).dsl.strategy == name  # type: ignore[attr-defined]


def test_help_lists_the_choices_in_words(capsys: pytest.CaptureFixture[str]) -> None:
    """Regression: --help cited code names (STRATEGIES, diagnosis.evidence.registry.EVIDENCE)."""
    parser = _command_parser("detect")
    text = parser.format_help()
    assert "STRATEGIES" not in text and "diagnosis.evidence.registry.EVIDENCE" not in text
    for word in ("RANK>1 CHAIN SPATIAL", "RANK>AVG", "RANDOM", "FULL", "twin-answers",
                 "twin-failure", "failure", "(>= 1;", "in (0, 1]"):  # fmt: skip
        assert word in " ".join(text.split()), word
