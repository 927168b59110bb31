"""The maintenance table, rendered from the results' dict form (known rows)."""

from __future__ import annotations

from diagnosis.update.report import TABLE_HEADER, table_rows


def test_one_row_per_budget_with_gains_and_missing_values() -> None:
    result = {
        "localizer": "classifier",
        "metric": "top-1",
        "update_images": 40,
        "none": 0.5,
        "all": 0.9,
        "rows": [
            {"survey_fraction": 0.25, "diagnosis": 0.8, "random": 0.6, "recovery": 0.75,
             "gain_vs_random": [0.2, 0.05, 0.35]},
        ],
    }  # fmt: skip
    rows = table_rows({"WI->SP": [result]})
    assert rows == [
        ["WI->SP", "classifier", "top-1", "25%", "10", "0.500", "0.900", "0.800", "0.600",
         "n/a", "0.750", "+0.200 [+0.050, +0.350]", "n/a"]
    ]  # fmt: skip
    assert len(rows[0]) == len(TABLE_HEADER)
