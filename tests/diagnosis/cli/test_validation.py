"""Every value a user can type is checked before anything is written: one line naming the flag
and its valid range, exit status 2 (issue 15). In process, on made-up paths: no world, no model.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from diagnosis.cli import COMMANDS, _command_parser, main
from tests.fixtures.cli import BASE, error_line


def _numeric_flags() -> list[tuple[str, str, str]]:
    """(command, flag, bad value) for every int / float flag of the commands above."""
    cases = []
    for command in BASE:
        for action in _command_parser(command)._actions:
            if action.option_strings and action.type in (int, float):
                bad = "nan" if action.type is float else "-1"
                long = next(
                    s for s in action.option_strings if s.startswith("--")
                )  # not a former name
                cases.append((command, long, bad))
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
    line = error_line([command, *BASE[command], flag, *values], capsys, tmp_path)
    assert line.startswith(f"mapdiag {command}: error: {flag} "), line
    assert "must" in line or "needs" in line, line


# --- the library API is checked too, naming the field -----------------------------------------


def test_direct_construction_is_checked_and_names_the_field() -> None:
    from diagnosis.localizer.classifier import ClassifierConfig
    from toolkit.core.config import FieldError, from_dict

    with pytest.raises(FieldError, match=r"ClassifierConfig.lr must be a finite number > 0"):
        ClassifierConfig(lr=float("nan"))
    with pytest.raises(FieldError, match=r"ClassifierConfig.dropout must be a number in \[0, 1\)"):
        from_dict(ClassifierConfig, {"dropout": 2})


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
          "--budget", "0"], "--survey-fraction / --budget must be a number in (0, 1] (got 0.0)"),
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
