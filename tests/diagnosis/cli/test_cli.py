"""The ``mapdiag`` entry point (diagnosis.cli): every command's help, one-line user errors,
the version. Each command's own tests are in test_<command>.py."""

from __future__ import annotations

from pathlib import Path

import pytest

from diagnosis.cli import COMMANDS, main


def test_help_lists_every_command(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in COMMANDS)


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_command_has_help(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    """Regression: ``mapdiag demo|detect|score --help`` crashed on a ``%`` in a help string."""
    with pytest.raises(SystemExit) as done:
        main([command, "--help"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: mapdiag {command}")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["info", "/nonexistent/world"], "/nonexistent/world"),
        (["detect", "{stacks}", "--live", "1999-01-01", "--checkpoint", "x", "--out", "y"],
         "no live session '1999-01-01'"),
        (["score", "/nonexistent/det", "--stacks", "{stacks}"], "no detection here"),
    ],
)  # fmt: skip
def test_user_errors_are_one_line(
    argv: list[str], message: str, stacks: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([a.format(stacks=stacks) for a in argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and "Traceback" not in err


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    from importlib.metadata import version

    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"mapdiag {version('mapdiag')}"
