"""diagnosis.report.detection_report: the protocol's table rows and the multi-map truth line."""

from __future__ import annotations

from diagnosis.report.detection_report import (
    PEER_HEADER,
    PRESET_HEADER,
    multimap_truth_text,
    peer_rows,
    preset_rows,
)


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


def test_peer_rows_put_dufomap_beside_the_default_evidence_with_times() -> None:
    """The DUFOMap rows: its setting, seconds per image beside each localizer's, and the
    default evidence over DUFOMap per side (a missing localizer reads n/a)."""
    vs = {"all": _interval(1.0), "added": _interval(1.5), "removed": _interval(0.25)}
    fig = {
        "setting": {"resolution_m": 0.3, "map_every": 12, "live_every": 12},
        "seconds_per_image": 0.2345,
        "reference_seconds_per_image": {"classifier": 0.05},
        "versus": {"classifier": vs},
    }
    presets = {"WI->SP": {"classifier": {"default": {}}, "dufomap": {"demo": fig}}}
    (row,) = peer_rows(presets)
    assert len(row) == len(PEER_HEADER)
    assert row[:5] == [
        "WI->SP",
        "demo: 0.3 m voxels, every 12/12 map/live scan",
        "0.23",
        "0.05",
        "n/a",
    ]
    assert row[5:8] == ["1.00 [0.50, 1.50]", "1.50 [1.00, 2.00]", "0.25 [-0.25, 0.75]"]
    assert row[8:] == ["n/a", "n/a", "n/a"]
    assert peer_rows({"WI->SP": {"classifier": {}}}) == []
