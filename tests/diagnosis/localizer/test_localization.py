"""Localization evaluation: its config checks and the report's classifier table."""

from __future__ import annotations

import pytest

from diagnosis.localizer.localization import LocalizationReport, LocalizeConfig


def test_radii_must_be_positive() -> None:
    with pytest.raises(ValueError, match="radii_m"):
        LocalizeConfig(radii_m=(5.0, 0.0))
    with pytest.raises(ValueError, match="boundary_m"):
        LocalizeConfig(boundary_m=-1.0)


def test_the_classifier_table_shows_each_query_set() -> None:
    report = LocalizationReport(
        classifier={
            "WI held-out": {"n": 40, "top1": 0.75, "top5": 1.0, "top1_far": 0.8, "n_far": 30}
        }
    )
    lines = report.render().splitlines()
    assert lines[0] == "classifier place accuracy"
    assert lines[2] == f"{'WI held-out':<24}{40:>6}{'0.750':>8}{'1.000':>8}{'0.800':>11}{30:>7}"
    assert report.to_dict() == {"classifier": report.classifier, "recall": {}, "refinement": {}}
