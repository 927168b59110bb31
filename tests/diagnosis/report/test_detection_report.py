"""diagnosis.report.detection_report: the protocol's table rows and the multi-map truth line."""

from __future__ import annotations

from diagnosis.report.detection_report import PRESET_HEADER, multimap_truth_text, preset_rows


def _interval(value: float) -> dict[str, float]:
    return {"value": value, "low": value - 0.5, "high": value + 0.5}


def test_preset_rows_format_one_row_per_pair_localizer_and_preset() -> None:
    cell = {
        "all": {"map": 0.25, "x_random": _interval(2.0), "x_baseline": _interval(1.5),
                "baseline": "emptiness"},
        "added": {"x_baseline": _interval(1.25)},
        "removed": {"x_baseline": None},
    }  # fmt: skip
    presets = {
        "WI->SP": {"classifier": {"default": {"cell": cell}, "paper": {"cell": cell}}},
        "SP->SU": {"retrieval": {"default": {"cell": cell, "region": {"ap": float("nan")}}}},
    }
    rows = preset_rows(presets)
    assert [r[:3] for r in rows] == [
        ["WI->SP", "classifier", "default"],
        ["WI->SP", "classifier", "paper"],
        ["SP->SU", "retrieval", "default"],
    ]
    assert all(len(r) == len(PRESET_HEADER) for r in rows)
    assert rows[0][3:8] == [
        "0.250", "2.00 [1.50, 2.50]", "1.50 [1.00, 2.00] (emptiness)", "1.25 [0.75, 1.75]", "n/a"
    ]  # fmt: skip
    # No region scores (or NaN ones) read as n/a, never as a number.
    assert rows[0][8:] == ["n/a", "n/a", "n/a (-)"]
    assert rows[2][8] == "n/a"


def test_multimap_truth_text_is_empty_without_truth_and_one_line_with_it() -> None:
    assert multimap_truth_text({}) == ""
    assert multimap_truth_text({"truth_scores": None}) == ""
    truth = {"pairs": 12, "median_amount_m2": 3.3, "ap": 0.5, "positive_rate": 0.25,
             "spearman": float("nan"), "flagged_precision": None}  # fmt: skip
    text = multimap_truth_text({"truth_scores": truth})
    assert "\n" not in text
    assert text.startswith("Against the truth (12 place x map pairs of the other seasons")
    assert "median, 3.3 m^2" in text
    assert "inconsistency AP 0.500 (positive rate 0.250), Spearman n/a" in text
    assert text.endswith("flagged pairs changed n/a.")
