"""``mapdiag train-classifier`` (diagnosis.cli.train_classifier)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.fixtures.cli import BASE, error_line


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
    line = error_line(
        ["train-classifier", *BASE["train-classifier"], flag, value], capsys, tmp_path
    )
    assert line.endswith(rule) or rule in line, line
