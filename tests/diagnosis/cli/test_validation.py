"""Every value a user can type is checked before anything is written: one line naming the flag
and its valid range, exit status 2 (issue 15). In process, on made-up paths: no world, no model.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from diagnosis.cli import COMMANDS, _command_parser, main

#: The arguments each command needs besides the flag under test ("{inp}", "{out}": paths).
BASE: dict[str, list[str]] = {
    "demo": ["--out", "{out}", "--no-progress"],
    "simulate": ["{out}", "--no-progress"],
    "preprocess": ["{inp}", "--out", "{out}", "--no-progress"],
    "localize": ["{inp}", "--classifier", "{inp}/c.safetensors", "--json", "{out}/l.json"],
    "train-classifier": ["{inp}", "--out", "{out}", "--no-progress"],
    "train-descriptor": ["{inp}", "--out", "{out}", "--no-progress"],
    "index": ["{inp}", "--checkpoint", "{inp}/d.safetensors", "--out", "{out}"],
    "detect": ["{inp}", "--live", "S", "--checkpoint", "{inp}/c.safetensors", "--out", "{out}"],
    "score": ["{inp}", "--stacks", "{inp}", "--out", "{out}/s.json", "--no-progress"],
    "compare": [
        "{inp}",
        "--live",
        "S",
        "--classifier",
        "{inp}/c.safetensors",
        "--descriptor",
        "{inp}/d.safetensors",
        "--out",
        "{out}",
    ],
}


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    try:
        rc = main(argv)
    except SystemExit as done:  # argparse's own usage errors
        rc = int(done.code or 0)
    return rc, capsys.readouterr().err


def _error_line(argv: list[str], capsys: pytest.CaptureFixture[str], tmp_path: Path) -> str:
    """The one error line of ``argv`` (exit 2), after checking nothing was written."""
    inp, out = tmp_path / "in", tmp_path / "out"
    argv = [a.format(inp=inp, out=out) for a in argv]
    rc, err = _run(argv, capsys)
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, (rc, err)
    assert lines[0].startswith(f"mapdiag {argv[0]}: error: "), err
    assert "a bug" not in err and "internal error" not in err, err
    assert not out.exists(), sorted(out.rglob("*"))  # nothing made, nothing marked interrupted
    return lines[0]


@pytest.mark.parametrize(
    ("flag", "value", "rule"),
    [
        ("--lr", "-1", "--lr must be a number > 0 (got -1.0)"),
        ("--lr", "nan", "--lr must be a finite number > 0 (got nan)"),
        ("--lr", "inf", "--lr must be a finite number > 0 (got inf)"),
        ("--dropout", "2", "--dropout must be a number in [0, 1) (got 2.0)"),
        ("--width", "0", "--width must be an integer >= 1 (got 0)"),
        ("--momentum", "1.5", "--momentum must be a number in [0, 1)"),
        ("--weight-decay", "-0.1", "--weight-decay must be a number >= 0"),
        ("--train-batch-size", "0", "--train-batch-size must be an integer >= 1"),
        ("--augment-mask-sides", "0", "--augment-mask-sides values must each be an integer >= 1"),
        ("--split-val-fraction", "1", "--split-val-fraction must be a number in (0, 1)"),
    ],
)
def test_train_classifier_values_are_refused_by_flag(
    flag: str, value: str, rule: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Regression: ``--lr -1``, ``--dropout 2`` were internal errors "(a bug)"; ``--lr nan``
    trained a checkpoint of NaNs; ``--width 0`` died inside torch."""
    line = _error_line(
        ["train-classifier", *BASE["train-classifier"], flag, value], capsys, tmp_path
    )
    assert line.endswith(rule) or rule in line, line


@pytest.mark.parametrize(
    ("argv", "rule"),
    [
        (["--wfm-chunk-size", "0"], "--wfm-chunk-size must be an integer >= 1 (got 0)"),
        (["--wfm-windows", "-3"], "--wfm-windows must be an integer >= 1"),
        (["--wfm-fusion-entropy-threshold", "nan"], "--wfm-fusion-entropy-threshold must be"),
        (["--live-every", "0"], "--live-every must be an integer >= 1"),
        (["--dsl-budget", "0"], "--dsl-budget must be a number in (0, 1] (got 0.0)"),
        (["--budget", "1.5"], "argument --budget: must be a finite number in (0, 1] (got 1.5)"),
        (["--strategy", "BEST"], "--strategy must be one of FULL, RANDOM, RANK>1, RANK>AVG"),
    ],
)
def test_detect_values_are_refused_by_flag(
    argv: list[str], rule: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Regression: ``detect --wfm-chunk-size 0`` was an internal error "(a bug)"."""
    assert rule in _error_line(["detect", *BASE["detect"], *argv], capsys, tmp_path)


def _numeric_flags() -> list[tuple[str, str, str]]:
    """(command, flag, bad value) for every int / float flag of the commands above."""
    cases = []
    for command in BASE:
        for action in _command_parser(command)._actions:
            if action.option_strings and action.type in (int, float):
                bad = "nan" if action.type is float else "-1"
                cases.append((command, action.option_strings[-1], bad))
    return cases


#: Hand-written flags of commands owned by another part of issue 15 (simulate's --seed says
#: so in its own words; --workers -1 is not refused yet): left to that part.
NOT_HERE = {("simulate", "--seed"), ("simulate", "--workers")}


@pytest.mark.parametrize(("command", "flag", "bad"), _numeric_flags())
def test_every_numeric_flag_refuses_a_bad_number_by_name(
    command: str, flag: str, bad: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Every float flag refuses NaN and every int flag refuses -1 as one line that starts with
    the flag, before any output is made (the flags come from the config dataclasses, so a new
    setting is covered as soon as it exists)."""
    if (command, flag) in NOT_HERE:
        pytest.skip("a hand-written flag of another part of issue 15")
    nargs = next(a.nargs for a in _command_parser(command)._actions if flag in a.option_strings)
    values = [bad] * (nargs if isinstance(nargs, int) else 1)
    line = _error_line([command, *BASE[command], flag, *values], capsys, tmp_path)
    assert line.startswith(f"mapdiag {command}: error: {flag} "), line
    assert "must" in line or "needs" in line, line


# --- detect: the documented edges of the WFM and DSL settings ---------------------------------


def _detect_config(argv: list[str]) -> object:
    from diagnosis.cli.detect import config_from_args

    args = _command_parser("detect").parse_args(
        ["stacks", "--live", "S", "--checkpoint", "c", "--out", "o", *argv]
    )
    return config_from_args(args)


def test_a_mask_side_larger_than_the_images_is_refused_before_the_folder(tmp_path: Path) -> None:
    """Regression: ``detect --preset paper --wfm-mask-side 500`` on 128 px images clipped
    every window to the whole image: every change map constant, exit 0."""
    from diagnosis.change.detect import DetectConfig, detect
    from diagnosis.change.wfm import wfm_preset
    from toolkit.core.errors import ConfigError

    config = DetectConfig(wfm=wfm_preset("paper", mask_side=500))
    stack = SimpleNamespace(shape=(1, 128, 128), path=tmp_path / "live")
    out = tmp_path / "det"
    with pytest.raises(ConfigError, match=r"--wfm-mask-side .* at most the image side, 128 px"):
        detect(None, stack, config, out)  # type: ignore[arg-type]
    assert not out.exists()
    detect_config = DetectConfig(wfm=wfm_preset("paper", mask_side=128))
    assert detect_config.wfm.mask_side == 128  # the image side itself is allowed


def test_detect_wfm_refuses_a_window_larger_than_its_images() -> None:
    import torch

    from diagnosis.change.wfm import WFMConfig, detect_wfm
    from toolkit.core.errors import ConfigError

    with pytest.raises(ConfigError, match="at most the image side, 16 px"):
        detect_wfm(None, torch.zeros(1, 1, 16, 16), np.zeros(1, int), WFMConfig(mask_side=17))  # type: ignore[arg-type]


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
            ["--budget 0.2 and --dsl-budget 0.5 disagree"],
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
    assert short == long and both.dsl.budget == 0.2  # type: ignore[attr-defined]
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


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    from importlib.metadata import version

    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"mapdiag {version('mapdiag')}"


# --- the library API is checked too, naming the field -----------------------------------------


def test_direct_construction_is_checked_and_names_the_field() -> None:
    from diagnosis.localizer.classifier import ClassifierConfig
    from toolkit.core.config import FieldError, from_dict

    with pytest.raises(FieldError, match=r"ClassifierConfig.lr must be a finite number > 0"):
        ClassifierConfig(lr=float("nan"))
    with pytest.raises(FieldError, match=r"ClassifierConfig.dropout must be a number in \[0, 1\)"):
        from_dict(ClassifierConfig, {"dropout": 2})


# --- simulate: the documented minimum of --grid-nodes works ------------------------------------


def test_the_documented_grid_minimum_builds_a_route(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Regression: ``--grid-nodes 3 3``, the documented minimum, always failed ("longest
    self-avoiding route found: 0 m"): the route drives the inner intersections only."""
    from toolkit.sim.config import sim_config
    from toolkit.sim.route import build_roads

    build_roads(sim_config("tiny", grid_nodes=(4, 4)), np.random.default_rng(0))
    line = _error_line(["simulate", *BASE["simulate"], "--grid-nodes", "3", "3"], capsys, tmp_path)
    assert "--grid-nodes needs at least 4 x 4 intersections" in line, line
    help_text = " ".join(_command_parser("simulate").format_help().split())
    assert ">= 4 each" in help_text


def test_every_command_with_numbers_is_covered() -> None:
    owned_elsewhere = {"info", "multimap", "update"}  # their flags: see issue 15's other parts
    assert set(BASE) | owned_elsewhere == set(COMMANDS)
    assert isinstance(_command_parser("detect"), argparse.ArgumentParser)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["simulate", "{t}/w", "--workers", "-1"], "argument --workers: must be an integer >= 1"),
        (["simulate", "{t}/w", "--seed", "-1"], "argument --seed: must be an integer >= 0"),
        (["info", "{t}/w", "--cell", "nan"], "argument --cell: must be a finite number > 0"),
        (["info", "{t}/w", "--min-images", "0"], "argument --min-images: must be an integer >= 1"),
        (["multimap", "{t}/s", "--classifier", "c", "--out", "{t}/o", "--finetune-epochs", "0"],
         "argument --finetune-epochs: must be an integer >= 1"),
        (["update", "{t}/s", "--map", "a", "--new", "b", "--out", "{t}/o",
          "--eval-traversals", "0"], "argument --eval-traversals: must be an integer >= 1"),
        (["detect", "{t}/s", "--live", "a", "--out", "{t}/o", "--budget", "2"],
         "argument --budget: must be a finite number in (0, 1]"),
    ],
)  # fmt: skip
def test_hand_written_flags_name_their_range(
    tmp_path: Path, argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """Regression: `simulate --workers -1` ran a whole simulation, `--seed -1` did not name the
    flag; the other hand-written numeric flags had no range at all."""
    with pytest.raises(SystemExit) as exited:  # argparse's own exit, status 2
        main([a.replace("{t}", str(tmp_path)) for a in argv])
    assert exited.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["multimap", "{t}/s", "--classifier", "c", "--out", "{t}/o", "--flag-threshold", "2"],
         "--flag-threshold must be a number in [0, 1] (got 2.0)"),
        (["update", "{t}/s", "--map", "a", "--new", "b", "--checkpoint", "c", "--out", "{t}/o",
          "--budget", "0"], "--budget must be a number in (0, 1] (got 0.0)"),
        (["update", "{t}/s", "--map", "a", "--new", "b", "--checkpoint", "c", "--out", "{t}/o",
          "--classifier-lr", "-1"], "--classifier-lr must be a number > 0 (got -1.0)"),
    ],
)  # fmt: skip
def test_multimap_and_update_settings_name_the_flag(
    tmp_path: Path, flags: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """Regression: their hand-written checks said `MultiMapConfig: ...` / `budget must be in`
    instead of the flag."""
    assert main([a.replace("{t}", str(tmp_path)) for a in flags]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
    assert list(tmp_path.iterdir()) == []
