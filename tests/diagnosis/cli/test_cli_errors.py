"""Every CLI command x every kind of wrong argument: exit status 2, one line on stderr naming
the file or value at fault, no traceback, and nothing written to the output folder.

In process (``diagnosis.cli.main``) and on hand-made paths only: no world, no model, so the
matrix takes seconds. A command added to ``COMMANDS`` without a row here fails
``test_every_command_has_a_row``.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from diagnosis.cli import COMMANDS, main

#: command -> (arguments of a run on input "{inp}" writing to "{out}",
#:             a flag given a value of the wrong type,
#:             a flag given a value out of its range, and a word the error must contain,
#:             a flag given an unknown choice).
ROWS: dict[str, tuple[list[str], list[str], tuple[list[str], str], list[str]]] = {
    "demo": (
        ["--out", "{out}", "--data", "{inp}", "--no-progress"],
        ["--seed", "1.5"],
        (["--windows", "0"], "windows"),
        ["--device", "gpu"],
    ),
    "simulate": (
        ["{out}", "--no-progress"],
        ["--seed", "x"],
        (["--change-rate", "-0.5"], "--change-rate"),
        ["--size", "huge"],
    ),
    "preprocess": (
        ["{inp}", "--out", "{out}", "--no-progress"],
        ["--size", "x"],
        (["--resolution-m", "-1"], "--resolution-m must be a number > 0"),
        ["--format", "las"],
    ),
    "info": (
        ["{inp}"],
        ["--cell", "x"],
        (["--cell", "-5"], "argument --cell: must be a finite number > 0"),
        ["--format", "las"],
    ),
    "localize": (
        ["{inp}", "--classifier", "{inp}/best.safetensors", "--json", "{out}/loc.json"],
        ["--every", "x"],
        (["--every", "0"], "--every must be an integer >= 1"),
        ["--device", "gpu"],
    ),
    "train-classifier": (
        ["{inp}", "--out", "{out}", "--no-progress"],
        ["--train-epochs", "x"],
        (["--train-epochs", "0"], "--train-epochs must be an integer >= 1"),
        ["--train-device", "gpu"],
    ),
    "train-descriptor": (
        ["{inp}", "--out", "{out}", "--no-progress"],
        ["--train-epochs", "x"],
        (["--train-epochs", "0"], "--train-epochs must be an integer >= 1"),
        ["--preset", "huge"],
    ),
    "index": (
        ["{inp}", "--checkpoint", "{inp}/best.safetensors", "--out", "{out}", "--no-progress"],
        ["--k", "x"],
        (["--k", "0"], "--k must be an integer >= 1"),
        ["--device", "gpu"],
    ),
    "detect": (
        [
            "{inp}",
            "--live",
            "2012-03-31",
            "--checkpoint",
            "{inp}/best.safetensors",
            "--out",
            "{out}",
            "--no-progress",
        ],
        ["--budget", "x"],
        (["--budget", "2"], "--budget: must be a finite number in (0, 1]"),
        ["--localizer", "oracle"],
    ),
    "score": (
        ["{inp}", "--stacks", "{inp}", "--out", "{out}/scores.json", "--no-progress"],
        ["--seed", "x"],
        (["--truth-th-percent", "-5"], "--truth-th-percent"),
        ["--truth", "oracle"],
    ),
    "compare": (
        [
            "{inp}",
            "--live",
            "2012-03-31",
            "--classifier",
            "{inp}/c.safetensors",
            "--descriptor",
            "{inp}/d.safetensors",
            "--out",
            "{out}",
            "--no-progress",
        ],
        ["--wfm-windows", "x"],
        (["--dsl-budget", "2"], "--dsl-query-fraction / --dsl-budget must be a number in (0, 1]"),
        ["--truth", "oracle"],
    ),
    "multimap": (
        ["{inp}", "--classifier", "{inp}/best.safetensors", "--out", "{out}", "--no-progress"],
        ["--finetune-epochs", "x"],
        (["--flag-threshold", "2"], "--flag-threshold must be a number in [0, 1]"),
        ["--device", "gpu"],
    ),
    "update": (
        [
            "{inp}",
            "--map",
            "2012-01-22",
            "--new",
            "2012-03-31",
            "--checkpoint",
            "{inp}/best.safetensors",
            "--out",
            "{out}",
            "--no-progress",
        ],
        ["--eval-traversals", "x"],
        (["--budget", "2"], "budget"),
        ["--select", "best"],
    ),
    "paste-changes": (
        ["{inp}", "--out", "{out}"],
        ["--seed", "x"],
        (["--added", "-1"], "--added must be an integer >= 0"),
        ["--format", "las"],
    ),
    "train-change": (
        ["{inp}", "--out", "{out}"],
        ["--steps", "x"],
        (["--margin", "nan"], "--margin must be"),
        ["--backbone", "resnet"],
    ),
}
KINDS = ("missing path", "wrong type", "out of range", "unknown choice")


def test_every_command_has_a_row() -> None:
    assert set(ROWS) == set(COMMANDS)


def _argv(command: str, kind: str, inp: Path, out: Path) -> tuple[list[str], list[str]]:
    """The argument list of one case and the strings its error line must contain."""
    base, wrong_type, (out_of_range, word), choice = ROWS[command]
    extra, expect = {
        "missing path": ([], [str(inp)]),
        "wrong type": (wrong_type, [wrong_type[0], wrong_type[1]]),
        "out of range": (out_of_range, [out_of_range[1], word]),
        "unknown choice": (choice, [choice[0], choice[1]]),
    }[kind]
    argv = [a.format(inp=inp, out=out) for a in base] + extra
    return [command, *argv], expect


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("command", sorted(ROWS))
def test_wrong_argument_is_one_line_exit_2_and_writes_nothing(
    command: str, kind: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Regression: argparse printed its usage block above the error; out-of-range values
    and missing paths gave tracebacks or misleading lines ("no known dataset layout")."""
    if command == "simulate" and kind == "missing path":
        pytest.skip("simulate reads no input path")
    inp, out = tmp_path / "no-such-input", tmp_path / "out"
    argv, expect = _argv(command, kind, inp, out)
    try:
        rc = main(argv)
    except SystemExit as done:  # argparse's usage errors
        rc = int(done.code or 0)
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(f"mapdiag {command}: error: "), err
    assert all(s in lines[0] for s in expect), (expect, err)
    assert not out.exists() or not any(out.iterdir()), sorted(out.rglob("*"))


def test_a_corrupt_file_is_one_line_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Regression: a truncated JSON file in a run folder escaped as a JSONDecodeError
    traceback instead of one line naming the file."""
    stacks = tmp_path / "stacks"
    stacks.mkdir()
    for name in ("manifest.json", "config.json"):
        (stacks / name).write_text('{"broken')
    rc = main(["localize", str(stacks), "--classifier", str(tmp_path / "c.safetensors")])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert f"{stacks}/" in err and "not a valid JSON file" in err


def test_an_unexpected_exception_is_one_line_and_v_shows_the_traceback(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """No exception type escapes as a traceback: a bug is one line with exit status 1 (a user
    error is 2), and ``-v`` re-raises it for the report."""
    import diagnosis.cli.info as info

    def broken(args: object) -> int:
        raise RuntimeError("first line\nsecond line")

    monkeypatch.setattr(info, "run", broken)
    assert main(["info", "anywhere"]) == 1
    err = capsys.readouterr().err.strip()
    assert err == (
        "mapdiag info: internal error: RuntimeError: first line second line "
        "(a bug: rerun with -v and report the traceback)"
    )
    with pytest.raises(RuntimeError, match="first line"):
        main(["-v", "info", "anywhere"])


def test_ctrl_c_inside_a_library_reads_as_interrupted(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Regression: Ctrl-C during `simulate` (inside open3d's import) printed "internal error:
    ImportError: initialization failed (a bug ...)"."""
    import diagnosis.cli.info as info

    def run(args: object) -> int:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt:
            raise ImportError("initialization failed") from None

    monkeypatch.setattr(info, "run", run)
    assert main(["info", "."]) == 130
    assert capsys.readouterr().err.strip() == "mapdiag info: interrupted"
